"""examples/tour.ipynb runs top to bottom in a real Jupyter kernel (nbclient), so the
library tour cannot rot: every cell executes, the plots are drawn, the error is the one
line the library promises."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
TOUR = ROOT / "examples" / "tour.ipynb"


def test_the_tour_notebook_executes(tmp_path):
    nb = nbformat.read(TOUR, as_version=4)
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})  # fmt: skip
    client.execute()  # raises CellExecutionError on the first failing cell
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 2, "the coverage plot and the sweep plot"
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "key 'L': value 'forty' is not allowed" in text
    tables = [o["data"]["text/plain"] for o in outputs if "text/plain" in o.get("data", {})]
    assert any("gilbert-elliott" in t for t in tables), "the sweep's median table"
    assert list(tmp_path.iterdir()) == [], "the tour writes files only where it says"
