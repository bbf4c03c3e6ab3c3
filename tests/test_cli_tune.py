"""`python -m sim tune` refuses bad arguments with a message that names the problem (the
tuning itself is exercised by tests/test_surrogate.py and notebooks/04_tuning.ipynb; its
--set by tests/test_cli_options.py)."""

import subprocess
import sys

import pytest

from sim.tune_cli import parse_args


@pytest.mark.parametrize("args, message", [
    (["--train", "0"], "--train must be >= 1"),
    (["--learning-rate", "-1"], "--learning-rate must be > 0"),
    (["--planner", "idm-mobil"], "invalid choice"),
    (["--params", "nope", "--train", "1", "--test", "1"], "cannot tune ['nope']"),
    (["--params", "v_min"], "['v_min'] must be positive in the starting config"),   # v_min = 0: no logarithm
])
def test_bad_arguments_are_refused(args, message, capsys):
    """Refused by the parser (exit status 2), before any scenario is drawn or program compiled."""
    with pytest.raises(SystemExit) as exit_:
        parse_args(args)
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_the_command_line_reaches_the_parser():
    run = subprocess.run([sys.executable, "-m", "sim", "tune", "--train", "0"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 2, run.stdout + run.stderr
    assert "--train must be >= 1" in run.stderr
