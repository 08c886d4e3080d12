"""Every notebook runs top to bottom (small switch on) and ends with its own assertions."""

import glob
import os

import pytest

nbformat = pytest.importorskip("nbformat", reason="the notebooks need the test extra (nbclient, ipykernel)")
nbclient = pytest.importorskip("nbclient")

HERE = os.path.dirname(__file__)
NOTEBOOKS = sorted(glob.glob(os.path.join(HERE, "..", "notebooks", "*.ipynb")))


def test_there_are_four_notebooks():
    names = [os.path.basename(p) for p in NOTEBOOKS]
    assert names == ["01_reproduce_paper.ipynb", "02_sweeps_and_regions.ipynb", "03_tuning.ipynb", "04_robustness.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_notebook_runs_and_its_checks_pass(path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), "commit notebooks without outputs"
    assert "assert" in nb.cells[-1].source, "the last cell must check something"
    monkeypatch.setenv("SMOJAX_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": os.path.dirname(path)}})
    client.execute()  # raises CellExecutionError (with the cell and traceback) on any failure
