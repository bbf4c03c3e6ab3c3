"""Table II: our metrics beside the paper's and the independent reference's (SPEC §8)."""

from __future__ import annotations

import math

COLUMNS = ("e_mean", "e_max", "S_min", "d_min", "collisions", "P_safe", "A_mean", "T_solve_ms",
           "L_long", "P_LC")

# The paper's Table II (ACADO, C++ threads, Ryzen 5 5600G); P_LC of PTO1 is undefined.
PAPER = {
    "pto1": dict(e_mean=2.136, e_max=6.527, S_min=1.635, P_safe=100, A_mean=0.116,
                 T_solve_ms=23.096, L_long=256.159),
    "pto3": dict(e_mean=0.182, e_max=0.668, S_min=2.760, P_safe=100, A_mean=0.148,
                 T_solve_ms=24.553, L_long=293.705, P_LC=100),
    "pto6": dict(e_mean=0.166, e_max=0.518, S_min=3.195, P_safe=100, A_mean=0.150,
                 T_solve_ms=28.690, L_long=294.407, P_LC=100),
}
# The independent CasADi + IPOPT reproduction of the paper's formulation with lambda = 5e5 (SPEC §8;
# the `reproduction` preset).
REFERENCE = {
    "pto1": dict(e_mean=3.79, L_long=223.0, P_safe=100, collisions=0),
    "pto3": dict(e_mean=0.063, e_max=0.35, S_min=2.58, L_long=298.1, P_LC=99.0, P_safe=100,
                 collisions=2),
    "pto6": dict(e_mean=0.134, e_max=1.04, S_min=3.06, L_long=296.2, P_LC=99.5, P_safe=100,
                 collisions=0),
}


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if isinstance(value, float) and math.isinf(value):
        return "inf"
    if isinstance(value, float) and math.isnan(value):
        return "-"
    return f"{value:.3f}"


def table(results: dict, preset: str) -> str:
    """A Markdown table: for each planner in `results` ({name: metrics dict}), our row (its
    source names the preset unless it is `default`) followed by the paper's and the
    reference's rows for comparison; a baseline driver's row (source "baseline") stands alone."""
    header = "| planner | source | " + " | ".join(COLUMNS) + " |"
    lines = [header, "|" + "---|" * (len(COLUMNS) + 2)]
    for name, metrics in results.items():
        ours = "jaxpto" if name in PAPER else "baseline"
        rows = [(ours + ("" if preset == "default" else f" ({preset})"), metrics)]
        if name in PAPER:
            rows += [("paper", PAPER[name]), ("reference", REFERENCE[name])]
        for source, values in rows:
            cells = [_cell(values.get(c)) for c in COLUMNS]
            if name == "pto1" and source.startswith("jaxpto"):
                cells[COLUMNS.index("P_LC")] = "-"
            lines.append(f"| {name.upper()} | {source} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
