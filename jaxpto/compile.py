"""How jaxpto's programs are compiled: `jit` is `jax.jit` with the XLA options they run best with;
`compile_once` keeps a compiled program for the rest of the process, and `use_persistent_cache`
on disk for the next process (the command-line tools use it).

Every program that jaxpto and sim compile goes through `jit`. The options are fields of
XLA's DebugOptions, which every backend accepts and only the CPU backend reads:

- no YNNPACK fusions: XLA's CPU backend hands some fusions, among them the small matrix
  reductions of the Riccati recursion (5x5 products under vmap, one call per stage), to the
  YNNPACK library. For these shapes its own loops are faster, with the same iterates
  (README, "Benchmarks").
- XLA's classic elemental emitters instead of its MLIR fusion emitters
  (`xla_cpu_use_fusion_emitters`). jaxpto's programs are many small fusions inside nested
  loops (the SQP's, the QP's, the Riccati sweeps', the episode's), and the fusion emitters
  spend longer generating code for them that runs no faster. With the classic emitters the
  batched SQP takes 14-42 % less time to compile and 13-31 % less to run at 6 to 1024 candidates,
  with bitwise the same iterates (README, "Benchmarks", 2026-12-24).
"""

from __future__ import annotations

import os
import time
from collections.abc import Hashable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

COMPILER_OPTIONS = {
    "xla_cpu_experimental_ynn_fusion_type": "",   # no YNNPACK fusions
    "xla_cpu_use_fusion_emitters": False,         # the classic elemental emitters
}


def jit(fun, **kwargs):
    """`jax.jit(fun, **kwargs)` compiled with `COMPILER_OPTIONS`."""
    return jax.jit(fun, compiler_options=COMPILER_OPTIONS, **kwargs)


_PROGRAMS: dict = {}   # (key, input signature) -> compiled program, oldest first
KEPT_PROGRAMS = 32     # compile_once keeps the most recent ones (a sweep over configs compiles many)


def compile_once(key: Hashable, lower, *args):
    """`lower(*args).compile()`, once per process for each key and each signature of args
    (their tree structure, shapes and dtypes): later calls return the same executable (of the
    KEPT_PROGRAMS most recently compiled or used).

    lower: a function of the traced inputs args returning a `jax.stages.Lowered` (e.g.
    `jit(f, static_argnames=...).lower` with the static arguments bound); key: hashable,
    everything else that decides the program (those static arguments, a closure's constants).
    Returns (the compiled program, its compile time in s: 0.0 when an earlier call compiled it).
    """
    leaves, treedef = jax.tree.flatten(args)
    signature = (key, treedef, tuple((np.shape(a), str(jnp.result_type(a))) for a in leaves))
    if signature in _PROGRAMS:
        _PROGRAMS[signature] = _PROGRAMS.pop(signature)              # the most recent again
        return _PROGRAMS[signature], 0.0
    start = time.perf_counter()
    compiled = lower(*args).compile()
    compile_s = time.perf_counter() - start
    _PROGRAMS[signature] = compiled
    while len(_PROGRAMS) > KEPT_PROGRAMS:
        del _PROGRAMS[next(iter(_PROGRAMS))]
    return compiled, compile_s


def cache_directory(environ: Mapping[str, str], configured: str | None) -> str | None:
    """Where `use_persistent_cache` keeps compiled programs: the directory JAX is already
    configured with (jax_compilation_cache_dir, e.g. from JAX_COMPILATION_CACHE_DIR); else
    JAXPTO_CACHE_DIR, where "off" (or "") means no cache; else $XDG_CACHE_HOME/jaxpto/xla,
    ~/.cache/jaxpto/xla without it. None: no cache."""
    if configured:
        return configured
    own = environ.get("JAXPTO_CACHE_DIR")
    if own is not None:
        return None if own.strip().lower() in ("", "off") else own
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxpto", "xla")


def use_persistent_cache() -> str | None:
    """Let JAX keep the programs this process compiles on disk (`cache_directory`), so that a
    later process loads them instead of compiling them again (programs that compile in under
    a second are not kept: JAX's jax_persistent_cache_min_compile_time_secs). Changes JAX's
    configuration for the process: for entry points (`python -m sim`), not on import.
    Returns the directory, or None for no cache."""
    directory = cache_directory(os.environ, jax.config.jax_compilation_cache_dir)
    if directory is not None:
        jax.config.update("jax_compilation_cache_dir", directory)
    return directory
