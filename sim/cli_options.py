"""Command-line options shared by `python -m sim`, `python -m sim batch` and `python -m sim
highway`: which drivers of the EV to run (the planner's candidate sets and the baseline
drivers), with which presets, and which fields of the presets' configs to change (--set)."""

from __future__ import annotations

import argparse
import dataclasses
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
    """--planner pto1|pto3|pto6|idm-mobil|idm-lane|all, --preset default|reproduction|paper ...
    and --set NAME=VALUE ... (`add_config_overrides`)."""
    parser.add_argument("--planner", choices=PLANNERS + ("all",), default="all",
                        help="which driver of the EV to run: a candidate set of the planner, or a "
                             "baseline driver (idm-mobil: IDM with MOBIL lane changes, idm-lane: IDM "
                             "lane keeping); default: all")
    parser.add_argument("--preset", choices=tuple(CONFIGS), nargs="+", default=["default", "reproduction"],
                        help="the planner's parameters, one or more: 'default' (the safe formulation), "
                             "'reproduction' (the paper's formulation with lambda = 5e5, which "
                             "reproduces its behaviour) and/or 'paper' (every value as printed, "
                             "lambda = 5); default: default reproduction")
    add_config_overrides(parser)


def config_override(text: str) -> tuple[str, object]:
    """One --set item, NAME=VALUE, as (name, value): a field of PlannerConfig and the value in
    the type of its default (a tuple's values comma-separated); argparse.ArgumentTypeError,
    naming the problem, otherwise."""
    name, sep, value = text.partition("=")
    fields = {f.name: f.default for f in dataclasses.fields(jaxpto.PlannerConfig)}
    if not sep or name not in fields:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not NAME=VALUE with NAME a field of jaxpto.PlannerConfig ({', '.join(fields)})")
    kind = type(fields[name])
    try:
        if kind is tuple:
            return name, tuple(float(v) for v in value.split(","))
        return name, kind(value) if kind in (int, float) else value
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} needs a value of type {kind.__name__}, got {value!r}") from None


def add_config_overrides(parser: argparse.ArgumentParser) -> None:
    """--set NAME=VALUE ...: fields of every preset's PlannerConfig to change (`config_override`);
    a parser that has it checks the result with `check_config_overrides`."""
    parser.add_argument("--set", dest="overrides", nargs="+", type=config_override, default=[],
                        metavar="NAME=VALUE",
                        help="change fields of every preset's PlannerConfig, e.g. --set rss_braking=8 "
                             "n_perceived=6 (a tuple's values comma-separated: lanes=-10,-6,-2)")


def check_config_overrides(parser: argparse.ArgumentParser, args: argparse.Namespace, presets=None) -> None:
    """parser.error, with PlannerConfig's reason, unless every preset changed by --set is a
    valid PlannerConfig. presets: their names (default: args.preset, those of --preset)."""
    for preset in dict.fromkeys(args.preset if presets is None else presets):
        try:
            planner_config(preset, args.overrides)
        except ValueError as err:
            parser.error(f"--set{describe_overrides(args.overrides)} on preset '{preset}': {err}")


def describe_overrides(overrides) -> str:
    """' NAME=VALUE ...' of the --set changes, for headings and errors ('' without any)."""
    return "".join(f" {name}={value:g}" if isinstance(value, float) else f" {name}={value}"
                   for name, value in overrides)


def planner_config(preset: str, overrides=()) -> jaxpto.PlannerConfig:
    """The PlannerConfig of a --preset name, with the (name, value) changes of --set."""
    return CONFIGS[preset]().replace(**dict(overrides))


def runs(args: argparse.Namespace) -> list[Run]:
    """What --planner, --preset and --set select (`select_runs`)."""
    return select_runs(PLANNERS if args.planner == "all" else (args.planner,), args.preset,
                       overrides=args.overrides)


def select_runs(names, presets, configure: Callable | None = None, overrides=()) -> list[Run]:
    """Each candidate set of `names` under each of `presets`, and each baseline driver of
    `names` once (they use only the EV's bounds, which the presets share). overrides: the
    (name, value) changes of --set, made to every preset's PlannerConfig; configure: None, or
    a function of that config that returns the one to drive with (another cruise speed,
    another road's lanes)."""
    out = []
    for i, preset in enumerate(dict.fromkeys(presets)):
        cfg = planner_config(preset, overrides)
        cfg = cfg if configure is None else configure(cfg)
        for name in dict.fromkeys(names):
            if name in DRIVERS:
                if i == 0:
                    out.append(Run(name, preset, name, driver(name, cfg)))
            else:
                label = name if i == 0 else f"{name}-{preset}"
                out.append(Run(label, preset, name, jaxpto.Planner(cfg, name).policy()))
    return out
