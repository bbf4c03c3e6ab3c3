"""Independent CasADi + IPOPT reference for one candidate's OCP (SPEC §2-§4).

Written from the specification only (it imports nothing from ``jaxpto``), so that the
hand-written JAX SQP can be cross-checked against it: objective values, feasibility and
solve times.  Everything is float64.

Conventions (SPEC §2-§4), N = cfg.horizon:
    x: [N+1, 5]  states  [px, py, theta, v, omega]        (m, m, rad, m/s, rad/s)
    u: [N, 2]    inputs  [a, omega_dot]                    (m/s^2, rad/s^2)
    svs: [M, 4]  SVs at time 0 [ox, oy, vx, vy]            (m, m, m/s, m/s)
    mask: [M]    bool, False = not perceived (contributes exactly zero)
    y_goal: lateral goal (m), v_ref: speed reference (m/s, default cfg.v_goal)

Public API: ``default_params``, ``rk4_step``, ``rollout``, ``ocp_cost``, ``separation_g``,
``separation_violation``,
``max_violation``, ``IpoptOCP`` (``solve``, ``solve_multistart``).
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import casadi as ca
import numpy as np

NX, NU = 5, 2

_DEFAULTS = dict(
    horizon=50, dt=0.1, v_goal=15.0,
    q_py=1e3, q_v=1e5, r_a=2e4, r_omega_dot=1e6,
    qt_py=1e9, qt_theta=1e9, qt_omega=1e6,
    ell_a=3.0, ell_b=2.0,
    safety_c=8.0, safety_eta=1.0, safety_eps=1e-5,
    safety_lambda=5e5, safety_gamma=50.0, n_perceived=3,
    v_min=0.0, v_max=24.0, theta_max=0.227, omega_max=5.0,
    py_min=-10.5, py_max=-1.5,
    a_min=-1.5, a_max=3.0, omega_dot_max=2.0,
    # the safe formulation's separation constraints (README "The safe formulation")
    car_length=5.6, car_width=2.0, separation_margin=0.25, rss_braking=6.0, rss_reaction=0.1,
)


def default_params(preset: str = "default", **overrides) -> SimpleNamespace:
    """SPEC §10 parameters as a namespace. preset: "default" (lambda 5e5) or "paper" (5)."""
    if preset not in ("default", "paper"):
        raise ValueError(f"unknown preset {preset!r}")
    p = dict(_DEFAULTS)
    if preset == "paper":
        p["safety_lambda"] = 5.0
    unknown = set(overrides) - set(p)
    if unknown:
        raise ValueError(f"unknown parameters {sorted(unknown)}")
    p.update(overrides)
    return SimpleNamespace(**p)


# ----------------------------------------------------------------------------- model
def _ode(x, u, cos, sin):
    """Continuous EV model (SPEC §2); works on numpy arrays and casadi symbols."""
    return [x[3] * cos(x[2]), x[3] * sin(x[2]), x[4], u[0], u[1]]


def _rk4(x, u, dt, cos, sin, stack):
    f = lambda s: stack(_ode(s, u, cos, sin))
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4_step(cfg, x, u) -> np.ndarray:
    """One RK4 step of cfg.dt: x [5], u [2] -> x_next [5] (numpy, float64)."""
    x = np.asarray(x, np.float64)
    return _rk4(x, np.asarray(u, np.float64), cfg.dt, np.cos, np.sin, np.array)


def rollout(cfg, x0, u) -> np.ndarray:
    """Simulate F from x0 [5] with inputs u [N, 2]; returns x [N+1, 5]."""
    xs = [np.asarray(x0, np.float64)]
    for uk in np.asarray(u, np.float64):
        xs.append(rk4_step(cfg, xs[-1], uk))
    return np.stack(xs)


def _bounds(cfg):
    """(state lower, state upper, input lower, input upper) as numpy arrays; px free."""
    xl = np.array([-np.inf, cfg.py_min, -cfg.theta_max, cfg.v_min, -cfg.omega_max])
    xu = np.array([np.inf, cfg.py_max, cfg.theta_max, cfg.v_max, cfg.omega_max])
    ul = np.array([cfg.a_min, -cfg.omega_dot_max])
    uu = np.array([cfg.a_max, cfg.omega_dot_max])
    return xl, xu, ul, uu


# ----------------------------------------------------------------------------- cost
def _safety_measure(cfg, h, absfn):
    """H(h) of SPEC §4 (caller clamps h at -1 + 1e-6).

    sqrt((h - c)^2) is written |h - c| (same value; finite derivative at h = c).
    """
    d = h - cfg.safety_c
    return 1.0 / (cfg.safety_eta + h) * (1.0 - d / (cfg.safety_eps + absfn(d)))


def ocp_cost(cfg, x, u, svs, mask, y_goal, v_ref=None) -> float:
    """J of SPEC §4 in numpy: x [N+1, 5], u [N, 2], svs [M, 4], mask [M] -> float."""
    x = np.asarray(x, np.float64)
    u = np.asarray(u, np.float64)
    svs = np.asarray(svs, np.float64).reshape(-1, 4)
    mask = np.asarray(mask, bool).reshape(-1)
    v_ref = cfg.v_goal if v_ref is None else float(v_ref)
    n = u.shape[0]
    k = np.arange(n)
    xs = x[:n]
    stage = (cfg.q_py * (xs[:, 1] - y_goal) ** 2 + cfg.q_v * (xs[:, 3] - v_ref) ** 2
             + cfg.r_a * u[:, 0] ** 2 + cfg.r_omega_dot * u[:, 1] ** 2)
    safety = 0.0
    w = cfg.safety_lambda * np.exp(-k / cfg.safety_gamma)  # [N]
    for i in np.flatnonzero(mask):
        ox = svs[i, 0] + k * cfg.dt * svs[i, 2]
        oy = svs[i, 1] + k * cfg.dt * svs[i, 3]
        h = (xs[:, 0] - ox) ** 2 / cfg.ell_a ** 2 + (xs[:, 1] - oy) ** 2 / cfg.ell_b ** 2 - 1.0
        h = np.maximum(h, -1.0 + 1e-6)
        safety += np.sum(w * _safety_measure(cfg, h, np.abs))
    term = (cfg.qt_py * (x[n, 1] - y_goal) ** 2 + cfg.qt_theta * x[n, 2] ** 2
            + cfg.qt_omega * x[n, 4] ** 2)
    return float(np.sum(stage) + safety + term)


def max_violation(cfg, x, u, x0) -> float:
    """Max of |F(x_k, u_k) - x_{k+1}|, |x_0 - x0| and bound violations (x_1..x_N, u)."""
    x = np.asarray(x, np.float64)
    u = np.asarray(u, np.float64)
    xl, xu, ul, uu = _bounds(cfg)
    defects = [np.abs(x[0] - np.asarray(x0, np.float64)).max()]
    defects += [np.abs(rk4_step(cfg, x[k], u[k]) - x[k + 1]).max() for k in range(len(u))]
    bnd = max(np.max(xl - x[1:]), np.max(x[1:] - xu), np.max(ul - u), np.max(u - uu), 0.0)
    return float(max(max(defects), bnd))


# ----------------------------------------------------------------------------- separation
_P, _EPS = 8, 1e-6     # the super-ellipse's exponent; |t| is sqrt(t^2 + eps^2), as specified


def separation_g(cfg, x, sv, side, ops):
    """The separation constraint's g >= 0 (README "The safe formulation") of the EV state x
    against the SV sv = [ox, oy, vx, vy] (its position at that time) on `side` (+1: the SV
    leads, the EV needs its braking gap behind it; -1: the SV follows in another lane and needs
    its gap behind the EV; 0: the footprints alone); ops: numpy or casadi (cos, sin, sqrt).

    The EV's centre must stay outside the Minkowski sum of the footprints (a box of
    half-sizes L/2 + ex, W/2 + ey, ex, ey the rotated EV's half-extents, plus the margin),
    lengthened on the EV's side by the RSS gap max(0, v_r rho + (v_r^2 - v_f^2) / (2 b)),
    measured by the super-ellipse through the box's corners."""
    absf = lambda t: ops.sqrt(t * t + _EPS ** 2)
    L, W, m = cfg.car_length, cfg.car_width, cfg.separation_margin
    c, s = absf(ops.cos(x[2])), absf(ops.sin(x[2]))
    half_x = L / 2 * c + W / 2 * s + L / 2 + m
    half_y = L / 2 * s + W / 2 * c + W / 2 + m
    v_ev = x[3] * ops.cos(x[2])
    rear, front = (v_ev, sv[2]) if side > 0 else (sv[2], v_ev)
    raw = rear * cfg.rss_reaction + (rear * rear - front * front) / (2 * cfg.rss_braking)
    gap = 0.5 * (raw + absf(raw)) if side != 0 else 0.0
    centre = -0.5 * gap if side > 0 else 0.5 * gap
    scale = 2.0 ** (1.0 / _P)
    u = (x[0] - sv[0] - centre) / (scale * (half_x + 0.5 * gap))
    w = (x[1] - sv[1]) / (scale * half_y)
    return (u ** _P + w ** _P + _EPS) ** (1.0 / _P) - 1.0


def smallest_separation(cfg, x, separation) -> float:
    """min g over x_1..x_N against separation = (svs (S, 4) at t = 0, side (S,)), each SV
    predicted at constant velocity (+inf without SVs)."""
    x = np.asarray(x, np.float64)
    return float(min((separation_g(cfg, x[k], np.array([sv[0] + k * cfg.dt * sv[2], sv[1] + k * cfg.dt * sv[3],
                                                         sv[2], sv[3]]), side, np)
                      for sv, side in zip(*separation) for k in range(1, x.shape[0])), default=np.inf))


def separation_violation(cfg, x, separation) -> float:
    """max(0, -g) over x_1..x_N against separation (`smallest_separation`)."""
    return max(0.0, -smallest_separation(cfg, x, separation))


# ----------------------------------------------------------------------------- NLP
class IpoptOCP:
    """The OCP of SPEC §4 as a CasADi ``nlpsol`` (IPOPT), built once per (cfg, n_sv).

    Decision vector w = [x_0, u_0, x_1, u_1, ..., u_{N-1}, x_N] (multiple shooting);
    constraints g = [x_0 - x0, F(x_k, u_k) - x_{k+1} for k = 0..N-1] = 0.  The initial
    state, SVs, mask, y_goal and v_ref are CasADi parameters, so repeated solves do not
    rebuild anything.  The exact Hessian of the Lagrangian is used.

    Scaling: J is O(1e3..1e9) with weights up to 1e9, so IPOPT's automatic gradient
    scaling (decided at the initial point) makes ``tol`` mean different things for
    different inits and can stall at round-off (``Search_Direction_Becomes_Too_Small``).
    A fixed objective scale ``obj_scale`` (and no automatic scaling) is used instead.
    ``extra_options`` are passed to IPOPT verbatim and override the defaults.
    """

    def __init__(self, cfg, n_sv: int = 3, print_level: int = 0, tol: float = 1e-10,
                 max_iter: int = 3000, obj_scale: float = 1e-6,
                 extra_options: dict | None = None, separation_sides: tuple = ()):
        self.cfg, self.n_sv, self.N = cfg, int(n_sv), int(cfg.horizon)
        self.sides = tuple(separation_sides)     # the separation SVs' sides (see separation_g)
        N, M = self.N, self.n_sv
        X = ca.SX.sym("X", NX, N + 1)
        U = ca.SX.sym("U", NU, N)
        p_x0 = ca.SX.sym("x0", NX)
        p_sv = ca.SX.sym("svs", 4, M)   # column i = SV i
        p_mask = ca.SX.sym("mask", M)   # 1.0 perceived, 0.0 not
        p_yg = ca.SX.sym("y_goal")
        p_vr = ca.SX.sym("v_ref")

        J = 0
        for k in range(N):
            xk, uk = X[:, k], U[:, k]
            J += cfg.q_py * (xk[1] - p_yg) ** 2 + cfg.q_v * (xk[3] - p_vr) ** 2
            J += cfg.r_a * uk[0] ** 2 + cfg.r_omega_dot * uk[1] ** 2
            wk = cfg.safety_lambda * np.exp(-k / cfg.safety_gamma)
            for i in range(M):
                ox = p_sv[0, i] + k * cfg.dt * p_sv[2, i]
                oy = p_sv[1, i] + k * cfg.dt * p_sv[3, i]
                h = (xk[0] - ox) ** 2 / cfg.ell_a ** 2 + (xk[1] - oy) ** 2 / cfg.ell_b ** 2 - 1.0
                h = ca.fmax(h, -1.0 + 1e-6)
                Hk = _safety_measure(cfg, h, ca.fabs)
                J += ca.if_else(p_mask[i] > 0.5, wk * Hk, 0.0)
        J += (cfg.qt_py * (X[1, N] - p_yg) ** 2 + cfg.qt_theta * X[2, N] ** 2
              + cfg.qt_omega * X[4, N] ** 2)

        stack = lambda lst: ca.vertcat(*lst)
        g = [X[:, 0] - p_x0]
        for k in range(N):
            g.append(_rk4(X[:, k], U[:, k], cfg.dt, ca.cos, ca.sin, stack) - X[:, k + 1])
        # the separation constraints g >= 0 on x_1..x_N, each SV at constant velocity
        p_sep = ca.SX.sym("separation", 4, len(self.sides))
        for k in range(1, N + 1):
            for i, side in enumerate(self.sides):
                at = ca.vertcat(p_sep[0, i] + k * cfg.dt * p_sep[2, i], p_sep[1, i] + k * cfg.dt * p_sep[3, i],
                                p_sep[2, i], p_sep[3, i])
                g.append(separation_g(cfg, X[:, k], at, side, ca))
        self._lbg = np.r_[np.zeros(NX * (N + 1)), np.zeros(N * len(self.sides))]
        self._ubg = np.r_[np.zeros(NX * (N + 1)), np.full(N * len(self.sides), np.inf)]

        # interleave [x_0, u_0, x_1, ...] so the KKT matrix is banded
        w = ca.vertcat(*[ca.vertcat(X[:, k], U[:, k]) for k in range(N)], X[:, N])
        p = ca.vertcat(p_x0, ca.vec(p_sv), p_mask, p_yg, p_vr, ca.vec(p_sep))
        opts = {
            "print_time": False,
            "ipopt": {
                "print_level": int(print_level),
                "tol": tol,
                "acceptable_iter": 0,            # no early "acceptable" exit
                "acceptable_tol": tol,
                "mu_strategy": "adaptive",
                "bound_relax_factor": 0.0,       # bounds hold exactly at the solution
                "nlp_scaling_method": "none",
                "obj_scaling_factor": float(obj_scale),
                "max_iter": int(max_iter),
                "sb": "yes",
            },
        }
        if extra_options:
            opts["ipopt"].update(extra_options)
        self._solver = ca.nlpsol("ocp", "ipopt", {"x": w, "p": p, "f": J, "g": ca.vertcat(*g)}, opts)

        xl, xu, ul, uu = _bounds(cfg)
        free = np.full(NX, np.inf)  # x_0 is fixed by its equality constraint only
        self._lbw = np.concatenate([np.r_[-free if k == 0 else xl, ul] for k in range(N)] + [xl])
        self._ubw = np.concatenate([np.r_[free if k == 0 else xu, uu] for k in range(N)] + [xu])

    # -- packing helpers
    def _pack(self, X, U):
        N = self.N
        return np.concatenate([np.concatenate([X[k], U[k]]) for k in range(N)] + [X[N]])

    def _unpack(self, w):
        w = np.asarray(w, np.float64).reshape(-1)
        N, s = self.N, NX + NU
        XU = w[: N * s].reshape(N, s)
        X = np.vstack([XU[:, :NX], w[N * s:][None]])
        return X, XU[:, NX:].copy()

    def default_init(self, x0):
        """Constant-speed rollout of F from x0 with u = 0: (X [N+1, 5], U [N, 2])."""
        U = np.zeros((self.N, NU))
        return rollout(self.cfg, x0, U), U

    def _params(self, x0, svs, mask, y_goal, v_ref, separation_svs=None):
        M = self.n_sv
        svs = np.asarray(svs, np.float64).reshape(-1, 4)
        mask = np.asarray(mask, bool).reshape(-1)
        if svs.shape[0] != M or mask.shape[0] != M:
            raise ValueError(f"svs must be ({M}, 4) and mask ({M},), got {svs.shape}, {mask.shape}")
        svs = np.where(mask[:, None], svs, 0.0)  # masked rows: any finite value
        if not np.all(np.isfinite(svs)):
            raise ValueError("perceived SVs must be finite")
        v_ref = self.cfg.v_goal if v_ref is None else float(v_ref)
        sep = np.zeros((len(self.sides), 4)) if separation_svs is None else np.asarray(separation_svs, np.float64)
        if sep.shape != (len(self.sides), 4):
            raise ValueError(f"separation_svs must be ({len(self.sides)}, 4), got {sep.shape}")
        p = np.concatenate([np.asarray(x0, np.float64), svs.reshape(-1),
                            mask.astype(np.float64), [float(y_goal), v_ref], sep.reshape(-1)])
        return p, svs, mask, v_ref

    def solve(self, x0, svs, mask, y_goal, v_ref=None, init=None, separation_svs=None) -> dict:
        """Solve from ``init`` = (X [N+1, 5], U [N, 2]) (default: ``default_init(x0)``);
        separation_svs (S, 4): the SVs kept apart by the separation constraints (at t = 0, on
        the constructor's sides).

        Returns dict(x [N+1, 5], u [N, 2], cost (numpy ``ocp_cost``), success, status
        (IPOPT return status), iterations, solve_time (s, nlpsol call only),
        violation (``max_violation``, with the separation's)).
        """
        x0 = np.asarray(x0, np.float64).reshape(NX)
        p, svs, mask, v_ref = self._params(x0, svs, mask, y_goal, v_ref, separation_svs)
        X0, U0 = self.default_init(x0) if init is None else init
        w0 = self._pack(np.asarray(X0, np.float64), np.asarray(U0, np.float64))
        t = time.perf_counter()
        r = self._solver(x0=w0, p=p, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg)
        solve_time = time.perf_counter() - t
        st = self._solver.stats()
        X, U = self._unpack(r["x"])
        return dict(
            x=X, u=U,
            cost=ocp_cost(self.cfg, X, U, svs, mask, y_goal, v_ref),
            ipopt_cost=float(r["f"]),
            success=bool(st["success"]),
            status=str(st["return_status"]),
            iterations=int(st["iter_count"]),
            solve_time=solve_time,
            violation=max(max_violation(self.cfg, X, U, x0),
                          separation_violation(self.cfg, X, (np.zeros((0, 4)) if separation_svs is None
                                                             else np.asarray(separation_svs), self.sides))),
        )

    def solve_multistart(self, x0, svs, mask, y_goal, v_ref=None, inits=(), separation_svs=None):
        """Solve from the default init and every (X, U) in ``inits``.

        Returns (best, all): best = the successful solution of lowest cost (if none
        succeeded, the lowest-cost one, with success False); all = list in order
        [default, *inits].
        """
        sols = [self.solve(x0, svs, mask, y_goal, v_ref, separation_svs=separation_svs)]
        sols += [self.solve(x0, svs, mask, y_goal, v_ref, init=i, separation_svs=separation_svs) for i in inits]
        ok = [s for s in sols if s["success"]] or sols
        return min(ok, key=lambda s: s["cost"]), sols
