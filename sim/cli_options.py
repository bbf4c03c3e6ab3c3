"""Command-line options shared by `python -m sim` and `python -m sim batch`: which drivers of
the EV to run (the planner's candidate sets and the baseline drivers) and with which preset."""

from __future__ import annotations

import argparse

import jaxpto
from jaxpto.candidates import PRESETS
from jaxpto.policy import Policy

from .drivers import DRIVERS, driver

PLANNERS = PRESETS + DRIVERS     # what --planner names: the candidate sets, then the baselines


def add_planner_options(parser: argparse.ArgumentParser) -> None:
    """--planner pto1|pto3|pto6|idm-mobil|idm-lane|all and --preset default|paper."""
    parser.add_argument("--planner", choices=PLANNERS + ("all",), default="all",
                        help="which driver of the EV to run: a candidate set of the planner, or a "
                             "baseline driver (idm-mobil: IDM with MOBIL lane changes, idm-lane: IDM "
                             "lane keeping); default: all")
    parser.add_argument("--preset", choices=("default", "paper"), default="default",
                        help="planner parameters: 'default' (safety weight lambda = 5e5, reproduces "
                             "the paper's behaviour) or 'paper' (every value as printed, lambda = 5)")


def planners(args: argparse.Namespace) -> tuple:
    """The driver names that --planner selects."""
    return PLANNERS if args.planner == "all" else (args.planner,)


def planner_config(args: argparse.Namespace) -> jaxpto.PlannerConfig:
    """The PlannerConfig of --preset."""
    return jaxpto.PlannerConfig() if args.preset == "default" else jaxpto.PlannerConfig.paper()


def make_policy(name: str, cfg: jaxpto.PlannerConfig) -> Policy:
    """The policy a --planner name stands for: the planner with that candidate set, or the
    baseline driver, with the config cfg."""
    return driver(name, cfg) if name in DRIVERS else jaxpto.Planner(cfg, name).policy()
