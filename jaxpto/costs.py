"""The objective of one candidate's OCP (SPEC §4) and its Gauss-Newton model (SPEC §5).

J = sum_{k<N} [ q_py (py_k - y_g)^2 + q_v (v_k - v_ref)^2 + sum_i w_k H(h_ik) + r_a a_k^2
                + r_od omega_dot_k^2 ]  + qt_py (py_N - y_g)^2 + qt_theta theta_N^2 + qt_omega omega_N^2

The tracking and input terms are quadratic: their Hessian is exact and constant. The safety
term psi(h) = w H(h) is convex over the nonlinear barrier h(x): its generalised Gauss-Newton
block is max(psi''(h), 0) grad h grad h' (the psi'(h) hess h part is dropped).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .config import Ellipse, PlannerConfig
from .model import NX, PX, PY

H_FLOOR = -1.0 + 1e-6   # H is evaluated at max(h, H_FLOOR): finite when centres coincide


class OCPParams(NamedTuple):
    """The data of one candidate's OCP.

    x0 (5,) initial state; svs (N+1, M, 4) predicted perceived SVs per step;
    mask (M,) bool, which SVs are real; y_goal (), v_ref () the candidate's target;
    separation: the SVs of the separation constraints (`jaxpto.separation.Separation`), or
    None for an OCP without them (the paper's formulation).
    """

    x0: jax.Array
    svs: jax.Array
    mask: jax.Array
    y_goal: jax.Array
    v_ref: jax.Array
    separation: Any = None


def barrier(position, svs, ellipse: Ellipse):
    """h = (px - ox)^2 / a^2 + (py - oy)^2 / b^2 - 1 (dimensionless).

    position (..., >=2) the EV's [px, py, ...]; svs (..., >=2) [ox, oy, ...] -> h (...)
    broadcast; ellipse: the semi-axes (a, b) in m (`PlannerConfig.ellipse`).
    """
    dx = position[..., PX] - svs[..., 0]
    dy = position[..., PY] - svs[..., 1]
    return (dx / ellipse.a) ** 2 + (dy / ellipse.b) ** 2 - 1.0


def safety_measure(h, cfg: PlannerConfig):
    """H(h) = 1/(eta + h) (1 - (h - c) / (eps + |h - c|)), at max(h, -1 + 1e-6).

    ~ 2/(eta + h) for h < c, ~ 0 for h > c. (|h - c| is sqrt((h - c)^2) without its
    undefined derivative at h = c.)
    """
    h = jnp.maximum(h, H_FLOOR)
    d = h - cfg.safety_c
    return (1.0 - d / (cfg.safety_eps + jnp.abs(d))) / (cfg.safety_eta + h)


def safety_weights(cfg: PlannerConfig):
    """w_k = lambda exp(-k / gamma) for the stages k = 0..N-1, (N,)."""
    k = jnp.arange(cfg.horizon, dtype=jnp.float64)
    return cfg.safety_lambda * jnp.exp(-k / cfg.safety_gamma)


def _state_weights(cfg: PlannerConfig):
    """Diagonal weights on x - x_ref per stage, (N+1, 5): stages q_py, q_v; terminal
    qt_py, qt_theta, qt_omega."""
    stage = jnp.array([0.0, cfg.q_py, 0.0, cfg.q_v, 0.0])
    terminal = jnp.array([0.0, cfg.qt_py, cfg.qt_theta, 0.0, cfg.qt_omega])
    return jnp.concatenate([jnp.broadcast_to(stage, (cfg.horizon, NX)), terminal[None]])


def _state_reference(p: OCPParams):
    """x_ref = [0, y_g, 0, v_ref, 0] (5,)."""
    zero = jnp.zeros_like(p.y_goal)
    return jnp.stack([zero, p.y_goal, zero, p.v_ref, zero])


def _input_weights(cfg: PlannerConfig):
    return jnp.array([cfg.r_a, cfg.r_omega_dot])


def safety_cost(xs, p: OCPParams, cfg: PlannerConfig):
    """Per-stage safety cost sum_i mask_i w_k H(h_ik) for stages 0..N-1: xs (N+1, 5) -> (N,)."""
    h = barrier(xs[:-1, None, :], p.svs[:-1], cfg.ellipse)            # (N, M)
    per_sv = jnp.where(p.mask[None, :], safety_measure(h, cfg), 0.0)
    return safety_weights(cfg) * jnp.sum(per_sv, axis=-1)


def objective(xs, us, p: OCPParams, cfg: PlannerConfig):
    """J of SPEC §4 (scalar). xs (N+1, 5), us (N, 2)."""
    tracking = jnp.sum(_state_weights(cfg) * (xs - _state_reference(p)) ** 2)
    inputs = jnp.sum(_input_weights(cfg) * us ** 2)
    return tracking + inputs + jnp.sum(safety_cost(xs, p, cfg))


class QuadraticModel(NamedTuple):
    """Gradient and generalised Gauss-Newton Hessian of J at (xs, us).

    gx (N+1, 5), Hx (N+1, 5, 5), gu (N, 2), Hu (N, 2, 2).
    """

    gx: jax.Array
    Hx: jax.Array
    gu: jax.Array
    Hu: jax.Array


def quadratic_model(xs, us, p: OCPParams, cfg: PlannerConfig) -> QuadraticModel:
    """The GGN model of J: exact for the quadratic terms, max(psi'', 0) grad h grad h' for
    the safety term (psi' and psi'' by automatic differentiation of H)."""
    wx, wu = _state_weights(cfg), _input_weights(cfg)
    gx = 2.0 * wx * (xs - _state_reference(p))
    Hx = 2.0 * wx[:, :, None] * jnp.eye(NX)
    gu = 2.0 * wu * us
    Hu = jnp.broadcast_to(2.0 * jnp.diag(wu), us.shape + (2,))

    h = barrier(xs[:-1, None, :], p.svs[:-1], cfg.ellipse)            # (N, M)
    dH = jax.vmap(jax.vmap(jax.grad(lambda t: safety_measure(t, cfg))))(h)
    d2H = jax.vmap(jax.vmap(jax.grad(jax.grad(lambda t: safety_measure(t, cfg)))))(h)
    w = safety_weights(cfg)[:, None] * p.mask[None, :]                # (N, M)
    dpsi, d2psi = w * dH, jnp.maximum(w * d2H, 0.0)
    # grad h = [2 dx / a^2, 2 dy / b^2, 0, 0, 0]
    grad_h = jnp.stack([2.0 * (xs[:-1, None, PX] - p.svs[:-1, :, 0]) / cfg.ell_a ** 2,
                        2.0 * (xs[:-1, None, PY] - p.svs[:-1, :, 1]) / cfg.ell_b ** 2], axis=-1)
    g_pos = jnp.sum(dpsi[..., None] * grad_h, axis=1)                  # (N, 2)
    H_pos = jnp.sum(d2psi[..., None, None] * grad_h[..., :, None] * grad_h[..., None, :], axis=1)
    gx = gx.at[:-1, PX:PY + 1].add(g_pos)
    Hx = Hx.at[:-1, PX:PY + 1, PX:PY + 1].add(H_pos)
    return QuadraticModel(gx, Hx, gu, Hu)
