"""The notebooks in examples/ run top to bottom (in a copy of the folder: their outputs stay out of the tree)."""

import base64
import io
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import nbformat
import pytest
from nbclient import NotebookClient

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
CELL_TIMEOUT_S = 300  # a loaded machine; each notebook takes ~20 s alone


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.ipynb")))
def test_notebook_runs(name, tmp_path):
    for item in EXAMPLES.iterdir():
        if item.is_file():
            shutil.copy(item, tmp_path / item.name)
    nb = nbformat.read(tmp_path / name, as_version=4)
    NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [out for cell in nb.cells for out in cell.get("outputs", []) if out.get("output_type") == "error"]
    assert not errors
    # each notebook draws the figure it is about: shown inline and saved, with something drawn in it
    images = [out["data"]["image/png"] for cell in nb.cells for out in cell.get("outputs", [])
              if "image/png" in out.get("data", {})]
    assert images, "the notebook shows no figure"
    saved = sorted((tmp_path / "out").glob("*.png"))
    assert saved, "the notebook saves no figure"
    for png in [base64.b64decode(images[-1])] + [p.read_bytes() for p in saved]:
        pixels = plt.imread(io.BytesIO(png), format="png")
        assert pixels.shape[0] > 100 and pixels.std() > 0.05  # not a blank canvas


def test_there_are_notebooks():
    assert len(list(EXAMPLES.glob("*.ipynb"))) >= 1
