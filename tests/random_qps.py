"""Random box-constrained QPs with OCP structure, their solution by IPOPT and their KKT
residuals: the references the QP methods (`interior_point`, `active_set`, `qp_step`) and the
Riccati recursion are tested against."""

import casadi as ca
import jax.numpy as jnp
import numpy as np

from jaxpto import qp as box_qp

N, NX, NU = 12, 5, 2


def random_qp(seed, soft=False, tight=0.4):
    """A random OCP-structured QP whose unconstrained optimum violates many bounds."""
    rng = np.random.default_rng(seed)
    Q = np.stack([(lambda M: M @ M.T * 0.2)(rng.normal(size=(NX, NX))) for _ in range(N + 1)])
    R = np.stack([np.diag(rng.uniform(0.5, 2.0, NU)) for _ in range(N)])
    S = 0.1 * rng.normal(size=(N, NU, NX))
    A = np.eye(NX) + 0.1 * rng.normal(size=(N, NX, NX))
    B = 0.3 * rng.normal(size=(N, NX, NU))
    b = 0.05 * rng.normal(size=(N, NX))
    x_init = rng.uniform(-0.2, 0.2, NX)
    q, r = 4.0 * rng.normal(size=(N + 1, NX)), 4.0 * rng.normal(size=(N, NU))
    xl, xu = np.full((N + 1, NX), -1.0), np.full((N + 1, NX), 1.0)
    xl[:, 0], xu[:, 0] = -np.inf, np.inf                        # a free state component
    ul, uu = np.full((N, NU), -tight), np.full((N, NU), tight)
    xp = np.full((N + 1, NX), 50.0 if soft else np.inf)
    up = np.full((N, NU), np.inf)
    return box_qp.BoxQP(*(jnp.asarray(a) for a in (Q, q, R, r, S, A, B, b, x_init, xl, xu, xp, ul, uu, up)))


def ipopt_qp(qp: box_qp.BoxQP):
    """The same QP by IPOPT (soft bounds as explicit slack variables)."""
    P = {k: np.asarray(v) for k, v in qp._asdict().items()}
    opti = ca.Opti()
    X, U = opti.variable(N + 1, NX), opti.variable(N, NU)
    J = 0
    for k in range(N + 1):
        J += 0.5 * X[k, :] @ P["Q"][k] @ X[k, :].T + X[k, :] @ P["q"][k]
    for k in range(N):
        J += 0.5 * U[k, :] @ P["R"][k] @ U[k, :].T + U[k, :] @ P["r"][k] + U[k, :] @ P["S"][k] @ X[k, :].T
        opti.subject_to(X[k + 1, :].T == P["A"][k] @ X[k, :].T + P["B"][k] @ U[k, :].T + P["b"][k])
    opti.subject_to(X[0, :].T == P["x_init"])
    soft = np.isfinite(P["x_penalty"]).any()
    lo, hi = opti.variable(N + 1, NX), opti.variable(N + 1, NX)
    if soft:
        opti.subject_to(opti.bounded(0, lo, np.inf))
        opti.subject_to(opti.bounded(0, hi, np.inf))
        J += ca.sum1(ca.sum2(lo + hi)) * P["x_penalty"][0, 1]
    else:
        opti.subject_to(lo == 0)
        opti.subject_to(hi == 0)
    for k in range(1, N + 1):
        for i in range(1, NX):
            opti.subject_to(X[k, i] >= P["x_lower"][k, i] - lo[k, i])
            opti.subject_to(X[k, i] <= P["x_upper"][k, i] + hi[k, i])
    opti.subject_to(opti.bounded(P["u_lower"], U, P["u_upper"]))
    opti.minimize(J)
    opti.solver("ipopt", {"print_time": 0}, {"print_level": 0, "tol": 1e-12, "sb": "yes"})
    sol = opti.solve()
    return sol.value(X), sol.value(U)


def kkt_residuals(qp, sol):
    """Stationarity, primal feasibility and complementarity of a hard-bounded solution,
    computed here in numpy from the problem data."""
    P = {k: np.asarray(v) for k, v in qp._asdict().items()}
    x, u, pi = np.asarray(sol.x), np.asarray(sol.u), np.asarray(sol.costate)
    lam_x, lam_u = np.asarray(sol.multipliers.x), np.asarray(sol.multipliers.u)
    gx = np.einsum("kij,kj->ki", P["Q"], x) + P["q"] + lam_x
    gx[:-1] += np.einsum("kji,kj->ki", P["S"], u) + np.einsum("kji,kj->ki", P["A"], pi)
    gx[1:] -= pi
    gu = np.einsum("kij,kj->ki", P["R"], u) + np.einsum("kij,kj->ki", P["S"], x[:-1]) + P["r"] \
        + np.einsum("kji,kj->ki", P["B"], pi) + lam_u
    stationarity = max(np.abs(gx[1:]).max(), np.abs(gu).max())
    dyn = np.einsum("kij,kj->ki", P["A"], x[:-1]) + np.einsum("kij,kj->ki", P["B"], u) + P["b"] - x[1:]
    lo = np.concatenate([P["x_lower"][1:].ravel(), P["u_lower"].ravel()])
    hi = np.concatenate([P["x_upper"][1:].ravel(), P["u_upper"].ravel()])
    z = np.concatenate([x[1:].ravel(), u.ravel()])
    lam = np.concatenate([lam_x[1:].ravel(), lam_u.ravel()])     # lam_upper - lam_lower
    lam_l, lam_h = np.maximum(-lam, 0.0), np.maximum(lam, 0.0)
    violation = max(np.max(lo - z), np.max(z - hi), np.abs(dyn).max(), np.abs(x[0] - P["x_init"]).max())
    gap_l, gap_h = np.where(np.isfinite(lo), z - lo, 0), np.where(np.isfinite(hi), hi - z, 0)
    complementarity = max(np.max(lam_l * gap_l), np.max(lam_h * gap_h))
    return stationarity, violation, complementarity, min(lam_l.min(), lam_h.min())
