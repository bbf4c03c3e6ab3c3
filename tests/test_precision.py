"""jaxpto's float64 design (`jaxpto.precision`), in a fresh process with JAX's default 32-bit
mode: importing jaxpto and sim changes no global setting, the entry points compute in float64
all the same (the same numbers as a process in 64-bit mode), and a traceable piece traced in
32-bit mode raises an error that says what to do."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np

CHECK = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    import jaxpto, sim
    out = {"x64_after_import": bool(jax.config.jax_enable_x64)}
    planner = jaxpto.Planner(jaxpto.PlannerConfig(horizon=10), "pto1")
    x0, svs = np.array([0.0, -6.0, 0.0, 14.0, 0.0]), np.array([[20.0, -6.0, 8.0, 0.0]])
    plan, memory = planner.step(planner.init(x0), x0, svs)
    out["plan_dtype"] = str(plan.x.dtype)
    out["u0"] = np.asarray(plan.u0).tolist()
    scenario = sim.Scenario(ego=x0, svs=svs, sv_v_des=[8.0], duration=0.5)
    log = sim.run_episode(scenario, planner, time_steps=False)
    out["episode_dtype"] = str(log.ego.dtype)
    out["L_long"] = sim.episode_metrics(log)["L_long"]
    out["x64_after_calls"] = bool(jax.config.jax_enable_x64)
    errors = {}
    for name, fn in (("step_fn", lambda: jax.jit(planner.step_fn)(memory, jnp.asarray(x0), jnp.asarray(svs))),
                     ("simulate", lambda: jax.jit(sim.simulate, static_argnums=1)(scenario, planner.policy()))):
        try:
            fn()
            errors[name] = None
        except jaxpto.Float64Required as err:
            errors[name] = str(err)
    out["errors"] = errors
    with jaxpto.float64():
        scoped, _ = jax.jit(planner.step_fn)(memory, jnp.asarray(x0), jnp.asarray(svs))
    out["scoped_u0"] = np.asarray(scoped.u0).tolist()
    print(json.dumps(out))
""")


def _run(x64: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    if x64:
        env["JAX_ENABLE_X64"] = "1"
    out = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_float64_without_changing_the_process_default():
    off, on = _run(x64=False), _run(x64=True)
    assert off["x64_after_import"] is False and off["x64_after_calls"] is False
    assert off["plan_dtype"] == off["episode_dtype"] == "float64"
    # the entry points compute the same numbers whatever the process default
    assert off["u0"] == on["u0"] and off["L_long"] == on["L_long"]
    for name, message in off["errors"].items():
        assert message is not None and "float64" in message and "jaxpto.float64()" in message, name
    assert on["errors"] == {"step_fn": None, "simulate": None}
    np.testing.assert_allclose(off["scoped_u0"], on["u0"], rtol=1e-9, atol=1e-12)   # the same step (another jit)
