"""jaxpto/compile.py: the persistent cache of the command-line tools (where it is, how to turn
it off, and that a process using it leaves its programs there for the next one), and
`compile_once`'s reuse within a process. (That the programs plan the same at the users' LLVM
optimisation level as at the suite's: tests/test_safe.py, which has the program compiled.)"""

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp

from jaxpto import compile as compile_module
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


def test_compile_once_compiles_each_program_once_and_keeps_the_most_recent(monkeypatch):
    lowered = []

    def lower(x):
        lowered.append(x.shape)
        return compile_module.jit(lambda x: 2.0 * x).lower(x)

    monkeypatch.setattr(compile_module, "_PROGRAMS", {})
    monkeypatch.setattr(compile_module, "KEPT_PROGRAMS", 2)
    first, seconds = compile_module.compile_once("double", lower, jnp.ones(3))
    again, no_time = compile_module.compile_once("double", lower, jnp.zeros(3))       # same shape: reused
    assert again is first and no_time == 0.0 and seconds > 0.0 and lowered == [(3,)]
    assert list(first(jnp.arange(3.0))) == [0.0, 2.0, 4.0]
    compile_module.compile_once("double", lower, jnp.ones(4))                          # another shape
    compile_module.compile_once("other key", lower, jnp.ones(3))                       # another key
    assert lowered == [(3,), (4,), (3,)]
    compile_module.compile_once("double", lower, jnp.ones(4))                          # kept (recent)
    compile_module.compile_once("double", lower, jnp.ones(3))                          # evicted: again
    assert lowered == [(3,), (4,), (3,), (3,)]
