"""The batch runner (sim/batch.py), its statistics (sim/stats.py) and `python -m sim batch`:
batched episodes equal single ones, sharding over devices and processes changes nothing."""

import dataclasses
import json
import os
import socket
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import jaxpto
import sim
from sim.batch import run_batch
from sim.random_scenarios import SETTINGS, random_scenarios, scenario_at
from sim.stats import summarise, wilson_interval

SHORT = dataclasses.replace(SETTINGS["mixed"], duration=2.0, n_svs=3)   # test_closed_loop's episode size


@pytest.fixture(scope="module")
def planner():
    return jaxpto.Planner(jaxpto.PlannerConfig.reproduction(horizon=20), "pto3")


@pytest.fixture(scope="module")
def scenarios():
    return random_scenarios(jax.random.key(11), 3, SHORT)


@pytest.fixture(scope="module")
def batch(scenarios, planner):
    return run_batch(scenarios, planner, chunk_size=2, progress=False)   # 2 chunks, 1 padded


def test_batch_equals_single_episodes(batch, scenarios, planner):
    assert batch.n == 3 and batch.chunk_size == 2 and batch.wall_s > 0
    for i in range(3):
        single = sim.episode_metrics(sim.run_episode(scenario_at(scenarios, i), planner, time_steps=False))
        for name, value in single.items():
            if name != "T_solve_ms":
                np.testing.assert_allclose(batch.metrics[name][i], value, rtol=1e-8, atol=1e-8, err_msg=name)


def test_chunking_does_not_change_results(batch, scenarios, planner):
    whole = run_batch(scenarios, planner, chunk_size=8, progress=False)
    assert whole.chunk_size == 3
    for name in batch.metrics:
        np.testing.assert_allclose(whole.metrics[name], batch.metrics[name], rtol=1e-9, atol=1e-9)


def test_values_are_inputs_of_one_program(batch, scenarios, planner):
    """values={"safety_lambda": lam} runs the planner of cfg.replace(safety_lambda=lam): from
    the paper's lambda = 5, values of 5e5 give the fixture's planner's episodes (lambda = 5e5
    in its config); a second value runs in the same program, and the weight takes effect."""
    paper = jaxpto.Planner(planner.cfg.replace(safety_lambda=5.0), "pto3")
    run = lambda lam: run_batch(scenarios, paper, chunk_size=2, progress=False, values={"safety_lambda": lam})
    swept = run(5e5)
    for name in batch.metrics:
        np.testing.assert_allclose(swept.metrics[name], batch.metrics[name], rtol=1e-6, atol=1e-6, err_msg=name)
    weak = run(5.0)
    assert swept.compile_s > 0 and weak.compile_s == 0.0
    # the smaller weight lets the EV closer to the SVs (a smaller least barrier value S_min)
    assert np.all(weak.metrics["S_min"] <= swept.metrics["S_min"] + 1e-6)
    assert np.any(weak.metrics["S_min"] < swept.metrics["S_min"] - 0.05)


def test_bad_input(planner, scenarios):
    with pytest.raises(ValueError, match="batched"):
        run_batch(sim.paper_scenario(), planner)
    with pytest.raises(ValueError, match="Planner"):
        run_batch(scenarios, "pto3")
    with pytest.raises(ValueError, match="chunk_size"):
        run_batch(scenarios, planner, chunk_size=0)
    with pytest.raises(ValueError, match="not tunable"):
        run_batch(scenarios, planner, values={"horizon": 10})
    with pytest.raises(ValueError, match="safety_lambda"):
        run_batch(scenarios, planner, values={"safety_lambda": float("nan")})
    with pytest.raises(ValueError, match="not a planner"):
        run_batch(scenarios, sim.driver("idm-mobil", planner.cfg), values={"safety_lambda": 1.0})
    nan = jax.tree.map(np.array, scenarios)           # numpy copies of the leaves
    nan.ego[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        run_batch(nan, planner)


# --------------------------------------------------------------------------- devices, hosts
def _python(code, env=None, timeout=600):
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                         env={**os.environ, **(env or {})}, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_sharded_over_two_devices_equals_one_device():
    # the sharding is the same for every policy: the baseline driver compiles in a second
    out = _python("""
        import dataclasses, jax, numpy as np, jaxpto, sim
        from sim.batch import run_batch
        from sim.random_scenarios import SETTINGS, random_scenarios
        assert jax.device_count() == 2
        scenarios = random_scenarios(jax.random.key(5), 5, dataclasses.replace(SETTINGS["mixed"], duration=3.0, n_svs=6))
        driver = sim.driver("idm-mobil", jaxpto.PlannerConfig.reproduction())
        two = run_batch(scenarios, driver, chunk_size=4, progress=False)
        one = run_batch(scenarios, driver, chunk_size=4, devices=jax.devices()[:1], progress=False)
        assert (two.n_devices, one.n_devices) == (2, 1)
        for name in one.metrics:
            np.testing.assert_array_equal(two.metrics[name], one.metrics[name], err_msg=name)
        print("identical")
    """, env={"XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"})
    assert "identical" in out


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_processes_equal_one(tmp_path):
    # `python -m sim batch` in two processes (gloo collectives on the CPU), one device each,
    # against run_batch on the same scenarios in this process (the baseline driver: the
    # machinery is the same for every policy, and it compiles in a second)
    coordinator = f"localhost:{_free_port()}"
    args = ["-m", "sim", "batch", "--n", "3", "--planner", "idm-mobil", "--behaviour", "mixed", "--duration", "3",
            "--n-svs", "6", "--seed", "2", "--no-progress", "--coordinator", coordinator, "--num-processes", "2"]
    procs = [subprocess.Popen([sys.executable, *args, "--process-id", str(i), "--out", str(tmp_path / f"p{i}.json")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-3000:]
    multi = json.loads((tmp_path / "p0.json").read_text())
    assert not (tmp_path / "p1.json").exists()                 # only process 0 writes
    run = multi["runs"]["idm-mobil/mixed"]
    assert run["n_processes"] == 2 and run["n_devices"] == 2
    scenarios = random_scenarios(jax.random.key(2), 3, dataclasses.replace(SETTINGS["mixed"], duration=3.0, n_svs=6))
    here = run_batch(scenarios, sim.driver("idm-mobil", jaxpto.PlannerConfig.reproduction()), progress=False)
    for name, values in multi["episodes"]["idm-mobil/mixed"].items():
        np.testing.assert_array_equal(values, here.metrics[name], err_msg=name)


# --------------------------------------------------------------------------- statistics
@pytest.mark.parametrize("k, n", [(0, 10), (5, 10), (10, 10), (1, 100), (81, 263), (15, 148)])
def test_wilson_interval_inverts_the_score_test(k, n):
    """The Wilson interval is the set of p that the two-sided 95 % score test does not reject:
    |k/n - p| <= z sqrt(p (1 - p) / n), z = 1.959964. Its ends are where equality holds (or
    0 and 1), and just beyond them the test rejects."""
    z = 1.959963984540054
    score = lambda p: abs(k / n - p) / np.sqrt(p * (1 - p) / n)
    low, high = wilson_interval(k, n)
    assert 0.0 <= low <= k / n + 1e-12 and k / n <= high + 1e-12 and high <= 1.0
    for end, outward in ((low, -1e-6), (high, 1e-6)):
        if 1e-12 < end < 1.0 - 1e-12:
            assert score(end) == pytest.approx(z, rel=1e-9)
            assert score(end + outward) > z > score(end - outward)
        else:                                      # k = 0 or k = n: the interval reaches 0 or 1
            assert end == pytest.approx(0.0 if k == 0 else 1.0, abs=1e-12)


def test_wilson_interval_covers_95_percent():
    rng = np.random.default_rng(0)
    for p, n in ((0.2, 50), (0.05, 200), (0.5, 30)):
        k = rng.binomial(n, p, size=4000)
        covered = np.mean([lo <= p <= hi for lo, hi in (wilson_interval(int(x), n) for x in k)])
        assert 0.93 <= covered <= 0.975


def test_summary_of_hand_made_metrics():
    """Five episodes, counted by hand: contacts in episodes 1 and 3 (the EV at fault in 1),
    steps without an admissible candidate in 1 and 4."""
    metrics = dict(contacts=np.array([0, 2, 0, 1, 0]), ev_at_fault=np.array([0, 1, 0, 0, 0]),
                   no_safe=np.array([0.0, 10.0, 0.0, 0.0, 5.0]), failed=np.array([0.0, 0.5, 0.0, 0.0, 0.0]),
                   e_mean=np.array([0.1, 0.5, 0.2, 0.4, 0.3]), L_long=np.array([250.0, 300.0, 280.0, 260.0, 290.0]),
                   S_min=np.array([1.0, -0.5, 2.0, 0.5, 1.5]), A_mean=np.full(5, 0.2), P_LC=np.full(5, 100.0))
    s = summarise(metrics)
    assert s["n"] == 5
    assert (s["collision"]["k"], s["collision"]["rate"]) == (2, 0.4)
    assert (s["ev_at_fault"]["k"], s["ev_at_fault"]["rate"]) == (1, 0.2)
    assert (s["no_safe_episodes"]["k"], s["no_safe"], s["failed"]) == (2, 3.0, 0.1)
    low, high = s["collision"]["ci"]
    assert low < 0.4 < high
    # numpy's linear percentiles of 5 sorted values: p5 = v0 + 0.2 (v1 - v0), p95 = v3 + 0.8 (v4 - v3)
    assert s["e_mean"]["median"] == pytest.approx(0.3)
    assert s["e_mean"]["p5"] == pytest.approx(0.1 + 0.2 * 0.1)
    assert s["e_mean"]["p95"] == pytest.approx(0.4 + 0.8 * 0.1)
    assert s["S_min"]["median"] == 1.0 and s["L_long"]["median"] == 280.0


def test_batch_metrics_count_the_episodes(batch):
    """run_batch's metrics feed summarise: one value per episode, and no failed solves in
    ordinary traffic."""
    s = summarise(batch.metrics)
    assert s["n"] == 3 == batch.n
    assert s["failed"] == 0.0
    assert all(np.shape(values) == (3,) for values in batch.metrics.values())


@pytest.mark.parametrize("bad", [["--n", "0"], ["--planner", "pto4"], ["--num-processes", "2"],
                                 ["--duration", "-1"], ["--n-svs", "0"]])
def test_cli_refuses_bad_arguments(bad, capsys):
    from sim.batch_cli import parse_args
    with pytest.raises(SystemExit) as exit_:
        parse_args(bad)
    assert exit_.value.code == 2 and "error" in capsys.readouterr().err
