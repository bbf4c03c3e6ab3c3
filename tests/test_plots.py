"""PNG figures (sim/plots.py): written for a short closed-loop episode, valid, non-blank,
and a clear error when matplotlib is missing."""

import dataclasses
import struct
import sys
import types

import numpy as np
import pytest

import jaxpto
import sim
from sim.plots import snapshot_steps, write_figures

# the same episode as tests/test_rerun.py (one compilation when both run)
SCENARIO = dict(ego=[0.0, -6.0, 0.0, 15.0, 0.0],
                svs=[[30.0, -6.0, 8.0, 0.0], [20.0, -10.0, 9.0, 0.0], [40.0, -2.0, 10.0, 0.0],
                     [-15.0, -2.0, 11.0, 0.0]],
                sv_v_des=[8.0, 9.0, 10.0, 11.0], duration=2.0)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def log():
    return sim.run_episode(sim.Scenario(**SCENARIO),
                           jaxpto.Planner(jaxpto.PlannerConfig.reproduction(horizon=20), "pto3"), time_steps=False)


@pytest.fixture
def mpl_image():
    return pytest.importorskip("matplotlib.image")


def png_size(path) -> tuple[int, int]:
    """(width, height) in pixels from a PNG's header, after checking its signature."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR", path
    return struct.unpack(">II", data[16:24])


def test_figures_are_written_as_valid_pngs(mpl_image, log, tmp_path):
    timed = dataclasses.replace(log, solve_times=np.linspace(0.01, 0.02, log.n_steps))
    paths = write_figures({"pto3": timed, "other": log}, tmp_path / "figs")
    names = sorted(p.name for p in paths)
    assert names == sorted(["cruise_error.png", "target_lane.png", "solve_time.png",
                            "snapshots_pto3.png", "snapshots_other.png"])
    for path in paths:
        assert path.parent == tmp_path / "figs" and path.stat().st_size > 10_000, path
        width, height = png_size(path)
        assert width >= 600 and height >= 300, (path, width, height)
        pixels = mpl_image.imread(path)                 # decodes, and is not one flat colour
        assert pixels.shape[:2] == (height, width) and pixels[..., :3].std() > 0.05


def test_no_solve_time_figure_without_measurements(mpl_image, log, tmp_path):
    paths = write_figures(log, tmp_path)                # one EpisodeLog: named by its planner
    assert sorted(p.name for p in paths) == ["cruise_error.png", "snapshots_pto3.png",
                                              "target_lane.png"]
    assert all(p.exists() for p in paths)


def test_snapshots_at_the_papers_times():
    twenty_seconds = types.SimpleNamespace(n_steps=200)
    assert list(snapshot_steps(twenty_seconds)) == [0, 50, 100, 150]   # t = 0, 5, 10, 15 s
    assert list(snapshot_steps(types.SimpleNamespace(n_steps=2))) == [0, 1]


def test_bad_arguments(log, tmp_path):
    with pytest.raises(ValueError, match="EpisodeLog"):
        write_figures({}, tmp_path)
    with pytest.raises(ValueError, match="EpisodeLog"):
        write_figures({"x": object()}, tmp_path)


def test_missing_matplotlib_says_what_to_install(log, tmp_path, monkeypatch):
    for name in ("matplotlib", "matplotlib.figure", "matplotlib.backends.backend_agg"):
        monkeypatch.setitem(sys.modules, name, None)    # `import` now raises ImportError
    with pytest.raises(ImportError, match="pip install matplotlib"):
        write_figures({"pto3": log}, tmp_path / "figs")
    assert not (tmp_path / "figs").exists()


@pytest.mark.parametrize("fail_safe", [False, True])
def test_snapshot_draws_the_path_the_ev_follows_in_red(mpl_image, log, fail_safe):
    """The red path is the chosen candidate's, or, where the fail-safe drives (choice -1, the
    safe formulation with no admissible candidate), its braking path; the candidates are then
    all grey."""
    from matplotlib.colors import to_hex
    from sim.metrics import perceived_indices
    from sim.plots import CANDIDATE_COLOR, CHOSEN_COLOR, _draw_snapshot, _figure

    k, plan = 3, log.info
    if fail_safe:    # a stand-in for a fail-safe step: its path 1 m right of candidate 0's
        choice, fail_safe_x = plan.choice.copy(), plan.fail_safe_x.copy()
        choice[k], fail_safe_x[k] = -1, plan.x[k, 0] + np.array([0.0, -1.0, 0.0, 0.0, 0.0])
        log = dataclasses.replace(log, info=plan._replace(choice=choice, fail_safe_x=fail_safe_x))
    ax = _figure().subplots()
    _draw_snapshot(ax, log, k, "pto3", perceived_indices(log)[k])
    paths = {CHOSEN_COLOR: [], CANDIDATE_COLOR: []}
    for line in ax.lines:                 # the plans: N + 1 points (the lane lines have 2)
        data = np.column_stack(line.get_data())
        if len(data) == plan.x.shape[2]:
            paths[to_hex(line.get_color())].append(data)
    (red,) = paths[CHOSEN_COLOR]
    expected = log.info.fail_safe_x[k] if fail_safe else plan.x[k, plan.choice[k]]
    np.testing.assert_allclose(red, expected[:, :2])
    assert len(paths[CANDIDATE_COLOR]) == plan.x.shape[1] - (0 if fail_safe else 1)
