"""Test-session set-up: float64 for the test process, one persistent XLA compilation cache,
jaxpto's XLA emitters for the tests' own programs, and a cheaper LLVM optimisation level.

The tests call jaxpto's traceable internals (`sqp.solve`, the QP methods, `sim.simulate`),
which need JAX's 64-bit mode, so this process enables it, as a user of those internals does
(`jaxpto.precision`); tests/test_precision.py checks, in fresh processes, that importing
jaxpto changes no global setting and that the entry points work without it.

Many tests, the notebooks and the command-line tests (subprocesses) compile the same
programs (a closed-loop episode of the paper's scenario, a planner step, ...). JAX's
persistent compilation cache, in a fresh directory per session, lets every process after
the first load them instead of compiling again; the notebooks and command-line tests run
last, to find them there. The environment variable reaches the
subprocesses and notebook kernels; `jax.config` covers this process, whatever imported jax
first. A directory given by the caller (JAX_COMPILATION_CACHE_DIR) is used as it is.
"""

from __future__ import annotations

import os
import shutil
import tempfile

_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxpto-tests-xla-cache-")

# jaxpto's programs compile with XLA's classic elemental emitters (`jaxpto.compile`); the
# tests' own programs (reference computations, array operations outside jit) compile with
# them too, in this process, its subprocesses and the notebook kernels: twice as fast for the
# thousands of small programs of single operations (the suite: 622 against 841-865 s on
# 2026-12-24)
_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
if _EMITTERS not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_EMITTERS}".strip()
# The suite is mostly compilation: LLVM's optimisation level 1 instead of XLA's default (3)
# compiles faster, and the programs run about as fast (2026-12-24, 2 cores: the whole suite
# took 1408 s of test time at the default and 1091 s at level 0, which runs some solves 5x
# slower; tests/test_closed_loop.py 105 / 75 / 80 s at the default / 0 / 1, tests/test_safe.py,
# mostly IPOPT and long solves, 121 / 119 s at the default / 1). The tests compare against
# independent references within tolerances, and compare programs that are all compiled at
# this level. A level named in XLA_FLAGS by the caller is kept:
# XLA_FLAGS=--xla_backend_optimization_level=3 runs the suite on the users' programs, and
# tests/test_safe.py checks that two safe planning steps come out the same at both levels.
OPT_LEVEL_FLAG = "--xla_backend_optimization_level"
if OPT_LEVEL_FLAG not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] = f"{os.environ['XLA_FLAGS']} {OPT_LEVEL_FLAG}=1"

import jax  # noqa: E402  (after the environment is set)
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_enable_x64", True)


# tests that run programs other tests compile too (the paper's episodes): last, so that they
# find them in the persistent cache instead of compiling them again at the same time
RUN_LAST = ("test_notebooks.py", "test_cli_")
# modules, and notebooks, that run the same episodes: one worker, one after the other, so that
# the second loads the first's programs from the cache (03 repeats 02's PTO1/3/6 episodes: 73
# instead of 125 s alone on 2 cores)
SHARED_GROUPS = {"tests/test_plots.py": "tests/test_rerun.py",
                 "test_notebook_runs[03_batched_what_if.ipynb]": "test_notebook_runs[02_paper_experiment.ipynb]"}


def pytest_collection_modifyitems(session, config, items):
    """With `-n 2 --dist loadgroup` (the README's command) each test module runs on one
    worker, so that its module-scoped fixtures and compiled programs are made once; each
    notebook is a group of its own, but for SHARED_GROUPS."""
    for item in items:
        group = item.name if "test_notebooks.py" in item.nodeid else item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group(SHARED_GROUPS.get(group, group)))
    items.sort(key=lambda item: any(tag in item.nodeid for tag in RUN_LAST))


def pytest_sessionfinish(session, exitstatus):
    # under pytest-xdist the workers share the controller's directory: the controller removes it
    if _OWN_CACHE and not hasattr(session.config, "workerinput"):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
