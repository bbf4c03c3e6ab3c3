"""Statistics of many episodes: rates with Wilson intervals and metric distributions.

`summarise(metrics)` takes the per-episode metrics of `run_batch` (name -> (n,) array) and
returns what a comparison table cites; `table(summaries)` prints them as markdown.
"""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054            # two-sided 95 % normal quantile
DISTRIBUTIONS = ("e_mean", "L_long", "S_min", "A_mean", "P_LC")


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n (n >= 1): (low, high) in [0, 1].
    Unlike the normal approximation it stays inside [0, 1] and is not empty at k = 0."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k = {k}, n = {n}")
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def rate(hit) -> dict:
    """The rate of True in hit (n,) bool: dict of k, n, rate and its 95 % Wilson interval (ci)."""
    hit = np.asarray(hit, bool)
    k, n = int(np.sum(hit)), int(hit.size)
    return dict(k=k, n=n, rate=k / n, ci=wilson_interval(k, n))


def format_rate(r: dict) -> str:
    """A `rate` as 'percent [low, high]'."""
    low, high = r["ci"]
    return f"{100 * r['rate']:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def summarise(metrics: dict) -> dict:
    """Rates and distributions over the episodes of one planner and one traffic setting.

    collision: episodes with at least one footprint contact; ev_at_fault: episodes with a
    contact the EV is responsible for (`sim.responsibility`); each a dict of k, n,
    rate and its 95 % Wilson interval (ci). no_safe: mean % of steps with no admissible
    candidate, and no_safe_episodes the share of episodes with such a step; failed: mean %
    of failed candidate solves (these three NaN for a policy without candidates). For each of DISTRIBUTIONS: median, p5, p95.
    """
    n = int(np.size(metrics["contacts"]))
    summary = dict(n=n, collision=rate(np.asarray(metrics["contacts"]) > 0),
                   ev_at_fault=rate(np.asarray(metrics["ev_at_fault"]) > 0),
                   no_safe=float(np.mean(metrics["no_safe"])),
                   no_safe_episodes=(rate(np.asarray(metrics["no_safe"]) > 0) if np.all(np.isfinite(metrics["no_safe"]))
                                     else dict(k=0, n=n, rate=math.nan, ci=(math.nan, math.nan))),
                   failed=float(np.mean(metrics["failed"])))
    for name in DISTRIBUTIONS:
        values = np.asarray(metrics[name], float)
        p5, median, p95 = np.percentile(values, [5, 50, 95])
        summary[name] = dict(median=float(median), p5=float(p5), p95=float(p95))
    return summary


def _number(value: float, fmt: str) -> str:
    return "-" if math.isnan(value) else format(value, fmt)


def table(summaries: dict) -> str:
    """Markdown table of summaries keyed by (planner, traffic setting)."""
    head = ("| planner | traffic | n | collision % [95% CI] | EV at fault % [95% CI] | no-safe steps % "
            "| episodes with a no-safe step % | " + " | ".join(f"{d} median (p5, p95)" for d in DISTRIBUTIONS) + " |")
    lines = [head, "|" + "---|" * (7 + len(DISTRIBUTIONS))]
    for (planner, setting), s in summaries.items():
        dists = " | ".join(f"{s[d]['median']:.3g} ({s[d]['p5']:.3g}, {s[d]['p95']:.3g})" for d in DISTRIBUTIONS)
        lines.append(f"| {planner.upper()} | {setting} | {s['n']} | {format_rate(s['collision'])} | "
                     f"{format_rate(s['ev_at_fault'])} | {_number(s['no_safe'], '.2f')} | "
                     f"{_number(100 * s['no_safe_episodes']['rate'], '.1f')} | {dists} |")
    return "\n".join(lines)
