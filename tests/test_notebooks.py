"""The notebooks in notebooks/: committed without outputs, and they run headless without error.

Each notebook is executed with nbclient in a fresh kernel (working directory notebooks/).
The kernel must be the interpreter running the tests (where jaxpto and sim are installed):
the "python3" kernel spec is used when it launches a plain `python` (which jupyter_client
maps to sys.executable) or sys.executable itself; otherwise a temporary kernel spec for
sys.executable is written and used. Together the notebooks take about 2-3 minutes on 2 CPU
cores (mostly compilation).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = ("01_planning_step.ipynb", "02_paper_experiment.ipynb", "03_batched_what_if.ipynb", "04_tuning.ipynb")
CELL_TIMEOUT_S = 300


def test_the_notebooks_are_there():
    names = {path.name for path in NOTEBOOKS}
    assert set(EXPECTED) <= names, f"missing notebooks: {sorted(set(EXPECTED) - names)}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.name)
def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.cells, f"{path.name} has no cells"
    for index, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        assert cell.get("outputs") == [], f"{path.name}: code cell {index} has outputs; clear them before committing"
        assert cell.get("execution_count") is None, (
            f"{path.name}: code cell {index} has execution_count {cell.get('execution_count')}; clear it")


def _launches_this_interpreter(argv: list[str]) -> bool:
    """Whether a kernel spec's argv starts the interpreter running the tests (jupyter_client
    replaces a bare python / python3 / python3.X by sys.executable)."""
    if not argv:
        return False
    major, minor = sys.version_info[:2]
    if argv[0] in ("python", f"python{major}", f"python{major}.{minor}"):
        return True
    try:
        return os.path.samefile(argv[0], sys.executable)
    except OSError:
        return False


@pytest.fixture(scope="module")
def kernel_name(tmp_path_factory):
    """The kernel spec to run the notebooks with: "python3" if it starts this interpreter,
    else a temporary spec for sys.executable (found through JUPYTER_PATH)."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        spec = KernelSpecManager().get_kernel_spec("python3")
        if _launches_this_interpreter(list(spec.argv)):
            yield "python3"
            return
    except NoSuchKernel:
        pass
    root = tmp_path_factory.mktemp("jupyter")
    spec_dir = root / "kernels" / "jaxpto-tests"
    spec_dir.mkdir(parents=True)
    (spec_dir / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "jaxpto tests", "language": "python"}))
    previous = os.environ.get("JUPYTER_PATH")
    os.environ["JUPYTER_PATH"] = os.pathsep.join([str(root)] + ([previous] if previous else []))
    try:
        yield "jaxpto-tests"
    finally:
        if previous is None:
            os.environ.pop("JUPYTER_PATH", None)
        else:
            os.environ["JUPYTER_PATH"] = previous


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.name)
def test_notebook_runs(path, kernel_name):
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, kernel_name=kernel_name, timeout=CELL_TIMEOUT_S,
                                     allow_errors=False,
                                     resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
    client.execute()        # raises CellExecutionError (with the traceback) if any cell fails
    for index, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            errors = [out for out in cell.outputs if out.get("output_type") == "error"]
            assert not errors, f"{path.name}: cell {index} raised {errors[0].get('ename')}"
