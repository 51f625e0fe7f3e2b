"""examples/tour.ipynb runs top to bottom in a real Jupyter kernel (nbclient), so the
library tour cannot rot: every cell executes, the plots are drawn, the error is the one
line the library promises. The client runs in a child process: its ZeroMQ threads stay
out of the suite's process (they hold back its wall-clock tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parents[1]
TOUR = ROOT / "examples" / "tour.ipynb"
EXECUTE = """
import sys, nbformat
from nbclient import NotebookClient
nb = nbformat.read(sys.argv[1], as_version=4)
NotebookClient(nb, timeout=600, kernel_name="python3",
               resources={"metadata": {"path": sys.argv[2]}}).execute()
nbformat.write(nb, sys.argv[3])
"""


def test_the_tour_notebook_executes(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    done = tmp_path / "executed.ipynb"
    proc = subprocess.run([sys.executable, "-c", EXECUTE, str(TOUR), str(work), str(done)],
                          capture_output=True, text=True, timeout=900)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]  # a failing cell: CellExecutionError
    nb = nbformat.read(done, as_version=4)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 2, "the coverage plot and the sweep plot"
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "key 'L': value 'forty' is not allowed" in text
    tables = [o["data"]["text/plain"] for o in outputs if "text/plain" in o.get("data", {})]
    assert any("gilbert-elliott" in t for t in tables), "the sweep's median table"
    assert list(work.iterdir()) == [], "the tour writes files only where it says"
