"""Scenario (sim/scenario.py): validation, the paper's values, JSON, pytree behaviour."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sim
from sim.scenario import Scenario, stack_scenarios

EGO = [0.0, -6.0, 0.0, 15.0, 0.0]
SVS = [[20.0, -6.0, 8.0, 0.0], [40.0, -2.0, 9.0, 0.0]]
V_DES = [9.0, 10.0]


def make(**changes):
    kwargs = dict(ego=EGO, svs=SVS, sv_v_des=V_DES, duration=5.0)
    kwargs.update(changes)
    return Scenario(**kwargs)


# --------------------------------------------------------------------------- paper
def test_paper_scenario_values():
    scn = sim.paper_scenario()
    # SPEC §7, row by row: [ox, oy, vx, vy] and desired speed
    expected = [
        ([-10, -10, 9.5, 0], 10), ([25, -10, 8.5, 0], 8), ([60, -10, 9.0, 0], 12),
        ([70, -6, 8, 0], 9.5), ([85, -6, 8.5, 0], 8.5), ([100, -6, 9.2, 0], 9.0),
        ([130, -2, 10, 0], 8.0), ([110, -2, 8, 0], 8.5), ([160, -2, 12, 0], 9.2)]
    np.testing.assert_array_equal(np.asarray(scn.svs), [row for row, _ in expected])
    np.testing.assert_array_equal(np.asarray(scn.sv_v_des), [v for _, v in expected])
    np.testing.assert_array_equal(np.asarray(scn.ego), [0, -6, 0, 15, 0])
    assert scn.duration == 20.0 and scn.dt == 0.1 and scn.n_steps == 200 and scn.n_svs == 9
    assert scn.ego.dtype == jnp.float64 and scn.svs.dtype == jnp.float64


def test_constructor_as_in_spec():
    scn = sim.Scenario(ego=np.array(EGO), svs=np.array(SVS), sv_v_des=np.array(V_DES),
                       duration=20.0)
    assert scn.n_steps == 200
    assert isinstance(scn.svs, np.ndarray) and scn.svs.shape == (2, 4) and scn.svs.dtype == np.float64
    assert not scn.svs.flags.writeable                # frozen, like the scenario


def test_no_svs():
    for empty in ([], np.zeros((0, 4))):
        scn = make(svs=empty, sv_v_des=[])
        assert scn.svs.shape == (0, 4) and scn.sv_v_des.shape == (0,) and scn.n_svs == 0


def test_n_steps_of_non_round_duration():
    assert make(duration=0.3).n_steps == 3          # 0.3 / 0.1 = 2.9999999999999996
    assert make(duration=12.7).n_steps == 127


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize("changes, field", [
    (dict(ego=[0.0, -6.0, 0.0, 15.0]), "ego"),
    (dict(ego=[[0.0, -6.0, 0.0, 15.0, 0.0]]), "ego"),
    (dict(svs=[[20.0, -6.0, 8.0]]), "svs"),
    (dict(svs=[20.0, -6.0, 8.0, 0.0]), "svs"),
    (dict(sv_v_des=[9.0]), "sv_v_des"),
    (dict(sv_v_des=[[9.0, 10.0]]), "sv_v_des"),
    (dict(ego=[0.0, np.nan, 0.0, 15.0, 0.0]), "ego"),
    (dict(svs=[[20.0, -6.0, np.inf, 0.0], [40.0, -2.0, 9.0, 0.0]]), "svs"),
    (dict(sv_v_des=[9.0, np.nan]), "sv_v_des"),
    (dict(sv_v_des=[9.0, -1.0]), "sv_v_des"),
    (dict(svs=[[20.0, -6.0, -8.0, 0.0], [40.0, -2.0, 9.0, 0.0]]), "svs"),
    (dict(ego="fast"), "ego"),
    (dict(svs=[[20.0, -6.0, 8.0, 0.0], [40.0, -2.0]]), "svs"),        # ragged
    (dict(duration=0.0), "duration"),
    (dict(duration=-5.0), "duration"),
    (dict(duration=0.25), "duration"),                                # 2.5 steps
    (dict(duration=float("nan")), "duration"),
    (dict(dt=0.0), "dt"),
])
def test_bad_input_names_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        make(**changes)


def test_overlapping_vehicles_are_rejected():
    # EV vs SV: 5.5 m ahead in the same lane overlaps (cars are 5.6 m long)
    with pytest.raises(ValueError, match=r"svs.*\[0\].*ego"):
        make(svs=[[5.5, -6.0, 8.0, 0.0], [40.0, -2.0, 9.0, 0.0]])
    # rotated EV: the front corner of an EV heading 0.2 rad reaches 2.943 m ahead
    with pytest.raises(ValueError, match="ego"):
        make(ego=[0.0, -6.0, 0.2, 15.0, 0.0], svs=[[5.7, -6.0, 8.0, 0.0], [40.0, -2.0, 9.0, 0.0]])
    make(svs=[[5.7, -6.0, 8.0, 0.0], [40.0, -2.0, 9.0, 0.0]])     # unrotated: a 0.1 m gap
    # SV vs SV
    with pytest.raises(ValueError, match=r"svs.*\(0, 1\)"):
        make(svs=[[40.0, -2.0, 8.0, 0.0], [44.0, -2.5, 9.0, 0.0]])
    make(svs=[[40.0, -2.0, 8.0, 0.0], [40.0, -6.0, 9.0, 0.0]])    # side by side, next lanes


# --------------------------------------------------------------------------- JSON
def test_json_round_trip(tmp_path):
    scn = sim.paper_scenario()
    path = tmp_path / "paper.json"
    scn.to_json(path)
    data = json.loads(path.read_text())
    assert data["svs"][3] == [70.0, -6.0, 8.0, 0.0] and data["duration"] == 20.0
    back = Scenario.from_json(path)
    for name in ("ego", "svs", "sv_v_des"):
        np.testing.assert_array_equal(np.asarray(getattr(back, name)), np.asarray(getattr(scn, name)))
    assert (back.duration, back.dt) == (scn.duration, scn.dt)


def test_from_dict_without_dt():
    scn = Scenario.from_dict({"ego": EGO, "svs": SVS, "sv_v_des": V_DES, "duration": 3})
    assert scn.dt == 0.1 and scn.n_steps == 30


@pytest.mark.parametrize("field", ["ego", "svs", "sv_v_des", "duration"])
def test_json_missing_field(tmp_path, field):
    data = {"ego": EGO, "svs": SVS, "sv_v_des": V_DES, "duration": 20.0}
    del data[field]
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=f"missing.*{field}"):
        Scenario.from_json(path)


@pytest.mark.parametrize("field, value", [
    ("ego", [0, -6, 0, "15", 0]), ("svs", [[20, -6, 8, None]]), ("sv_v_des", [True, 1.0]),
    ("duration", "20 s"), ("svs", {"ox": 20}),
])
def test_json_malformed_field(field, value):
    data = {"ego": EGO, "svs": SVS, "sv_v_des": V_DES, "duration": 20.0, field: value}
    with pytest.raises(ValueError, match=field):
        Scenario.from_dict(data)


def test_json_unknown_field_and_non_object(tmp_path):
    with pytest.raises(ValueError, match="sv_vdes"):
        Scenario.from_dict({"ego": EGO, "svs": SVS, "sv_v_des": V_DES, "duration": 1.0,
                            "sv_vdes": V_DES})
    with pytest.raises(ValueError, match="object"):
        Scenario.from_dict([EGO, SVS])


def test_malformed_json_text(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"ego": [0, -6, 0, 15, 0], "svs": [[20, -6, 8, 0]')
    with pytest.raises(ValueError, match="malformed JSON"):
        Scenario.from_json(path)


def test_json_refuses_a_batch(tmp_path):
    with pytest.raises(ValueError, match="batch"):
        stack_scenarios([make(), make()]).to_json(tmp_path / "b.json")


# --------------------------------------------------------------------------- pytree
def test_pytree_leaves_and_static_fields():
    scn = make()
    leaves, treedef = jax.tree.flatten(scn)
    # ego, svs, sv_v_des, then the seven per-SV behaviour fields
    assert [leaf.shape for leaf in leaves] == [(5,), (2, 4), (2,)] + [(2,)] * 7
    # duration and dt are static: a jitted function sees them as Python numbers
    steps = jax.jit(lambda s: jnp.zeros(s.n_steps))(scn)
    assert steps.shape == (50,)
    shifted = jax.tree.map(lambda a: a + 1.0, scn)
    assert isinstance(shifted, Scenario) and shifted.duration == 5.0
    np.testing.assert_allclose(np.asarray(shifted.ego), np.asarray(EGO) + 1.0)
    # unflattening never validates: leaves of any shape are fine
    odd = jax.tree.unflatten(treedef, [jnp.zeros(3), jnp.zeros(1), jnp.zeros(7)] + [jnp.zeros(2)] * 7)
    assert odd.svs.shape == (1,)


def test_built_inside_jit_and_vmap():
    def speed_of_first_sv(vx):
        scn = Scenario(ego=jnp.array(EGO), svs=jnp.array(SVS).at[0, 2].set(vx),
                       sv_v_des=V_DES, duration=1.0)
        return scn.svs[0, 2] + scn.sv_v_des[1]

    out = jax.jit(jax.vmap(speed_of_first_sv))(jnp.array([1.0, 2.0]))
    np.testing.assert_allclose(np.asarray(out), [11.0, 12.0])


def test_stack_and_vmap():
    a, b = make(), make(ego=[1.0, -6.0, 0.0, 12.0, 0.0])
    batch = stack_scenarios([a, b])
    assert batch.ego.shape == (2, 5) and batch.svs.shape == (2, 2, 4)
    assert batch.sv_v_des.shape == (2, 2) and batch.n_steps == 50 and batch.n_svs == 2
    speeds = jax.vmap(lambda s: s.ego[3])(batch)
    np.testing.assert_array_equal(np.asarray(speeds), [15.0, 12.0])
    with pytest.raises(ValueError, match="SVs"):
        stack_scenarios([a, make(svs=SVS[:1], sv_v_des=V_DES[:1])])
    with pytest.raises(ValueError, match="duration"):
        stack_scenarios([a, make(duration=6.0)])
    with pytest.raises(ValueError):
        stack_scenarios([])


# --------------------------------------------------------------------------- behaviour modes
def test_behaviour_defaults_to_idm_only_and_round_trips(tmp_path):
    assert not np.any(np.asarray(make().behaviour.lane_changes))
    assert np.all(np.isinf(np.asarray(make().behaviour.brake_time)))
    batch = sim.random_scenarios(jax.random.key(1), 4, sim.SETTINGS["mixed"])
    for i in range(4):
        scn = sim.scenario_at(batch, i)
        path = tmp_path / f"s{i}.json"
        scn.to_json(path)
        text = path.read_text()
        assert "Infinity" not in text                     # "never" is null: standard JSON
        back = Scenario.from_json(path)
        for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(scn)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("field, value, message", [
    ("brake_time", [1.0], r"behaviour.brake_time must have shape \(2,\)"),
    ("brake_decel", [3.0, float("nan")], "behaviour.brake_decel must be finite"),
    ("speed_change_time", [-1.0, None], "behaviour.speed_change_time must be >= 0 or inf"),
    ("lane_changes", [1, 0], "behaviour.lane_changes: expected true/false"),
    ("cut_in", "yes", "behaviour.cut_in: expected a list"),
])
def test_malformed_behaviour(field, value, message):
    data = make().to_dict()
    data["behaviour"][field] = value
    with pytest.raises(ValueError, match=message):
        Scenario.from_dict(data)


def test_behaviour_fields_must_all_be_there():
    data = make().to_dict()
    del data["behaviour"]["cut_in"]
    with pytest.raises(ValueError, match="missing field.*cut_in"):
        Scenario.from_dict(data)


def test_cli_reports_a_bad_scenario_as_an_error(tmp_path, capsys):
    """`python -m sim` exits with status 2 and `error: ...` (no traceback) for a scenario it
    cannot run: a directory instead of a file, or a time step other than the planner's."""
    from sim.__main__ import main

    assert main(["--scenario", str(tmp_path), "--no-timing"]) == 2
    assert "error:" in capsys.readouterr().err
    path = tmp_path / "dt.json"
    path.write_text(json.dumps({**sim.paper_scenario().to_dict(), "dt": 0.2}))
    assert main(["--scenario", str(path), "--no-timing"]) == 2
    assert "differs from the planner's" in capsys.readouterr().err
