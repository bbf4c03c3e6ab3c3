"""How jaxpto's programs are compiled: `jit` is `jax.jit` with the XLA options they run best with.

XLA's CPU backend hands some fusions, among them the small matrix reductions of the Riccati
recursion (5x5 products under vmap, one call per stage), to the YNNPACK library. For these
shapes its own loops are faster, with the same iterates (README, "Benchmarks"). The options
are fields of XLA's DebugOptions, which every backend accepts and only the CPU backend reads.
"""

from __future__ import annotations

import jax

COMPILER_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}   # no YNNPACK fusions


def jit(fun, **kwargs):
    """`jax.jit(fun, **kwargs)` compiled with `COMPILER_OPTIONS`."""
    return jax.jit(fun, compiler_options=COMPILER_OPTIONS, **kwargs)
