"""PNG figures of closed-loop episodes, like the paper's (`python -m sim --plot DIR`).

`write_figures(logs, out_dir)` writes, for {planner name: EpisodeLog}:

- `cruise_error.png`: |v - v_goal| (m/s) against time, every planner on one axis;
- `target_lane.png`: the chosen candidate's lane against time, one row per planner;
- `solve_time.png`: the planning step's wall time (ms) against time (planners that measured it);
- `snapshots_<name>.png` per planner: the road, the EV (red) and SV (yellow: perceived,
  blue: not) footprints and, for a planner, every candidate's planned path (chosen red,
  admissible grey, inadmissible faint; where the fail-safe drives, its braking path red), at
  four times (t = 0, 5, 10, 15 s for a 20 s episode).

`write_batch_figures(episodes, out_dir)` writes, for {(planner, traffic setting): per-episode
metrics of `run_batch`}, `batch_<setting>.png`: per metric of `sim.stats.DISTRIBUTIONS`,
the histogram of every planner (`python -m sim batch --plot DIR`).

`tuning_figure(result, path)` draws a tuning run's loss and parameters against the
iteration (`python -m sim tune --out DIR`).

matplotlib is optional: it is imported when a figure is drawn (Agg canvas, no display,
the global pyplot backend untouched).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from jaxpto.geometry import footprint_corners
from jaxpto.planner import Plan
from jaxpto.road import lane_index

from .closed_loop import EpisodeLog
from .metrics import perceived_indices
from .surrogate import LossWeights

EV_COLOR = "#e62828"
SV_PERCEIVED_COLOR = "#f0c800"
SV_OTHER_COLOR = "#4682f0"
CHOSEN_COLOR = "#ff2828"
CANDIDATE_COLOR = "#808080"


def _figure(**kwargs):
    """A matplotlib Figure on an Agg canvas (headless), or an ImportError saying what to install."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:
        raise ImportError("sim.plots needs matplotlib, an optional dependency: "
                          "pip install matplotlib") from err
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=120)
    return path


def _time(log: EpisodeLog, n: int) -> np.ndarray:
    """t_k = k dt (s) for k = 0..n-1."""
    return np.arange(n) * log.cfg.dt


def cruise_error_figure(logs: Mapping[str, EpisodeLog], path: Path) -> Path:
    """|v_k - v_goal| (m/s) for k = 0..K, every planner on one axis."""
    fig = _figure(figsize=(8, 3.5), layout="constrained")
    ax = fig.add_subplot()
    for name, log in logs.items():
        ax.plot(_time(log, len(log.ego)), np.abs(log.ego[:, 3] - log.cfg.v_goal), label=name.upper())
    ax.set(xlabel="t (s)", ylabel="|v - v_goal| (m/s)", title="Cruise error")
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def target_lane_figure(logs: Mapping[str, EpisodeLog], path: Path) -> Path:
    """The chosen candidate's lane at each step, one row per planner."""
    fig = _figure(figsize=(8, 1.3 + 1.2 * len(logs)), layout="constrained")
    axes = fig.subplots(len(logs), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (name, log) in zip(axes, logs.items()):
        lanes = log.cfg.lanes
        ax.step(_time(log, log.n_steps), np.asarray(lane_index(log.info.y_goal, lanes)), where="post")
        ax.set_yticks(range(len(lanes)), [f"{i} ({y:g} m)" for i, y in enumerate(sorted(lanes))])
        ax.set_ylim(-0.5, len(lanes) - 0.5)
        ax.set_ylabel(name.upper())
        ax.grid(alpha=0.3)
    axes[0].set_title("Chosen target lane (0 = right)")
    axes[-1].set_xlabel("t (s)")
    return _save(fig, path)


def solve_time_figure(logs: Mapping[str, EpisodeLog], path: Path) -> Path:
    """Wall time of each planning step (ms), planners with measured solve_times."""
    fig = _figure(figsize=(8, 3.5), layout="constrained")
    ax = fig.add_subplot()
    for name, log in logs.items():
        times = 1e3 * np.asarray(log.solve_times)
        ax.plot(_time(log, len(times)), times, label=f"{name.upper()} (mean {times.mean():.2f} ms)")
    ax.set(xlabel="t (s)", ylabel="T_solve (ms)", title="Planning step wall time")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def snapshot_steps(log: EpisodeLog, count: int = 4) -> np.ndarray:
    """`count` evenly spaced step indices k in [0, K): t = 0, 5, 10, 15 s for a 20 s episode."""
    return np.unique(np.floor(np.linspace(0, log.n_steps, count + 1)[:-1]).astype(int))


def _draw_snapshot(ax, log: EpisodeLog, k: int, name: str, perceived_index) -> None:
    """Road, footprints and candidates' paths at step k on the axis `ax` (m, equal aspect);
    perceived_index (M,): the SVs perceived at step k (-1: none)."""
    from matplotlib.patches import Polygon

    info, cfg = log.info, log.cfg
    x_ev = log.ego[k]
    plan = info.x[k] if isinstance(info, Plan) else x_ev[None, None]    # (B, N+1, 5)
    x_lo, x_hi = x_ev[0] - 25.0, max(plan[..., 0].max(), x_ev[0] + 40.0) + 10.0
    lanes = np.sort(np.asarray(cfg.lanes, float))
    half = 0.5 * (np.min(np.diff(lanes)) if len(lanes) > 1 else 4.0)
    for y in (lanes[0] - half, lanes[-1] + half):
        ax.axhline(y, color="k", lw=1.2)
    for y in 0.5 * (lanes[1:] + lanes[:-1]):
        ax.axhline(y, color="0.5", lw=0.8, ls=(0, (6, 6)))

    perceived = set(int(i) for i in perceived_index if i >= 0)
    for i, sv in enumerate(log.svs[k]):
        corners = np.asarray(footprint_corners(sv[0], sv[1], 0.0))
        color = SV_PERCEIVED_COLOR if i in perceived else SV_OTHER_COLOR
        ax.add_patch(Polygon(corners, closed=True, fc=color, ec="k", lw=0.6, zorder=3))
    if isinstance(info, Plan):
        for b in range(plan.shape[0]):
            if b == info.choice[k]:
                continue
            ax.plot(plan[b, :, 0], plan[b, :, 1], color=CANDIDATE_COLOR, lw=1.0, zorder=2,
                    alpha=0.9 if info.admissible[k, b] else 0.25,
                    ls="-" if info.admissible[k, b] else "--")
        chosen = info.fail_safe_x[k] if info.choice[k] < 0 else plan[info.choice[k]]   # -1: the fail-safe
        ax.plot(chosen[:, 0], chosen[:, 1], color=CHOSEN_COLOR, lw=1.8, zorder=4)
    ev = np.asarray(footprint_corners(x_ev[0], x_ev[1], x_ev[2]))
    ax.add_patch(Polygon(ev, closed=True, fc=EV_COLOR, ec="k", lw=0.6, zorder=5))

    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(lanes[0] - half - 1.0, lanes[-1] + half + 1.0)
    ax.set_aspect("equal")
    ax.set_title(f"{name.upper()}, t = {k * cfg.dt:.1f} s: v = {x_ev[3]:.1f} m/s, target lane "
                 f"{int(lane_index(info.y_goal[k], lanes))}, v_ref = {info.v_ref[k]:g} m/s",
                 fontsize=9)
    ax.set_ylabel("y (m)")


def snapshots_figure(log: EpisodeLog, name: str, path: Path) -> Path:
    """Trajectory snapshots of one episode at `snapshot_steps(log)`."""
    ks = snapshot_steps(log)
    fig = _figure(figsize=(11, 0.4 + 1.9 * len(ks)), layout="constrained")
    axes = fig.subplots(len(ks), 1, squeeze=False)[:, 0]
    perceived = perceived_indices(log)
    for ax, k in zip(axes, ks):
        _draw_snapshot(ax, log, int(k), name, perceived[k])
    axes[-1].set_xlabel("x (m)")
    return _save(fig, path)


def write_figures(logs: EpisodeLog | Mapping[str, EpisodeLog], out_dir) -> list[Path]:
    """Write the PNG figures (module docstring) of {name: EpisodeLog} (or one EpisodeLog,
    named by its planner) into out_dir (created if missing). Returns the paths written."""
    if isinstance(logs, EpisodeLog):
        logs = {logs.name: logs}
    if not isinstance(logs, Mapping) or not logs:
        raise ValueError("logs must be an EpisodeLog or a non-empty dict {name: EpisodeLog}")
    for name, log in logs.items():
        if not isinstance(log, EpisodeLog):
            raise ValueError(f"logs[{name!r}] must be a sim.EpisodeLog, got {type(log).__name__}")
        if log.n_steps < 1:
            raise ValueError(f"logs[{name!r}] has no steps")
    _figure()                                  # fail early, before creating out_dir
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [cruise_error_figure(logs, out / "cruise_error.png"),
             target_lane_figure(logs, out / "target_lane.png")]
    timed = {name: log for name, log in logs.items() if log.solve_times is not None}
    if timed:
        paths.append(solve_time_figure(timed, out / "solve_time.png"))
    for name, log in logs.items():
        paths.append(snapshots_figure(log, name, out / f"snapshots_{name}.png"))
    return paths


def write_batch_figures(episodes: Mapping, out_dir) -> list[Path]:
    """Histograms of the per-episode metrics, one figure per traffic setting (module
    docstring). episodes: {(planner, setting): {metric: (n,) array}}. Returns the paths."""
    from .stats import DISTRIBUTIONS

    if not isinstance(episodes, Mapping) or not episodes:
        raise ValueError("episodes must be a non-empty dict {(planner, setting): metrics}")
    _figure()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for setting in dict.fromkeys(setting for _, setting in episodes):
        runs = {planner: m for (planner, s), m in episodes.items() if s == setting}
        fig = _figure(figsize=(3.2 * len(DISTRIBUTIONS), 3.0), layout="constrained")
        for ax, metric in zip(fig.subplots(1, len(DISTRIBUTIONS)), DISTRIBUTIONS):
            values = {p: np.asarray(m[metric], float) for p, m in runs.items()}
            finite = np.concatenate([v[np.isfinite(v)] for v in values.values()])
            bins = np.linspace(finite.min(), finite.max(), 31) if finite.size and np.ptp(finite) > 0 else 10
            for planner, v in values.items():
                ax.hist(v[np.isfinite(v)], bins=bins, histtype="step", label=planner.upper())
            ax.set_xlabel(metric)
        fig.axes[0].set_ylabel("episodes")
        fig.axes[0].legend()
        fig.suptitle(f"{len(next(iter(values.values())))} random scenarios, traffic '{setting}'")
        paths.append(_save(fig, out / f"batch_{setting}.png"))
    return paths


def tuning_figure(result, path) -> Path:
    """The tuning run of `sim.tune` (a `TuneResult`): the training loss and its weighted
    terms against the iteration (left, log scale), and each parameter relative to its
    starting value (right, log scale); the best iteration marked. Returns the path."""
    fig = _figure(figsize=(10.0, 3.6), layout="constrained")
    loss_ax, param_ax = fig.subplots(1, 2)
    iterations = np.arange(result.loss.size)
    loss_ax.semilogy(iterations, result.loss, "k-", label="loss")
    for name in LossWeights._fields:
        if np.all(result.terms[name] > 0):
            loss_ax.semilogy(iterations, result.terms[name], "--", label=name + " (unweighted)")
    param_ax.axhline(1.0, color="0.8")
    for name, values in result.values.items():
        param_ax.semilogy(np.arange(values.size), values / values[0], label=f"{name} ({values[0]:.3g} -> {values[result.best]:.3g})")
    for ax in (loss_ax, param_ax):
        ax.axvline(result.best, color="0.6", linestyle=":")
        ax.set_xlabel("iteration")
        ax.legend(fontsize="small")
    loss_ax.set_ylabel("training loss")
    param_ax.set_ylabel("value / starting value")
    fig.suptitle("tuning on the closed-loop surrogate (dotted: the best iteration)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return _save(fig, path)
