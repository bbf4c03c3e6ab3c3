"""jaxpto's float64 design (`jaxpto.precision`), in a fresh process with JAX's default 32-bit
mode: importing jaxpto and sim changes no global setting, the entry points compute in float64
all the same (the same numbers as this process, which runs in 64-bit mode), and a traceable
piece traced in 32-bit mode raises an error that says what to do."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np

import jaxpto
import sim

X0, SVS = np.array([0.0, -6.0, 0.0, 14.0, 0.0]), np.array([[20.0, -6.0, 8.0, 0.0]])
SCENARIO = dict(ego=X0.tolist(), svs=SVS.tolist(), sv_v_des=[8.0], duration=3.0)

CHECK = textwrap.dedent(f"""
    import json
    import jax, jax.numpy as jnp, numpy as np
    import jaxpto, sim
    out = {{"x64_after_import": bool(jax.config.jax_enable_x64)}}
    planner = jaxpto.Planner(jaxpto.PlannerConfig.reproduction(horizon=20), "pto3")
    x0, svs = np.array({X0.tolist()}), np.array({SVS.tolist()})
    memory = planner.init(x0)
    out["memory_dtype"] = str(memory.x.dtype)
    scenario = sim.Scenario(**{SCENARIO!r})
    driver = sim.driver("idm-mobil", jaxpto.PlannerConfig.reproduction())
    log = sim.run_episode(scenario, driver, time_steps=False)
    out["episode_dtype"], out["ego"] = str(log.ego.dtype), log.ego.tolist()
    out["x64_after_calls"] = bool(jax.config.jax_enable_x64)
    out["errors"] = {{}}
    for name, fn in (("step_fn", lambda: jax.jit(planner.step_fn)(memory, jnp.asarray(x0), jnp.asarray(svs))),
                     ("simulate", lambda: jax.jit(sim.simulate, static_argnums=1)(scenario, driver))):
        try:
            fn()
            out["errors"][name] = None
        except jaxpto.Float64Required as err:
            out["errors"][name] = str(err)
    with jaxpto.float64():
        out["scoped_ego"] = np.asarray(jax.jit(sim.simulate, static_argnums=1)(scenario, driver).ego).tolist()
    print(json.dumps(out))
""")


def test_float64_without_changing_the_process_default():
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    run = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    off = json.loads(run.stdout.strip().splitlines()[-1])
    assert off["x64_after_import"] is False and off["x64_after_calls"] is False
    assert off["memory_dtype"] == off["episode_dtype"] == "float64"
    for name, message in off["errors"].items():
        assert message is not None and "float64" in message and "jaxpto.float64()" in message, name
    # the entry points compute the same numbers as this 64-bit process (every entry point
    # enters the same scope, `precision.in_float64`)
    log = sim.run_episode(sim.Scenario(**SCENARIO), sim.driver("idm-mobil", jaxpto.PlannerConfig.reproduction()), time_steps=False)
    np.testing.assert_array_equal(off["ego"], log.ego)
    np.testing.assert_array_equal(off["scoped_ego"], log.ego)     # a traceable piece inside the scope
