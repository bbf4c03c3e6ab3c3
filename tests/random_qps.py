"""Random QPs with OCP structure (bounds, and optionally general stage rows), their solution
by IPOPT and their KKT residuals: the references the QP methods (`interior_point`,
`active_set`, `qp_step`) and the Riccati recursion are tested against."""

import casadi as ca
import jax.numpy as jnp
import numpy as np

from jaxpto import qp as box_qp

N, NX, NU = 12, 5, 2


def random_qp(seed, soft=False, tight=0.4, rows=0, soft_rows=False):
    """A random OCP-structured QP whose unconstrained optimum violates many bounds; with
    `rows` > 0 also that many general rows c_lower <= C_k x_k per stage (random directions,
    lower bounds that the unconstrained optimum violates; soft with penalty 30 if soft_rows)."""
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
    qp = box_qp.StageQP(*(jnp.asarray(a) for a in (Q, q, R, r, S, A, B, b, x_init, xl, xu, xp, ul, uu, up)))
    if not rows:
        return qp
    C = rng.normal(size=(N + 1, rows, NX))
    C /= np.linalg.norm(C, axis=-1, keepdims=True)
    cl = rng.uniform(-0.8, 0.1, (N + 1, rows))
    cl[:2] = -np.inf                                            # x_1 reaches little from x_init
    return qp._replace(C=jnp.asarray(C), c_lower=jnp.asarray(cl), c_upper=jnp.full(cl.shape, jnp.inf),
                       c_penalty=jnp.full(cl.shape, 30.0 if soft_rows else jnp.inf))


def ipopt_qp(qp: box_qp.StageQP):
    """The same QP by IPOPT (soft bounds and rows as explicit slack variables)."""
    P = {k: np.asarray(v) for k, v in qp._asdict().items() if v is not None}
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
    if "C" in P:
        rows = P["C"].shape[1]
        slack = opti.variable(N + 1, rows)
        soft_rows = np.isfinite(P["c_penalty"]).any()
        opti.subject_to(opti.bounded(0, slack, np.inf) if soft_rows else slack == 0)
        if soft_rows:
            J += ca.sum1(ca.sum2(slack)) * P["c_penalty"][0, 0]
        for k in range(1, N + 1):
            for i in range(rows):
                if np.isfinite(P["c_lower"][k, i]):
                    opti.subject_to(X[k, :] @ P["C"][k, i] >= P["c_lower"][k, i] - slack[k, i])
    opti.minimize(J)
    opti.solver("ipopt", {"print_time": 0}, {"print_level": 0, "tol": 1e-12, "sb": "yes"})
    sol = opti.solve()
    return sol.value(X), sol.value(U)


def kkt_residuals(qp, sol):
    """Stationarity, primal feasibility and complementarity of a hard-constrained solution,
    computed here in numpy from the problem data (the rows' lower bounds only)."""
    P = {k: np.asarray(v) for k, v in qp._asdict().items() if v is not None}
    x, u, pi = np.asarray(sol.x), np.asarray(sol.u), np.asarray(sol.costate)
    lam_x, lam_u = np.asarray(sol.multipliers.x), np.asarray(sol.multipliers.u)
    rows = "C" in P
    lam_c = np.asarray(sol.multipliers.c) if rows else None
    gx = np.einsum("kij,kj->ki", P["Q"], x) + P["q"] + lam_x + (np.einsum("kri,kr->ki", P["C"], lam_c) if rows else 0)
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
    lam_min = min(lam_l.min(), lam_h.min())
    if rows:
        c = np.einsum("kri,ki->kr", P["C"], x)[1:]
        violation = max(violation, np.max(P["c_lower"][1:] - c))
        lam_rows = -lam_c[1:]                                      # lower sides: lam_lower = -y
        gap = np.where(np.isfinite(P["c_lower"][1:]), c - P["c_lower"][1:], 0.0)
        complementarity = max(complementarity, np.max(lam_rows * gap))
        lam_min = min(lam_min, lam_rows.min())
    return stationarity, violation, complementarity, lam_min


def objective(qp, x, u) -> float:
    """The QP's objective at (x (N+1, nx), u (N, nu)), in numpy."""
    P = {k: np.asarray(v) for k, v in qp._asdict().items() if v is not None}
    x, u = np.asarray(x), np.asarray(u)
    return float(0.5 * np.einsum("ki,kij,kj->", x, P["Q"], x) + np.sum(P["q"] * x)
                 + 0.5 * np.einsum("ki,kij,kj->", u, P["R"], u) + np.sum(P["r"] * u)
                 + np.einsum("ki,kij,kj->", u, P["S"], x[:-1]))
