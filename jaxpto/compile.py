"""How jaxpto's programs are compiled: `jit` is `jax.jit` with the XLA options they run best with.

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

import jax

COMPILER_OPTIONS = {
    "xla_cpu_experimental_ynn_fusion_type": "",   # no YNNPACK fusions
    "xla_cpu_use_fusion_emitters": False,         # the classic elemental emitters
}


def jit(fun, **kwargs):
    """`jax.jit(fun, **kwargs)` compiled with `COMPILER_OPTIONS`."""
    return jax.jit(fun, compiler_options=COMPILER_OPTIONS, **kwargs)
