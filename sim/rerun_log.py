"""Rerun recordings of closed-loop episodes (`python -m sim --rerun FILE.rrd`).

`write_recording(logs, path)` writes one or several `EpisodeLog`s to an .rrd file (or to a
viewer it spawns) with a blueprint: one tab per planner (the scene above, the plots
below) and, for several planners, a tab comparing their cruise errors. `log_episode(log,
root)` logs one episode into the current recording. Everything is sent column-wise
(`rr.send_columns`, one call per entity), not row by row.

Timeline `sim_time` (a duration, s): state k at t = k dt, k = 0..K; the plan made from
state k at the same time. Scene coordinates: the road frame, x along the road, y to the
left, in m. Entity paths, `<root>` being the policy's name (`pto1`, `pto3`, `pto6`,
`idm-mobil`, ...); the candidates, predictions, plan barrier and scores exist for a planner only:

- `<root>/scene/road/edges` (static): the two road edges, `LineStrips2D`
- `<root>/scene/road/lane_lines` (static): dashed lines between the lanes, `LineStrips2D`
- `<root>/scene/ev`: the EV's footprint (5.6 m x 2.0 m rotated by its heading), red, labelled with its speed, `LineStrips2D`
- `<root>/scene/svs`: the SVs' footprints, yellow if perceived at this step, blue if not, labelled with their speeds, `LineStrips2D`
- `<root>/scene/candidates`: every candidate's planned path (px, py) over the horizon: the chosen one red, admissible ones grey, inadmissible ones faint; labelled with the candidate's target (hover), `LineStrips2D`
- `<root>/scene/fail_safe`: the fail-safe's braking path (px, py) over the horizon, red, at the steps where it drives (the safe formulation, no candidate admissible; none is chosen then), `LineStrips2D`
- `<root>/scene/sv_predictions`: the perceived SVs' constant-velocity predicted paths over the horizon, `LineStrips2D`
- `<root>/plots/speed/v`, `<root>/plots/speed/v_ref`: the EV's speed and the chosen candidate's target speed (m/s), `Scalars`
- `<root>/plots/cruise_error`: |v - v_goal| (m/s), `Scalars`
- `<root>/plots/acceleration`: the applied acceleration a (m/s^2), `Scalars`
- `<root>/plots/min_h/now`: the minimum barrier h between the EV and its perceived SVs at the current state; `<root>/plots/min_h/plan`: the chosen candidate's minimum h over the horizon, at the steps where a candidate is chosen (dimensionless, h < 0 inside the ellipse), `Scalars`
- `<root>/plots/target_lane`: the chosen candidate's lane (0 = right .. 2 = left), `Scalars`
- `<root>/plots/solve_time`: wall time of the planning step (ms; only if it was measured), `Scalars`
- `<root>/plots/score/c<b>`: candidate b's evaluation score, at the steps where it is admissible, `Scalars`

At the final state (k = K) no plan exists: the candidates and predictions are empty and the
SVs keep the colours of the last perception.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from jaxpto.geometry import footprint_corners
from jaxpto.model import predict_svs
from jaxpto.planner import Plan
from jaxpto.road import lane_index

from .closed_loop import EpisodeLog
from .metrics import barrier_now, perceived_indices

TIMELINE = "sim_time"

EV_COLOR = (230, 40, 40, 255)
SV_PERCEIVED_COLOR = (240, 200, 0, 255)
SV_OTHER_COLOR = (70, 130, 240, 255)
CHOSEN_COLOR = (255, 40, 40, 255)
ADMISSIBLE_COLOR = (170, 170, 170, 255)
INADMISSIBLE_COLOR = (170, 170, 170, 50)
PREDICTION_COLOR = (240, 200, 0, 120)
ROAD_COLOR = (210, 210, 210, 255)
LANE_LINE_COLOR = (150, 150, 150, 255)
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
THIN, THICK = rr.Radius.ui_points(0.75), rr.Radius.ui_points(1.5)   # line radii (ui points)


def _closed(corners: np.ndarray) -> np.ndarray:
    """(..., 4, 2) rectangle corners -> (..., 5, 2) closed line strip."""
    return np.concatenate([corners, corners[..., :1, :]], axis=-2)


def _lane_geometry(lanes) -> tuple[np.ndarray, np.ndarray]:
    """Lane centre lines (L,) -> road edges (2,) and lane boundaries (L-1,), y in m."""
    lanes = np.sort(np.asarray(lanes, float))
    half = 0.5 * (np.min(np.diff(lanes)) if len(lanes) > 1 else 4.0)
    return np.array([lanes[0] - half, lanes[-1] + half]), 0.5 * (lanes[1:] + lanes[:-1])


def _target_labels(targets, lanes) -> list[str]:
    """Candidate targets ((y_goal, v_ref), ...) -> 'c<b>: lane i, v m/s'."""
    return [f"c{b}: lane {int(lane_index(y, lanes))}, {v:g} m/s" for b, (y, v) in enumerate(targets)]


def _send_scalars(path: str, times: np.ndarray, values: np.ndarray, recording) -> None:
    """One scalar series at `times` (s)."""
    rr.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                    columns=rr.Scalars.columns(scalars=np.asarray(values, float)),
                    recording=recording)


def _send_strips(path: str, times: np.ndarray, strips: np.ndarray, counts, recording,
                 **fields) -> None:
    """Line strips (S, P, 2) split over the rows `times` (T,) by `counts` (T,) (summing to S);
    fields: per-strip colors (S, 4), labels (S,), radii (S,)."""
    columns = rr.LineStrips2D.columns(strips=np.asarray(strips, np.float32), **fields)
    rr.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                    columns=columns.partition(np.asarray(counts)), recording=recording)


def log_episode(log: EpisodeLog, root: str, *, recording: rr.RecordingStream | None = None) -> None:
    """Log one episode under the entity root `root` (see the module docstring for the paths)
    into `recording` (default: the current recording)."""
    if not isinstance(log, EpisodeLog):
        raise ValueError(f"log must be a sim.EpisodeLog, got {type(log).__name__}")
    if log.n_steps < 1:
        raise ValueError("the episode has no steps")
    _log_scene(log, f"{root}/scene", recording)
    _log_plots(log, f"{root}/plots", root, recording)


def _log_scene(log: EpisodeLog, scene: str, rec) -> None:
    """Road (static), EV, SVs, and for a planner the candidates' paths and SV predictions, at
    t = k dt, k = 0..K."""
    info, cfg = log.info, log.cfg
    K, n = log.n_steps, log.svs.shape[1]
    t = np.arange(K + 1) * cfg.dt                                                  # (K+1,) s
    plan = info if isinstance(info, Plan) else None

    # road, spanning every position the episode shows
    xs = np.concatenate([log.ego[:, 0], log.svs[..., 0].ravel()] + ([plan.x[..., 0].ravel()] if plan else []))
    x_lo, x_hi = np.floor(xs.min()) - 10.0, np.ceil(xs.max()) + 10.0
    edges, boundaries = _lane_geometry(cfg.lanes)
    rr.log(f"{scene}/road/edges", rr.LineStrips2D(
        [[[x_lo, y], [x_hi, y]] for y in edges], colors=ROAD_COLOR, radii=THICK),
        static=True, recording=rec)
    dashes = np.arange(x_lo, x_hi, 12.0)                        # 4 m dashes every 12 m
    rr.log(f"{scene}/road/lane_lines", rr.LineStrips2D(
        [[[x, y], [x + 4.0, y]] for y in boundaries for x in dashes], colors=LANE_LINE_COLOR,
        radii=THIN), static=True, recording=rec)

    # the EV: K+1 footprints rotated by the heading
    ev = _closed(np.asarray(footprint_corners(log.ego[:, 0], log.ego[:, 1], log.ego[:, 2])))
    _send_strips(f"{scene}/ev", t, ev, np.ones(K + 1, int), rec,
                 colors=np.tile(EV_COLOR, (K + 1, 1)), radii=np.full(K + 1, THICK),
                 labels=[f"EV {v:.1f} m/s" for v in log.ego[:, 3]])

    # the SVs: (K+1) x n axis-aligned footprints, coloured by perception (the last
    # step's at the final state)
    svs = log.svs.reshape(-1, 4)
    sv = _closed(np.asarray(footprint_corners(svs[:, 0], svs[:, 1], 0.0)))
    perceived_index = perceived_indices(log)                                       # (K, M)
    index = np.concatenate([perceived_index, perceived_index[-1:]])                # (K+1, M)
    perceived = (index[:, :, None] == np.arange(n)).any(axis=1).reshape(-1, 1)    # ((K+1) n, 1)
    _send_strips(f"{scene}/svs", t, sv, np.full(K + 1, n), rec,
                 colors=np.where(perceived, SV_PERCEIVED_COLOR, SV_OTHER_COLOR),
                 radii=np.full(len(sv), THIN), labels=[f"{v:.1f} m/s" for v in svs[:, 2]])
    if plan is not None:
        _log_plans(log, plan, scene, t, rec)


def _log_plans(log: EpisodeLog, plan: Plan, scene: str, t, rec) -> None:
    """Every candidate's path (K x B strips of N+1 points) and the perceived SVs'
    constant-velocity predictions, none at the final state."""
    cfg, K = log.cfg, log.n_steps
    B = plan.x.shape[1]
    chosen = np.arange(B) == plan.choice[:, None]                                  # (K, B)
    colors = np.where(chosen[..., None], CHOSEN_COLOR,
                      np.where(plan.admissible[..., None], ADMISSIBLE_COLOR, INADMISSIBLE_COLOR))
    rr.log(f"{scene}/candidates", rr.LineStrips2D.from_fields(show_labels=False), static=True,
           recording=rec)
    _send_strips(f"{scene}/candidates", t, plan.x[..., :2].reshape(K * B, -1, 2),
                 [B] * K + [0], rec, colors=colors.reshape(-1, 4),
                 radii=np.where(chosen, THICK, THIN).ravel(),
                 labels=_target_labels(log.policy.targets, cfg.lanes) * K)
    engaged = np.asarray(plan.fail_safe, bool)                                     # (K,)
    n_engaged = int(engaged.sum())
    _send_strips(f"{scene}/fail_safe", t, plan.fail_safe_x[engaged][..., :2], np.append(engaged, False).astype(int),
                 rec, colors=np.tile(CHOSEN_COLOR, (n_engaged, 1)), radii=np.full(n_engaged, THICK))
    k, m = np.nonzero(plan.perceived_index >= 0)                                   # (P,) each
    now = log.svs[k, plan.perceived_index[k, m]]                                   # (P, 4)
    paths = np.asarray(predict_svs(now, cfg.horizon, cfg.dt))[..., :2].swapaxes(0, 1)  # (P, N+1, 2)
    _send_strips(f"{scene}/sv_predictions", t, paths, np.bincount(k, minlength=K + 1), rec,
                 colors=np.tile(PREDICTION_COLOR, (len(paths), 1)), radii=np.full(len(paths), THIN))


def _log_plots(log: EpisodeLog, plots: str, root: str, rec) -> None:
    """The time series: states at t = k dt (k = 0..K), the policy's values at k = 0..K-1."""
    info, cfg, K = log.info, log.cfg, log.n_steps
    t = np.arange(K + 1) * cfg.dt                                                  # (K+1,) s

    def series(path, values, name, color, points=False, keep=None):
        keep = np.isfinite(values) if keep is None else keep & np.isfinite(values)
        style = (rr.SeriesPoints(names=name, colors=color, marker_sizes=2.0) if points
                 else rr.SeriesLines(names=name, colors=color))
        rr.log(f"{plots}/{path}", style, static=True, recording=rec)
        _send_scalars(f"{plots}/{path}", t[:len(values)][keep], np.asarray(values)[keep], rec)

    series("speed/v", log.ego[:, 3], "v (m/s)", (80, 170, 255))
    series("speed/v_ref", info.v_ref, "v_ref, chosen (m/s)", (255, 160, 40))
    series("cruise_error", np.abs(log.ego[:, 3] - cfg.v_goal), f"|v - v_goal|, {root} (m/s)",
           (255, 90, 90))
    series("acceleration", log.inputs[:, 0], "a (m/s^2)", (120, 220, 120))
    # barrier of x_k against the SVs perceived at step k (inf, not logged, if none)
    series("min_h/now", barrier_now(log)[:K], "min h, now", (240, 200, 0))
    series("target_lane", np.asarray(lane_index(info.y_goal, cfg.lanes)), "target lane (0 = right)",
           (200, 120, 255))
    if log.solve_times is not None:
        series("solve_time", 1e3 * np.asarray(log.solve_times), "T_solve (ms)", (160, 160, 160))
    if isinstance(info, Plan):
        chosen = info.choice >= 0                  # -1: the fail-safe drives (no candidate's h)
        series("min_h/plan", info.min_h[np.arange(K), np.maximum(info.choice, 0)], "min h, chosen plan",
               (255, 90, 90), keep=chosen)
        for b, label in enumerate(_target_labels(log.policy.targets, cfg.lanes)):
            series(f"score/c{b}", info.score[:, b], label, PALETTE[b % len(PALETTE)], points=True,
                   keep=info.admissible[:, b])


def blueprint(logs: Mapping[str, EpisodeLog]) -> rrb.Blueprint:
    """One tab per episode root (its scene above a grid of its plots) and, for several
    episodes, a tab comparing their cruise errors."""
    def tab(root, log):
        names = ["speed", "cruise_error", "acceleration", "min_h", "target_lane"]
        names += ["score"] if isinstance(log.info, Plan) else []
        if log.solve_times is not None:
            names.insert(5, "solve_time")
        plots = [rrb.TimeSeriesView(origin=f"{root}/plots/{p}", name=p) for p in names]
        return rrb.Vertical(rrb.Spatial2DView(origin=f"{root}/scene", name=f"{root} scene"),
                            rrb.Grid(*plots, grid_columns=4), row_shares=[2, 3], name=root)
    tabs = [tab(root, log) for root, log in logs.items()]
    if len(logs) > 1:
        tabs.append(rrb.TimeSeriesView(origin="/", name="cruise error, all planners",
                                       contents=[f"{root}/plots/cruise_error" for root in logs]))
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=False)


def write_recording(logs: EpisodeLog | Mapping[str, EpisodeLog], path=None, *,
                    spawn: bool = False, application_id: str = "jaxpto") -> None:
    """Write episodes to a Rerun recording: `path` an .rrd file and/or `spawn` a viewer.

    logs: one EpisodeLog (logged under its planner's name) or {root name: EpisodeLog},
    each logged under its own entity root (see the module docstring).
    """
    if isinstance(logs, EpisodeLog):
        logs = {logs.name: logs}
    if not isinstance(logs, Mapping) or not logs:
        raise ValueError("logs must be an EpisodeLog or a non-empty dict {name: EpisodeLog}")
    if path is None and not spawn:
        raise ValueError("give a path to write an .rrd file, spawn=True for a viewer, or both")
    for name in logs:
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"episode names must be non-empty strings without '/', got {name!r}")
    rec = rr.RecordingStream(application_id)
    sinks = []
    if spawn:
        rr.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(path)))
    rec.set_sinks(*sinks, default_blueprint=blueprint(logs))
    with rec:                                   # flushes and finalises the file on exit
        for name, log in logs.items():
            log_episode(log, name, recording=rec)
