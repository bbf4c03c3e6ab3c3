"""`python -m sim tune` refuses bad arguments with a message that names the problem (the
tuning itself is exercised by tests/test_surrogate.py and notebooks/04_tuning.ipynb)."""

import subprocess
import sys

import pytest


@pytest.mark.parametrize("args, message", [
    (["--train", "0"], "--train must be >= 1"),
    (["--learning-rate", "-1"], "--learning-rate must be > 0"),
    (["--planner", "idm-mobil"], "invalid choice"),
    (["--params", "nope", "--train", "1", "--test", "1"], "cannot tune ['nope']"),
    (["--params", "v_min"], "['v_min'] must be positive in the starting config"),   # v_min = 0: no logarithm
    (["--set", "n_perceived=-1"], "--set n_perceived=-1 on preset 'paper': n_perceived must be >= 0"),
    (["--set", "nope=1"], "'nope=1' is not NAME=VALUE"),
    (["--set", "safety_lambda=-5", "--params", "ell_a"], "safety_lambda"),     # on the start and --compare presets
])
def test_bad_arguments_are_refused(args, message):
    """Refused by the parser (exit status 2), before any scenario is drawn or program compiled."""
    run = subprocess.run([sys.executable, "-m", "sim", "tune", *args], capture_output=True, text=True, timeout=300)
    assert run.returncode == 2, run.stdout + run.stderr
    assert message in run.stderr
