"""Floating-point precision: jaxpto computes in float64, and importing it changes nothing.

The OCP's weights span 1e3..1e9 (and the state-bound penalty 1e9): in float32 the QPs lose
their multipliers and the SQP its stationarity test, so jaxpto needs JAX's 64-bit mode. It
does not switch that mode on for the whole process when imported (a surprise for a program
that runs a float32 model beside it). Instead:

- the validated entry points (`Planner.init`, `Planner.step`, `solve_ocp`, `sim.run_episode`,
  `sim.run_batch`, `sim.random_scenarios`, the metrics, ...) run inside `float64()`, a scope
  that enables 64-bit mode for the call alone, whatever the process default; they return
  float64 arrays;
- the traceable pieces (`Planner.step_fn`, `Planner.policy()`, `sim.simulate`, `sqp.solve`,
  ...) run under the caller's setting and raise `Float64Required` when they are traced in
  32-bit mode: call them inside `with jaxpto.float64():`, or enable 64-bit mode for the
  process (`jax.config.update("jax_enable_x64", True)` or JAX_ENABLE_X64=1);
- the command lines (`python -m sim ...`) own their process and enable it globally.
"""

from __future__ import annotations

import functools

import jax


class Float64Required(RuntimeError):
    """A jaxpto computation was traced with JAX's 64-bit mode off."""


def float64():
    """A context manager in which JAX's 64-bit mode is on (`jax.enable_x64(True)`)."""
    return jax.enable_x64(True)


def in_float64(fn):
    """Decorator: run `fn` inside `float64()`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with float64():
            return fn(*args, **kwargs)

    return wrapper


def require_float64(what: str) -> None:
    """Float64Required unless JAX's 64-bit mode is on where this is traced or called."""
    if not jax.config.jax_enable_x64:
        raise Float64Required(
            f"{what} needs float64 (the OCP's weights span 1e3..1e9), but JAX's 64-bit mode is off: "
            "call it inside `with jaxpto.float64():`, or enable it for the process with "
            "jax.config.update('jax_enable_x64', True) or JAX_ENABLE_X64=1")
