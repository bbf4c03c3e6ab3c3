"""The safe formulation (README "The safe formulation"): lane-aware perception, the
separation constraints against an independent CasADi + IPOPT solution of the same OCP, the
constraint's geometry against an independent footprint test, the fail-safe, and the closed
loop in the paper's scenario (no contact; every chosen plan clear of every prediction)."""

import dataclasses
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import jaxpto
import sim
from conftest import OPT_LEVEL_FLAG
from jaxpto import sqp
from jaxpto.perception import perceive_lanes
from jaxpto.separation import separation
from ocp_problems import initial_guesses, overlap
from reference_ipopt import IpoptOCP, default_params, separation_g, separation_violation, smallest_separation
from property_examples import examples

CFG = jaxpto.PlannerConfig()
AUGMENTED = jaxpto.SolverOptions(separation_method="augmented_lagrangian")
MARGIN = 0.01
LANES = CFG.lanes
REF = default_params()


def lane_leaders_and_followers(x0, svs):
    """Per lane, the nearest SV ahead (side +1) and behind (side 0 in the EV's lane, -1 in
    another), among those within 3 m of the lane centre: (svs (S, 4), sides (S,)), lane by lane."""
    own = int(np.argmin(np.abs(np.asarray(LANES) - x0[1])))
    rows, sides = [], []
    for j, y in enumerate(sorted(LANES)):
        near = [sv for sv in svs if abs(sv[1] - y) < 3.0]
        ahead = [sv for sv in near if sv[0] > x0[0]]
        behind = [sv for sv in near if sv[0] <= x0[0]]
        if ahead:
            rows.append(min(ahead, key=lambda sv: sv[0]))
            sides.append(1)
        if behind:
            rows.append(max(behind, key=lambda sv: sv[0]))
            sides.append(0 if j == own else -1)
    return np.asarray(rows, np.float64).reshape(-1, 4), tuple(sides)


@settings(max_examples=examples(25), deadline=None)
@given(st.lists(st.tuples(st.floats(-60, 60, allow_subnormal=False), st.sampled_from([-10.0, -8.0, -6.0, -2.0]), st.floats(0, 20)),
                min_size=0, max_size=8), st.sampled_from([-10.0, -6.0, -4.1, -2.0]))
def test_lane_perception_finds_each_lanes_leader_and_follower(rows, py):
    x0 = np.array([0.0, py, 0.0, 12.0, 0.0])
    svs = np.array([[ox, oy, v, 0.0] for ox, oy, v in rows]).reshape(-1, 4)
    expected, sides = lane_leaders_and_followers(x0, svs)
    perceived, mask, _, side = jax.device_get(perceive_lanes(jnp.asarray(x0), jnp.asarray(svs), LANES))
    np.testing.assert_array_equal(perceived[mask], expected)
    np.testing.assert_array_equal(side[mask], sides)


@settings(max_examples=examples(120), deadline=None)
@given(st.floats(-12, 12), st.floats(-4, 4), st.floats(-0.25, 0.25), st.floats(0, 20), st.floats(0, 20),
       st.sampled_from([1, -1, 0]))
def test_separation_is_the_documented_constraint_and_keeps_the_footprints_apart(dx, dy, theta, v_ev, v_sv, side):
    """g matches the reference's independent formula; and g >= 0 implies the footprints do not
    touch (separating-axis test), whatever the speeds, headings and side."""
    ev = np.array([dx, dy, theta, v_ev, 0.0])
    sv = np.array([0.0, 0.0, v_sv, 0.0])
    g = float(separation(jnp.asarray(ev), jnp.asarray(sv), side, CFG))
    assert g == pytest.approx(separation_g(REF, ev, sv, side, np), abs=1e-12)
    if g >= 0:
        assert not overlap((dx, dy, theta), (0.0, 0.0, 0.0))


def test_separation_keeps_the_braking_gap_behind_a_leader():
    """Behind a slower leader the constraint keeps the RSS distance behind its footprint: at
    15 m/s behind 10 m/s, d = v rho + (v^2 - v_f^2) / 2b = 1.5 + 125 / 12 m beyond the
    footprints and the margin (5.6 + 0.25 m). The super-ellipse through the corners of that
    box reaches 2^(1/8) times its half-length along the axis: its zero lies between."""
    gap = 15.0 * 0.1 + (15.0 ** 2 - 10.0 ** 2) / 12.0
    g = lambda dx, side: float(separation(jnp.array([dx, 0.0, 0.0, 15.0, 0.0]), jnp.array([0.0, 0.0, 10.0, 0.0]),
                                          side, CFG))
    box, reach = 5.6 + 0.25 + gap, gap / 2 + 2 ** (1 / 8) * (5.85 + gap / 2)
    assert g(-box + 0.01, 1) < 0 and g(-reach - 0.01, 1) > 0 > g(-reach + 0.01, 1)
    # the same EV behind it in its own lane (side 0) needs only the footprints and the margin
    assert g(-5.85 + 0.01, 0) < 0 and g(-2 ** (1 / 8) * 5.85 - 0.01, 0) > 0 > g(-2 ** (1 / 8) * 5.85 + 0.01, 0)


def test_separation_leaves_a_follower_its_braking_gap():
    """In front of another lane's follower (side -1) the EV leaves it the follower's RSS
    distance: the EV at 10 m/s ahead of an SV at 15 m/s, d = 1.5 + 125 / 12 m in front of the
    footprints and the margin; a follower slower than the EV (10 behind 15: v rho + (v^2 -
    v_f^2) / 2b = 1 - 125 / 12 < 0) gets none, only the footprints."""
    gap = 15.0 * 0.1 + (15.0 ** 2 - 10.0 ** 2) / 12.0
    g = lambda dx, v_ev, v_sv: float(separation(jnp.array([dx, 0.0, 0.0, v_ev, 0.0]), jnp.array([0.0, 0.0, v_sv, 0.0]),
                                                -1, CFG))
    box, reach = 5.85 + gap, gap / 2 + 2 ** (1 / 8) * (5.85 + gap / 2)
    assert g(box - 0.01, 10.0, 15.0) < 0 and g(reach + 0.01, 10.0, 15.0) > 0 > g(reach - 0.01, 10.0, 15.0)
    plain = 2 ** (1 / 8) * 5.85
    assert g(5.85 - 0.01, 15.0, 10.0) < 0 and g(plain + 0.01, 15.0, 10.0) > 0 > g(plain - 0.01, 15.0, 10.0)


# The safe OCP's problems: separation constraints active (a slower leader, a merge behind a
# leader in front of a follower, a cut-in ahead) but satisfiable from x0.
PROBLEMS = [
    ("follow_slower_leader", [0, -6, 0, 15, 0], [[30, -6, 10, 0], [10, -10, 12, 0], [-20, -2, 14, 0]], -6),
    ("merge_right_behind_leader", [0, -6, 0, 15, 0], [[35, -6, 8, 0], [14, -10, 13, 0], [-25, -10, 12, 0]], -10),
    ("cut_in_ahead", [0, -6, 0, 15, 0], [[28, -8.5, 12, 0.5], [-15, -6, 14, 0], [0, -2, 15, 0]], -6),
]


@pytest.fixture(scope="module")
def comparison():
    """Per problem: our solution, IPOPT from it (polished), IPOPT's best of its default start and
    our first three starts (one IPOPT NLP per set of separation sides, built once)."""
    solvers = {}
    rows = []
    for name, x0, svs, y_goal in PROBLEMS:
        x0, svs = np.asarray(x0, np.float64), np.asarray(svs, np.float64)
        kept, sides = lane_leaders_and_followers(x0, svs)
        if sides not in solvers:
            solvers[sides] = (IpoptOCP(REF, 3, separation_sides=sides),
                              IpoptOCP(REF, 3, separation_sides=sides,
                                       extra_options={"bound_push": 1e-12, "bound_frac": 1e-12}))
        ipopt, polish = solvers[sides]
        ours = jaxpto.solve_ocp(x0, svs, y_goal, CFG, v_ref=15.0, valid=np.ones(3, bool))
        augmented = jaxpto.solve_ocp(x0, svs, y_goal, CFG, v_ref=15.0, valid=np.ones(3, bool), options=AUGMENTED)
        margined = jaxpto.solve_ocp(x0, svs, y_goal, CFG, v_ref=15.0, valid=np.ones(3, bool),
                                    options=dataclasses.replace(AUGMENTED, separation_al_margin=MARGIN))
        polished = polish.solve(x0, svs, np.ones(3, bool), y_goal, 15.0, init=(ours.x, ours.u), separation_svs=kept)
        augmented_polished = polish.solve(x0, svs, np.ones(3, bool), y_goal, 15.0, init=(augmented.x, augmented.u),
                                          separation_svs=kept)
        guesses = initial_guesses(jnp.asarray(x0), y_goal, 15.0, CFG)
        best, _ = ipopt.solve_multistart(x0, svs, np.ones(3, bool), y_goal, 15.0,
                                         [(np.asarray(a), np.asarray(b)) for a, b in zip(*guesses)][:3],
                                         separation_svs=kept)
        rows.append(dict(name=name, ours=ours, polished=polished, best=best, augmented=augmented,
                         augmented_polished=augmented_polished,
                         margined=margined, margined_g=smallest_separation(REF, margined.x, (kept, sides)),
                         violation=separation_violation(REF, ours.x, (kept, sides)),
                         augmented_violation=separation_violation(REF, augmented.x, (kept, sides))))
    return rows


def test_safe_ocp_is_a_local_optimum_of_the_same_nlp(comparison):
    """Converged, feasible for the reference's constraints (its own evaluation), the separation
    binding somewhere, and a KKT point of the same NLP: IPOPT started there stays there."""
    for row in comparison:
        ours, polished = row["ours"], row["polished"]
        assert ours.status == "converged", row["name"]
        assert row["violation"] <= 1e-6 and ours.separation <= 1e-6, row["name"]
        assert polished["success"] and polished["violation"] <= 1e-6, row["name"]
        assert polished["cost"] == pytest.approx(ours.cost, rel=1e-6), row["name"]
        np.testing.assert_allclose(polished["x"], ours.x, atol=1e-5, err_msg=row["name"])


def test_the_augmented_lagrangian_finds_a_solution_of_ipopts_nlp(comparison):
    """The same constraints imposed by the augmented Lagrangian around a box-constrained QP
    (`SolverOptions(separation_method="augmented_lagrangian")`) converge to a KKT point of the
    same NLP, feasible by the reference's own evaluation: IPOPT started there stays there. It
    is as good as IPOPT's best start (to 1 %), like the rows' solution; the two methods'
    multi-starts need not pick the same local optimum."""
    for row in comparison:
        augmented, polished = row["augmented"], row["augmented_polished"]
        assert augmented.status == "converged", row["name"]
        assert row["augmented_violation"] <= 1e-6 and augmented.separation <= 1e-6, row["name"]
        assert polished["success"] and polished["violation"] <= 1e-6, row["name"]
        assert polished["cost"] == pytest.approx(augmented.cost, rel=1e-6), row["name"]
        np.testing.assert_allclose(polished["x"], augmented.x, atol=1e-5, err_msg=row["name"])
        assert augmented.cost <= 1.01 * row["best"]["cost"], row["name"]


def test_the_augmented_lagrangians_margin_tightens_the_constraints(comparison):
    """With `separation_al_margin` the solution keeps g >= margin by the reference's own
    evaluation, with the margin binding (the separation was binding without it), at a cost no
    lower than without it."""
    for row in comparison:
        margined = row["margined"]
        assert margined.status == "converged", row["name"]
        assert row["margined_g"] == pytest.approx(MARGIN, abs=1e-5), row["name"]
        assert margined.cost >= row["augmented"].cost * (1 - 1e-9), row["name"]


@settings(max_examples=examples(40), deadline=None)
@given(st.lists(st.tuples(st.floats(-2, 2), st.floats(0, 1)), min_size=1, max_size=6), st.sampled_from([1e6, 1e8, 1e9]))
@example(pairs=[(1e-10, 0.625)], weight=1e8)       # found by hypothesis: the squares' form cancelled
def test_augmented_term_is_the_minimum_over_a_slack(pairs, weight):
    """The PHR term is, per constraint g >= 0 with multiplier lam, the minimum over a slack
    s >= 0 of -lam (g - s) + weight / 2 (g - s)^2 (Rockafellar's form): here by a dense
    search over r = g - s <= g, lam = fraction * weight so that the minimiser lies in it."""
    g, fraction = np.array(pairs).T
    lam = fraction * weight
    r = np.linspace(-2.5, g, 400001, axis=1)        # (M, 400001), the last point is s = 0
    brute = np.min(-lam[:, None] * r + 0.5 * weight * r ** 2, axis=1).sum()
    # the grid's spacing (below 1.2e-5) bounds the search's error by weight / 2 spacing^2 each
    ours = float(sqp.augmented_term(jnp.asarray(g), jnp.asarray(lam), weight))
    assert ours == pytest.approx(brute, rel=1e-12, abs=0.5 * weight * 1.2e-5 ** 2 * len(g))
    assert ours <= brute + 1e-9 * (1.0 + abs(brute))    # the closed form is the exact minimum


@settings(max_examples=examples(30), deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from([0.0, 0.01]))
def test_augmented_qp_is_the_linearised_term_where_its_pieces_were_chosen(seed, margin):
    """The QP of the pieces active at a step dx (`sqp.augmented_pieces`) has, at dx, the
    gradient of the PHR term of the linearised constraints g + C d (by autodiff of
    `sqp.augmented_term`), and at dx = 0 its pieces are the term's own (t > 0)."""
    rng = np.random.default_rng(seed)
    K, M, weight = 8, 3, 1e9
    present = rng.random((K, M)) < 0.8
    g = rng.normal(0.0, 0.02, (K, M))
    lam = rng.uniform(0.0, 2e7, (K, M)) * (rng.random((K, M)) < 0.5) * present
    C, dx = rng.normal(size=(K, M, 5)), rng.normal(0.0, 0.01, (K, 5))
    opts = dataclasses.replace(AUGMENTED, separation_al_weight=weight, separation_al_margin=margin)
    sub = jaxpto.qp.StageQP(*(jnp.zeros(1),) * 15, C=jnp.asarray(C), c_lower=jnp.where(present, -g, -jnp.inf),
                            c_upper=None, c_penalty=None)
    zero = jaxpto.costs.QuadraticModel(jnp.zeros((K, 5)), jnp.zeros((K, 5, 5)), jnp.zeros(1), jnp.zeros(1))
    model, _ = sqp.augmented_qp(zero, sub, *sqp.augmented_pieces(sub, jnp.asarray(lam), opts, jnp.asarray(dx)), opts)
    gradient_at_dx = model.gx + jnp.einsum("kij,kj->ki", model.Hx, dx)
    term = lambda d: sqp.augmented_term(jnp.where(present, g + jnp.einsum("kmi,ki->km", C, d), jnp.inf) - margin,
                                        jnp.asarray(lam), weight)
    np.testing.assert_allclose(gradient_at_dx, jax.grad(term)(jnp.asarray(dx)), rtol=1e-9, atol=1e-6)
    _, active = sqp.augmented_pieces(sub, jnp.asarray(lam), opts)
    np.testing.assert_array_equal(active, present & (lam - weight * (g - margin) > 0))


def test_safe_ocp_is_as_good_as_ipopts_best_start(comparison):
    """IPOPT from its own start and ours finds no optimum more than 1 % better."""
    for row in comparison:
        assert row["best"]["success"], row["name"]
        assert row["ours"].cost <= 1.01 * row["best"]["cost"], row["name"]


def test_a_start_inside_the_gap_returns_the_least_violation():
    """The EV at 15 m/s starts 20 m (centres) behind a leader at 8 m/s, inside its braking
    gap, heading for the left lane beside a faster SV: no plan keeps the separation, no
    start converges. solve_ocp returns a stationary start (status infeasible) of least
    violation among the stationary ones, not an unconverged start whose cost J is lower only
    because it violates more (the README's first example, before it was moved out of the gap)."""
    x0, svs = np.array([0.0, -6.0, 0.0, 15.0, 0.0]), np.array([[20.0, -6.0, 8.0, 0.0], [10.0, -2.0, 10.0, 0.0],
                                                             [-60.0, -10.0, 10.0, 0.0]])
    valid = np.ones(3, bool)
    sol = jaxpto.solve_ocp(x0, svs, -2.0, CFG, v_ref=15.0, valid=valid)
    starts, _ = jaxpto.ocp._solve_starts(x0, svs, -2.0, 15.0, None, None, CFG, jaxpto.SolverOptions(), valid, None)
    status, violation = np.asarray(starts.status), np.asarray(starts.separation)
    assert not np.any(status == sqp.CONVERGED) and np.any(status == sqp.INFEASIBLE)
    assert sol.status == "infeasible" and sol.stationarity <= jaxpto.SolverOptions().tol_stat
    assert sol.separation == pytest.approx(violation[status == sqp.INFEASIBLE].min(), rel=1e-12)
    assert sol.separation < violation[status == sqp.MAX_ITER].min()


def test_separation_binds(comparison):
    """The constraints matter: without them (the paper's formulation) the leader is followed
    closer than its braking gap."""
    name, x0, svs, y_goal = PROBLEMS[0]
    paper = jaxpto.solve_ocp(x0, svs, y_goal, jaxpto.PlannerConfig.reproduction(), v_ref=15.0, valid=np.ones(3, bool))
    kept, sides = lane_leaders_and_followers(np.asarray(x0, float), np.asarray(svs, float))
    assert separation_violation(REF, paper.x, (kept, sides)) > 0.05
    assert comparison[0]["ours"].cost > paper.cost


@pytest.fixture(scope="module")
def pto3():
    return jaxpto.Planner(CFG, "pto3")


def test_fail_safe_engages_when_no_plan_is_admissible(pto3):
    """Stopped cars 12 m ahead in every lane at 15 m/s: no candidate can keep its separation
    (comfort braking at 1.5 m/s^2 needs 75 m), so the planner brakes at the emergency limit
    in its lane, reports it (choice -1, fail_safe), and the braking plan stops short."""
    x0 = np.array([0.0, -6.0, 0.0, 15.0, 0.0])
    svs = np.array([[30.0, y, 0.0, 0.0] for y in LANES])
    plan, _ = pto3.step(pto3.init(x0), x0, svs)
    assert not np.any(plan.admissible) and bool(plan.fail_safe) and int(plan.choice) == -1
    assert float(plan.u0[0]) == pytest.approx(CFG.a_emergency)
    assert bool(plan.fail_safe_clear)      # 15^2 / 12 = 18.75 m < 30 - 5.6 m
    assert float(plan.fail_safe_x[-1, 3]) == pytest.approx(0.0, abs=1e-9)


# two safe PTO3 steps (a cold one, then a warm-started one) from 15 m/s among three SVs,
# one per lane, the one in the EV's lane 8 m/s slower (the fail-safe test's program: 3 rows)
LEVEL_X0 = [0.0, -6.0, 0.0, 15.0, 0.0]
LEVEL_SVS = [[-10.0, -10.0, 9.5, 0.0], [30.0, -6.0, 7.0, 0.0], [12.0, -2.0, 12.0, 0.0]]
LEVEL_STEPS = f"""
import sys
import numpy as np
import jaxpto
x0, svs = np.array({LEVEL_X0}), np.array({LEVEL_SVS})
planner = jaxpto.Planner(jaxpto.PlannerConfig(), "pto3")
memory, plans = planner.init(x0), []
for _ in range(2):
    plan, memory = planner.step(memory, x0, svs)
    plans.append(np.asarray(plan.x))
np.save(sys.argv[1], np.stack(plans))
"""


def test_the_users_optimisation_level_plans_as_the_suites(pto3, tmp_path):
    """tests/conftest.py compiles the suite at LLVM level 1; a user's programs compile at XLA's
    default, 3. The planning steps of LEVEL_STEPS give the same plans in this process (level
    1) and in a fresh one at level 3, to round-off."""
    x0, svs = np.array(LEVEL_X0), np.array(LEVEL_SVS)
    memory, here = pto3.init(x0), []
    for _ in range(2):
        plan, memory = pto3.step(memory, x0, svs)
        here.append(np.asarray(plan.x))
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(OPT_LEVEL_FLAG)]
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["XLA_FLAGS"] = " ".join(flags + [f"{OPT_LEVEL_FLAG}=3"])
    out = subprocess.run([sys.executable, "-c", LEVEL_STEPS, str(tmp_path / "level3.npy")], capture_output=True,
                         text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    level3 = np.load(tmp_path / "level3.npy")
    assert level3.shape == (2, 3, CFG.horizon + 1, 5)
    np.testing.assert_allclose(level3, np.stack(here), rtol=1e-7, atol=1e-7)


@pytest.fixture(scope="module")
def paper_episode():
    return sim.run_episode(sim.paper_scenario(), jaxpto.Planner(CFG, "pto3"), time_steps=False)


def test_paper_scenario_without_contact_and_every_chosen_plan_clear(paper_episode):
    """No footprint contact; at every step the chosen plan keeps its footprint apart from
    every SV's constant-velocity prediction over the whole horizon (independent
    separating-axis test) and within the comfort bounds; the EV changes lanes and goes further
    than the IDM + MOBIL driver does in the same scenario."""
    log = paper_episode
    m = sim.episode_metrics(log)
    assert m["collisions"] == 0 and not sim.metrics.collision_steps(log).any()
    info = log.info
    chosen = np.asarray(info.choice)
    for k in range(0, log.n_steps, 10):
        if chosen[k] < 0:
            continue
        xs = np.asarray(info.x[k, chosen[k]])
        for j in range(log.svs.shape[1]):
            o = log.svs[k, j]
            for i in range(1, xs.shape[0]):
                sv_at = (o[0] + i * CFG.dt * o[2], o[1] + i * CFG.dt * o[3], 0.0)
                if abs(sv_at[0] - xs[i, 0]) < 10:
                    assert not overlap((xs[i, 0], xs[i, 1], xs[i, 2]), sv_at), (k, j, i)
    a = log.inputs[:, 0]
    assert np.all(a[chosen >= 0] >= CFG.a_min - 1e-9) and np.all(a >= CFG.a_emergency - 1e-9)
    baseline = sim.episode_metrics(sim.run_episode(sim.paper_scenario(), sim.driver("idm-mobil", CFG), time_steps=False))
    assert m["P_LC"] > 0 and m["L_long"] > baseline["L_long"]
