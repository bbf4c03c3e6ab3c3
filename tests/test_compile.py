"""jaxpto/compile.py's persistent cache of the command-line tools: where it is, how to turn it
off, and that a process using it leaves its programs there for the next one. (That the
programs plan the same at the users' LLVM optimisation level as at the suite's:
tests/test_safe.py, which has the program compiled.)"""

import os
import subprocess
import sys
import textwrap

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
