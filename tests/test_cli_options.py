"""--set NAME=VALUE of `python -m sim`, `python -m sim batch`, `python -m sim highway` and
`python -m sim tune` (sim/cli_options.py): the presets' configs changed as asked, and a
clear error for a name, a value or a combination that PlannerConfig does not accept."""

from __future__ import annotations

import pytest

import jaxpto
from sim.__main__ import parse_args as run_args
from sim.batch_cli import parse_args as batch_args
from sim.cli_options import runs
from sim.highway.cli import parse_args as highway_args
from sim.tune_cli import parse_args as tune_args

PARSERS = [run_args, batch_args, highway_args, tune_args]


def test_set_changes_every_preset_and_every_driver():
    """Fields of each type (float, int, str, tuple) reach the planner under each preset and the
    baseline driver, and nothing else changes."""
    args = batch_args(["--planner", "all", "--preset", "default", "reproduction",
                       "--set", "rss_braking=8", "n_perceived=6", "safety=paper", "lanes=-10,-6,-2"])
    changes = dict(rss_braking=8.0, n_perceived=6, safety="paper", lanes=(-10.0, -6.0, -2.0))
    expected = {"default": jaxpto.PlannerConfig(**changes), "reproduction": jaxpto.PlannerConfig.reproduction(**changes)}
    selected = runs(args)
    assert {run.preset for run in selected} == set(expected)
    for run in selected:
        assert run.policy.cfg == expected[run.preset], run.label
    assert all(run.policy.cfg == jaxpto.PlannerConfig() for run in runs(batch_args(["--preset", "default"])))


@pytest.mark.parametrize("parse", PARSERS, ids=["run", "batch", "highway", "tune"])
@pytest.mark.parametrize("item, message", [
    ("nope=1", "not NAME=VALUE with NAME a field of jaxpto.PlannerConfig"),
    ("rss_braking", "not NAME=VALUE"),
    ("horizon=5.5", "horizon needs a value of type int"),
    ("lanes=a,b", "lanes needs a value of type tuple"),
    ("a_min=3", "need finite a_min < a_max"),                  # PlannerConfig's own check
    ("safety=safest", "safety must be 'safe' or 'paper'"),
])
def test_set_refuses_what_planner_config_does_not_accept(parse, item, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        parse(["--set", item])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("item, message", [("v_goal=20", "comes from --v-goal"), ("lanes=-8,-4", "comes from the road")])
def test_highway_refuses_to_set_what_its_road_and_v_goal_decide(item, message, capsys):
    with pytest.raises(SystemExit):
        highway_args(["--set", item])
    assert message in capsys.readouterr().err
