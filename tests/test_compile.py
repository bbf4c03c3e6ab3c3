"""jaxpto/compile.py's persistent cache of the command-line tools: where it is, how to turn it
off, and that a process using it leaves its programs there for the next one; and that the
programs plan the same at the users' LLVM optimisation level as at the suite's."""

import os
import subprocess
import sys
import textwrap

import numpy as np

from jaxpto.compile import cache_directory


def test_cache_directory_rules():
    home = os.path.join(os.path.expanduser("~"), ".cache", "jaxpto", "xla")
    assert cache_directory({}, None) == home
    assert cache_directory({"XDG_CACHE_HOME": "/c"}, None) == os.path.join("/c", "jaxpto", "xla")
    assert cache_directory({"JAXPTO_CACHE_DIR": "/mine", "XDG_CACHE_HOME": "/c"}, None) == "/mine"
    for off in ("off", "OFF", "", " "):
        assert cache_directory({"JAXPTO_CACHE_DIR": off}, None) is None
    # a cache JAX is already configured with (JAX_COMPILATION_CACHE_DIR, or the caller's) wins
    assert cache_directory({"JAXPTO_CACHE_DIR": "off"}, "/theirs") == "/theirs"


PROGRAM = textwrap.dedent("""
    import jax, jax.numpy as jnp
    from jaxpto.compile import jit, use_persistent_cache
    print(use_persistent_cache())
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jit(lambda x: jnp.cumsum(x) * 2.0)(jnp.arange(7.0)).block_until_ready()
""")


def test_a_process_leaves_its_programs_for_the_next(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    cache = tmp_path / "xla"
    for setting, expected in ((str(cache), str(cache)), ("off", "None")):
        out = subprocess.run([sys.executable, "-c", PROGRAM], capture_output=True, text=True, timeout=300,
                             env={**env, "JAXPTO_CACHE_DIR": setting})
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.split()[-1] == expected
    assert cache.is_dir() and any(cache.iterdir())


STEPS = textwrap.dedent("""
    import sys
    import numpy as np
    import jaxpto, sim
    scenario = sim.paper_scenario()
    planner = jaxpto.Planner(jaxpto.PlannerConfig(), "pto3")
    memory, plans = planner.init(scenario.ego), []
    for _ in range(2):                    # a cold step, then a warm-started one
        plan, memory = planner.step(memory, scenario.ego, scenario.svs)
        plans.append(np.asarray(plan.x))
    np.save(sys.argv[1], np.stack(plans))
""")


def test_the_users_optimisation_level_plans_as_the_suites(tmp_path):
    """tests/conftest.py compiles the suite at LLVM level 1; a user's programs compile at XLA's
    default, 3. Two safe PTO3 steps (active set, interior-point fallback, the serial path,
    decision) give the same plans at both, to round-off."""
    levels = {}
    for level in (1, 3):
        flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith("--xla_backend_optimization_level")]
        env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
        env["XLA_FLAGS"] = " ".join(flags + [f"--xla_backend_optimization_level={level}"])
        out = subprocess.run([sys.executable, "-c", STEPS, str(tmp_path / f"{level}.npy")], capture_output=True,
                             text=True, timeout=600, env=env)
        assert out.returncode == 0, out.stderr[-2000:]
        levels[level] = np.load(tmp_path / f"{level}.npy")
    assert levels[1].shape == (2, 3, 51, 5)
    np.testing.assert_allclose(levels[3], levels[1], rtol=1e-7, atol=1e-7)
