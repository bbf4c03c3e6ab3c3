"""Command-line options shared by `python -m sim` and `python -m sim batch`: which drivers of
the EV to run (the planner's candidate sets and the baseline drivers) and with which presets."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import NamedTuple

import jaxpto
from jaxpto.candidates import PRESETS
from jaxpto.policy import Policy

from .drivers import DRIVERS, driver

PLANNERS = PRESETS + DRIVERS     # what --planner names: the candidate sets, then the baselines
# what --preset names: the safe formulation (PlannerConfig()), the paper's formulation with
# lambda = 5e5 (the Table II reproduction) and every value as printed (lambda = 5)
CONFIGS = {"default": jaxpto.PlannerConfig, "reproduction": jaxpto.PlannerConfig.reproduction,
           "paper": jaxpto.PlannerConfig.paper}


class Run(NamedTuple):
    """One driver of the EV to run: label (the planner's name, with '-<preset>' after the
    first preset), preset, name (a --planner name), policy."""

    label: str
    preset: str
    name: str
    policy: Policy


def add_planner_options(parser: argparse.ArgumentParser) -> None:
    """--planner pto1|pto3|pto6|idm-mobil|idm-lane|all and --preset default|reproduction|paper ..."""
    parser.add_argument("--planner", choices=PLANNERS + ("all",), default="all",
                        help="which driver of the EV to run: a candidate set of the planner, or a "
                             "baseline driver (idm-mobil: IDM with MOBIL lane changes, idm-lane: IDM "
                             "lane keeping); default: all")
    parser.add_argument("--preset", choices=tuple(CONFIGS), nargs="+", default=["default", "reproduction"],
                        help="the planner's parameters, one or more: 'default' (the safe formulation), "
                             "'reproduction' (the paper's formulation with lambda = 5e5, which "
                             "reproduces its behaviour) and/or 'paper' (every value as printed, "
                             "lambda = 5); default: default reproduction")


def planner_config(preset: str) -> jaxpto.PlannerConfig:
    """The PlannerConfig of a --preset name."""
    return CONFIGS[preset]()


def runs(args: argparse.Namespace) -> list[Run]:
    """What --planner and --preset select (`select_runs`)."""
    return select_runs(PLANNERS if args.planner == "all" else (args.planner,), args.preset)


def select_runs(names, presets, configure: Callable | None = None) -> list[Run]:
    """Each candidate set of `names` under each of `presets`, and each baseline driver of
    `names` once (they use only the EV's bounds, which the presets share). configure: None,
    or a function of a preset's PlannerConfig that returns the one to drive with (another
    cruise speed, another road's lanes)."""
    out = []
    for i, preset in enumerate(dict.fromkeys(presets)):
        cfg = planner_config(preset) if configure is None else configure(planner_config(preset))
        for name in dict.fromkeys(names):
            if name in DRIVERS:
                if i == 0:
                    out.append(Run(name, preset, name, driver(name, cfg)))
            else:
                label = name if i == 0 else f"{name}-{preset}"
                out.append(Run(label, preset, name, jaxpto.Planner(cfg, name).policy()))
    return out
