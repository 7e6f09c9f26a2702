"""examples/tutorial.ipynb runs from top to bottom in a fresh kernel (issue 27, item 10), in a
temporary folder (the FMU it exports lands there, nothing in the repository), and shows what
it says: the figures are displayed (a result's plot() never switches a notebook's backend off)
and the exported controller's run equals the Python law's."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "examples" / "tutorial.ipynb"


@pytest.mark.slow       # a kernel, a native export and a few short runs: ~30 s
def test_the_tutorial_notebook_runs(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    # the kernel imports this checkout's package, whatever is installed
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.delenv("MPLBACKEND", raising=False)       # the kernel's own: inline
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    plot_cells = [c for c in nb.cells if c.cell_type == "code" and "plot(" in c.source]
    assert len(plot_cells) >= 4 and len(images) >= len(plot_cells), "a plot cell displayed no figure"
    text = "\n".join(o.get("text", "") or o.get("data", {}).get("text/plain", "") for o in outputs)
    assert "Results('offset', 2 s: CKC ok, AFNTSMDC ok)" in text
    assert "('CKC.fmu', [])" in text                      # exported and valid
    assert (tmp_path / "CKC.fmu").is_file()
    assert not list(NOTEBOOK.parent.glob("*.fmu"))        # nothing written beside the notebook
