"""Command-line options shared by `python -m sim` and `python -m sim batch`: which candidate
sets to run and with which parameter preset."""

from __future__ import annotations

import argparse

import jaxpto
from jaxpto.candidates import PRESETS as PLANNERS


def add_planner_options(parser: argparse.ArgumentParser) -> None:
    """--planner pto1|pto3|pto6|all and --preset default|paper."""
    parser.add_argument("--planner", choices=PLANNERS + ("all",), default="all",
                        help="which candidate set to run (default: all three)")
    parser.add_argument("--preset", choices=("default", "paper"), default="default",
                        help="planner parameters: 'default' (safety weight lambda = 5e5, reproduces "
                             "the paper's behaviour) or 'paper' (every value as printed, lambda = 5)")


def planners(args: argparse.Namespace) -> tuple:
    """The candidate-set names that --planner selects."""
    return PLANNERS if args.planner == "all" else (args.planner,)


def planner_config(args: argparse.Namespace) -> jaxpto.PlannerConfig:
    """The PlannerConfig of --preset."""
    return jaxpto.PlannerConfig() if args.preset == "default" else jaxpto.PlannerConfig.paper()
