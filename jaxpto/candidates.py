"""Candidate targets (SPEC §6): each candidate is a lateral goal y_g and a speed reference."""

from __future__ import annotations

import numpy as np

from .config import PlannerConfig

PRESETS = ("pto1", "pto3", "pto6")
# PTO6's centre-lane candidates track these fractions of v_goal ({15, 12, 9, 6} m/s for
# v_goal = 15, SPEC §9.4): overtaking and following manoeuvres in the same lane.
PTO6_SPEED_FRACTIONS = (1.0, 0.8, 0.6, 0.4)


def resolve(candidates, cfg: PlannerConfig) -> np.ndarray:
    """The candidate set as an array (B, 2) of (y_goal m, v_ref m/s).

    candidates: "pto1" (the centre lane), "pto3" (one per lane), "pto6" (outer lanes at
    v_goal and the centre lane at four speeds), or a non-empty sequence of (y_g, v_ref).
    """
    lanes, v = cfg.lanes, cfg.v_goal
    centre = lanes[len(lanes) // 2]
    if isinstance(candidates, str):
        name = candidates.lower()
        if name == "pto1":
            return np.array([[centre, v]])
        if name == "pto3":
            return np.array([[y, v] for y in lanes])
        if name == "pto6":
            outer = [[y, v] for y in lanes if y != centre]
            return np.array(outer[:1] + [[centre, f * v] for f in PTO6_SPEED_FRACTIONS] + outer[1:])
        raise ValueError(f"unknown candidates name {candidates!r}: expected one of {PRESETS} "
                         "or a list of (y_goal, v_ref) pairs")
    try:
        table = np.asarray(candidates, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"candidates must be a name or a list of (y_goal, v_ref) pairs: {err}") from None
    if table.ndim != 2 or table.shape[0] < 1 or table.shape[1] != 2:
        raise ValueError(f"candidates must have shape (B, 2) of (y_goal, v_ref), got {table.shape}")
    if not np.all(np.isfinite(table)):
        raise ValueError("candidates contain NaN or inf")
    if np.any(table[:, 0] < cfg.py_min) or np.any(table[:, 0] > cfg.py_max):
        raise ValueError(f"candidate y_goal outside the road bounds [{cfg.py_min}, {cfg.py_max}]")
    if np.any(table[:, 1] < cfg.v_min) or np.any(table[:, 1] > cfg.v_max):
        raise ValueError(f"candidate v_ref outside the speed bounds [{cfg.v_min}, {cfg.v_max}]")
    return table
