"""Rerun recordings (sim/rerun_log.py): a short closed-loop episode written to .rrd, checked
by the rerun CLI (`rerun rrd verify`, `rerun rrd print`) and read back chunk by chunk."""

import dataclasses
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import jaxpto
import sim
from sim import rerun_log
from sim.closed_loop import EpisodeLog
from sim.rerun_log import log_episode, write_recording

rr = pytest.importorskip("rerun")

# 4 SVs, 3 perceived: at least one SV is drawn as not perceived (the same episode as test_plots)
SCENARIO = dict(ego=[0.0, -6.0, 0.0, 15.0, 0.0],
                svs=[[30.0, -6.0, 8.0, 0.0], [20.0, -10.0, 9.0, 0.0], [40.0, -2.0, 10.0, 0.0],
                     [-15.0, -2.0, 11.0, 0.0]],
                sv_v_des=[8.0, 9.0, 10.0, 11.0], duration=2.0)
ROOT_ENTITIES = [   # relative to the episode's root; score/c<b> for each candidate b
    "scene/road/edges", "scene/road/lane_lines", "scene/ev", "scene/svs", "scene/candidates",
    "scene/sv_predictions", "scene/fail_safe", "plots/speed/v", "plots/speed/v_ref", "plots/cruise_error",
    "plots/acceleration", "plots/min_h/now", "plots/min_h/plan", "plots/target_lane",
    "plots/solve_time", "plots/score/c0", "plots/score/c1", "plots/score/c2"]


def rerun_cli():
    """The `rerun` executable of this environment (beside the interpreter), else on PATH."""
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else shutil.which("rerun")


def run_cli(*args):
    exe = rerun_cli()
    if exe is None:
        pytest.skip("the `rerun` CLI (installed with rerun-sdk) is not on PATH nor beside python")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120)


def entity_paths(path) -> set[str]:
    """Entity paths holding data in an .rrd, from `rerun rrd print` (blueprint ones left out)."""
    out = run_cli("rrd", "print", str(path))
    assert out.returncode == 0, out.stderr
    found = set(re.findall(r" - (/\S+) - data columns", out.stdout))
    return {p for p in found if not p.startswith(("/view/", "/container/", "/viewport", "/__"))}


def read_recording(path) -> dict:
    """{entity path: pyarrow table of its temporal rows sorted by sim_time} of the recording."""
    import pyarrow as pa
    chunks = {}
    for chunk in rr.chunk.RrdReader(path).stream().to_chunks():
        if not chunk.is_static and "sim_time" in chunk.timeline_names:
            chunks.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    tables = {}
    for entity, batches in chunks.items():
        table = pa.Table.from_batches(batches).combine_chunks()
        tables[entity] = table.sort_by("sim_time")
    return tables


def seconds(table) -> np.ndarray:
    return table.column("sim_time").to_numpy().astype("timedelta64[ns]").astype(np.int64) * 1e-9


def rgba(packed) -> np.ndarray:
    """Rerun's packed 0xRRGGBBAA colours -> (..., 4) uint8."""
    packed = np.asarray(packed, np.uint32)
    return np.stack([(packed >> s) & 0xFF for s in (24, 16, 8, 0)], axis=-1)


@pytest.fixture(scope="module")
def log():
    log = sim.run_episode(sim.Scenario(**SCENARIO),
                          jaxpto.Planner(jaxpto.PlannerConfig.reproduction(horizon=20), "pto3"), time_steps=False)
    # stand-ins: measured step times (timing the steps would compile the step again), some
    # unchosen candidates marked inadmissible (rare in a real episode: x_1 inside an SV's
    # ellipse), so that both kinds of paths are drawn, and at every fifth step from the
    # second the fail-safe driving (the safe formulation's, when no candidate is admissible:
    # choice -1), along a path of its own
    plan = log.info
    unchosen = np.arange(plan.x.shape[1]) != plan.choice[:, None]
    admissible = plan.admissible & ~(unchosen & (np.arange(log.n_steps) % 3 == 0)[:, None])
    engaged = np.arange(log.n_steps) % 5 == 1
    braking = plan.x[:, 0] + np.array([0.0, -1.0, 0.0, 0.0, 0.0])
    info = plan._replace(admissible=admissible, choice=np.where(engaged, -1, plan.choice), fail_safe=engaged,
                         fail_safe_x=np.where(engaged[:, None, None], braking, plan.fail_safe_x))
    return dataclasses.replace(log, solve_times=np.linspace(0.01, 0.02, log.n_steps), info=info)


@pytest.fixture(scope="module")
def recording(log, tmp_path_factory):
    path = tmp_path_factory.mktemp("rerun") / "episode.rrd"
    write_recording({"pto3": log}, path)
    return path


@pytest.fixture(scope="module")
def tables(recording):
    if not hasattr(rr, "chunk"):
        pytest.skip("rerun.chunk (reading .rrd files from Python) needs rerun-sdk >= 0.41")
    return read_recording(recording)


def test_recording_verifies(recording):
    out = run_cli("rrd", "verify", str(recording))
    assert out.returncode == 0, out.stdout + out.stderr


def test_recording_holds_the_documented_entities(recording):
    paths = entity_paths(recording)
    assert paths >= {f"/pto3/{entity}" for entity in ROOT_ENTITIES}
    # every entity the recording holds is in the module docstring (copied into the README)
    for path in paths - {"/pto3/" + e for e in ROOT_ENTITIES if e.startswith("plots/score/")}:
        assert path.replace("/pto3/", "<root>/", 1).lstrip("/") in rerun_log.__doc__, path
    assert "<root>/plots/score/c<b>" in rerun_log.__doc__


def test_ev_footprint_and_timeline(log, tables):
    ev = tables["/pto3/scene/ev"]
    K = log.n_steps
    np.testing.assert_allclose(seconds(ev), np.arange(K + 1) * 0.1, atol=1e-9)
    strips = ev.column("LineStrips2D:strips").to_pylist()
    assert all(len(row) == 1 for row in strips)                     # one rectangle per time
    first = np.array(strips[0][0])                                  # closed: 5 points
    np.testing.assert_allclose(first[0], first[-1])
    # the EV starts at (0, -6) with heading 0: a 5.6 m x 2.0 m box centred there
    np.testing.assert_allclose(np.sort(np.unique(first[:, 0])), [-2.8, 2.8], atol=1e-5)
    np.testing.assert_allclose(np.sort(np.unique(first[:, 1])), [-7.0, -5.0], atol=1e-5)
    # later rectangles are centred on the logged positions and keep the footprint's size
    for k in (K // 2, K):
        box = np.array(strips[k][0])[:4]
        np.testing.assert_allclose(box.mean(axis=0), log.ego[k, :2], atol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(box[0] - box[1]), 5.6, atol=1e-4)
        np.testing.assert_allclose(np.linalg.norm(box[1] - box[2]), 2.0, atol=1e-4)
    assert ev.column("LineStrips2D:labels").to_pylist()[0] == ["EV 15.0 m/s"]


def test_svs_coloured_by_perception(log, tables):
    svs = tables["/pto3/scene/svs"]
    n = log.svs.shape[1]
    colors = svs.column("LineStrips2D:colors").to_pylist()
    labels = svs.column("LineStrips2D:labels").to_pylist()
    for k in range(log.n_steps):
        assert len(colors[k]) == n and len(labels[k]) == n
        perceived = set(log.info.perceived_index[k][log.info.perceived_index[k] >= 0])
        c = rgba(colors[k])
        yellow = (c[:, 0] > 200) & (c[:, 1] > 150) & (c[:, 2] < 100)
        blue = (c[:, 2] > 200) & (c[:, 0] < 150)
        assert set(np.nonzero(yellow)[0]) == perceived
        assert set(np.nonzero(blue)[0]) == set(range(n)) - perceived
    assert 0 < len(perceived) < n          # both kinds are drawn in this scenario
    assert labels[0][0] == f"{log.svs[0, 0, 2]:.1f} m/s"


def test_candidates_chosen_red_others_grey(log, tables):
    cand = tables["/pto3/scene/candidates"]
    K, B, N1 = log.info.x.shape[:3]
    strips = cand.column("LineStrips2D:strips").to_pylist()
    colors = cand.column("LineStrips2D:colors").to_pylist()
    assert len(strips) == K + 1 and strips[-1] == []                # no plan at the final state
    for k in range(K):
        assert len(strips[k]) == B and all(len(s) == N1 for s in strips[k])
        c = rgba(colors[k])
        red = (c[:, 0] > 200) & (c[:, 1] < 100) & (c[:, 2] < 100)
        choice = log.info.choice[k]
        assert list(np.nonzero(red)[0]) == ([choice] if choice >= 0 else [])   # -1: the fail-safe
        if choice >= 0:
            np.testing.assert_allclose(strips[k][choice], log.info.x[k, choice, :, :2], atol=1e-4)
        others = ~red
        assert np.all(c[others, 0] == c[others, 1]) and np.all(c[others, 1] == c[others, 2])
        faint = c[:, 3] < 128
        assert np.all(faint[others] == ~log.info.admissible[k, others])
    assert not log.info.admissible.all()     # both kinds were drawn


def test_fail_safe_path_drawn_red_where_it_drives(log, tables):
    table = tables["/pto3/scene/fail_safe"]
    strips = table.column("LineStrips2D:strips").to_pylist()
    colors = table.column("LineStrips2D:colors").to_pylist()
    engaged = log.info.fail_safe
    assert engaged.any() and not engaged.all()
    assert len(strips) == log.n_steps + 1 and strips[-1] == []
    for k in range(log.n_steps):
        assert len(strips[k]) == int(engaged[k])
        if engaged[k]:
            np.testing.assert_allclose(strips[k][0], log.info.fail_safe_x[k, :, :2], atol=1e-4)
            c = rgba(colors[k])[0]
            assert c[0] > 200 and c[1] < 100 and c[2] < 100


def test_sv_predictions_are_constant_velocity(log, tables):
    pred = tables["/pto3/scene/sv_predictions"].column("LineStrips2D:strips").to_pylist()
    N = log.cfg.horizon
    k = 3
    index = log.info.perceived_index[k][log.info.perceived_index[k] >= 0]
    assert len(pred[k]) == len(index) and pred[-1] == []
    for path, i in zip(pred[k], index):
        path = np.array(path)
        assert path.shape == (N + 1, 2)
        np.testing.assert_allclose(path[0], log.svs[k, i, :2], atol=1e-4)
        np.testing.assert_allclose(path[-1], log.svs[k, i, :2] + N * 0.1 * log.svs[k, i, 2:], atol=1e-3)


def test_time_series_values(log, tables):
    def scalars(entity):
        table = tables[f"/pto3/plots/{entity}"]
        return seconds(table), np.array([v[0] for v in table.column("Scalars:scalars").to_pylist()])

    K = log.n_steps
    t, e = scalars("cruise_error")
    np.testing.assert_allclose(t, np.arange(K + 1) * 0.1, atol=1e-9)
    np.testing.assert_allclose(e, np.abs(log.ego[:, 3] - 15.0))
    np.testing.assert_allclose(scalars("speed/v")[1], log.ego[:, 3])
    np.testing.assert_allclose(scalars("speed/v_ref")[1], log.info.v_ref)
    np.testing.assert_allclose(scalars("acceleration")[1], log.inputs[:, 0])
    np.testing.assert_allclose(scalars("solve_time")[1], 1e3 * log.solve_times)
    lanes = {-10.0: 0, -6.0: 1, -2.0: 2}
    np.testing.assert_array_equal(scalars("target_lane")[1], [lanes[y] for y in log.info.y_goal])
    # min h now: the barrier of x_k against the SVs perceived at step k (an ellipse 3 m x 2 m)
    t, h = scalars("min_h/now")
    k = 0
    index = log.info.perceived_index[k][log.info.perceived_index[k] >= 0]
    d = log.svs[k, index, :2] - log.ego[k, :2]
    np.testing.assert_allclose(h[0], np.min((d[:, 0] / 3.0) ** 2 + (d[:, 1] / 2.0) ** 2 - 1.0))
    # the chosen candidate's minimum h, none where the fail-safe drives
    chosen = np.nonzero(log.info.choice >= 0)[0]
    t, h = scalars("min_h/plan")
    np.testing.assert_allclose(t, chosen * 0.1, atol=1e-9)
    np.testing.assert_allclose(h, log.info.min_h[chosen, log.info.choice[chosen]])
    # each candidate's score, only at the steps where it is admissible
    for b in range(len(log.policy.targets)):
        t, s = scalars(f"score/c{b}")
        admissible = log.info.admissible[:, b]
        np.testing.assert_allclose(t, np.nonzero(admissible)[0] * 0.1, atol=1e-9)
        np.testing.assert_allclose(s, log.info.score[admissible, b])


def test_several_planners_get_their_own_roots_and_a_blueprint(log, tmp_path):
    path = tmp_path / "two.rrd"
    write_recording({"a": log, "b": dataclasses.replace(log, solve_times=None)}, path)
    assert run_cli("rrd", "verify", str(path)).returncode == 0
    paths = entity_paths(path)
    assert {"/a/scene/ev", "/b/scene/ev", "/a/plots/solve_time"} <= paths
    assert "/b/plots/solve_time" not in paths            # not measured, not logged
    if hasattr(rr, "chunk"):
        assert len(rr.chunk.RrdReader(path).blueprints()) == 1


def test_single_log_is_named_by_its_planner(log, tmp_path):
    path = tmp_path / "one.rrd"
    write_recording(log, path)
    assert "/pto3/scene/ev" in entity_paths(path)


def test_log_episode_into_the_current_recording(log, tmp_path):
    path = tmp_path / "current.rrd"
    rec = rr.RecordingStream("jaxpto_test")
    rec.save(path)
    with rec:
        log_episode(log, "mine")
    assert run_cli("rrd", "verify", str(path)).returncode == 0
    assert {"/mine/scene/ev", "/mine/plots/cruise_error"} <= entity_paths(path)


def test_bad_arguments(log, tmp_path):
    with pytest.raises(ValueError, match="path"):
        write_recording(log)
    with pytest.raises(ValueError, match="'/'"):
        write_recording({"a/b": log}, tmp_path / "x.rrd")
    with pytest.raises(ValueError, match="EpisodeLog"):
        write_recording({}, tmp_path / "x.rrd")
    with pytest.raises(ValueError, match="EpisodeLog"):
        log_episode(object(), "x")


def synthetic_log(K=200, B=6, N=50, n=9, M=3) -> EpisodeLog:
    """An EpisodeLog of the paper's PTO6 size (20 s at 10 Hz, 6 candidates, 9 SVs), with
    plausible straight-line values (no simulation needed)."""
    rng = np.random.default_rng(0)
    t = np.arange(K + 1) * 0.1
    ego = np.zeros((K + 1, 5))
    ego[:, 0], ego[:, 1], ego[:, 3] = 15 * t, -6.0, 15.0
    svs = np.zeros((K + 1, n, 4))
    svs[..., 0] = 10 * np.arange(n) + 9 * t[:, None]
    svs[..., 1], svs[..., 2] = np.tile([-10.0, -6.0, -2.0], n)[:n], 9.0
    plan_x = np.repeat(ego[:K, None, None, :], B, 1).repeat(N + 1, 2)
    plan_x[..., 0] += 1.5 * np.arange(N + 1)
    plan = jaxpto.Plan(
        u0=np.zeros((K, 2)), choice=np.zeros(K, int), y_goal=np.full(K, -6.0), v_ref=np.full(K, 15.0),
        x=plan_x, u=np.zeros((K, B, N, 2)), status=np.zeros((K, B), int),
        iterations=np.full((K, B), 3), qp_iterations=np.full((K, B), 5), cost=rng.random((K, B)),
        admissible=(rng.random((K, B)) > 0.2) | (np.arange(B) == 0), score=rng.random((K, B)),
        sub_costs=rng.random((K, B, 4)), min_h=rng.random((K, B)), no_safe_candidate=np.zeros(K, bool),
        perceived=np.zeros((K, M, 4)), perceived_mask=np.ones((K, M), bool),
        perceived_index=np.tile(np.arange(M), (K, 1)), separation=np.zeros((K, B)),
        fail_safe=np.zeros(K, bool), fail_safe_x=plan_x[:, 0], fail_safe_clear=np.zeros(K, bool))
    return EpisodeLog(ego=ego, svs=svs, inputs=plan.u0, info=plan,
                      policy=jaxpto.Planner(jaxpto.PlannerConfig.reproduction(), "pto6").policy(),
                      solve_times=np.full(K, 0.03), episode_wall_s=0.0, compile_s=0.0)


def test_full_size_episode_logs():
    """A 20 s PTO6 episode logs into a valid recording (benchmarks: the time it takes)."""
    log = synthetic_log()
    path = Path(tempfile.mkdtemp()) / "full.rrd"
    write_recording({"pto6": log}, path)
    assert run_cli("rrd", "verify", str(path)).returncode == 0


def test_a_baseline_driver_logs_its_scene_and_plots_without_candidates(tmp_path):
    log = sim.run_episode(sim.Scenario(**SCENARIO), sim.driver("idm-mobil", jaxpto.PlannerConfig.reproduction(horizon=20)),
                          time_steps=False)
    path = tmp_path / "driver.rrd"
    write_recording(log, path)
    assert run_cli("rrd", "verify", str(path)).returncode == 0
    paths = entity_paths(path)
    assert {"/idm-mobil/scene/ev", "/idm-mobil/scene/svs", "/idm-mobil/plots/target_lane",
            "/idm-mobil/plots/min_h/now"} <= paths
    assert not any("candidates" in p or "score" in p or "min_h/plan" in p for p in paths)


def test_cli_writes_a_recording(tmp_path):
    from sim.__main__ import main
    path = tmp_path / "cli.rrd"
    # the paper's episode: the program tests/test_closed_loop.py compiles too
    assert main(["--planner", "pto1", "--preset", "reproduction", "--no-timing", "--rerun", str(path)]) == 0
    assert run_cli("rrd", "verify", str(path)).returncode == 0
    assert "/pto1/scene/candidates" in entity_paths(path)
