"""Every notebook is executed top to bottom (its cells assert), and committed
without outputs."""

import json
import os
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_without_outputs(path):
    nb = json.loads(path.read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            assert not cell.get("outputs"), f"{path.name}: a code cell has outputs"
            assert cell.get("execution_count") is None, f"{path.name}: execution counts"
    code = "".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    assert "assert" in code, f"{path.name}: no asserting check"
    assert "def " not in code.replace("    def ", ""), (
        f"{path.name}: notebooks call rwref, they do not redefine library code")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_executes(path, tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(path, as_version=4)
    env_before = dict(os.environ)
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ["RWREF_NOTEBOOK_OUT"] = str(tmp_path)
    try:
        client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                         resources={"metadata": {"path": str(tmp_path)}})
        client.execute()   # raises CellExecutionError when any cell's assert fails
        ran = [c for c in nb.cells if c.cell_type == "code"]
        assert ran and all(c.get("execution_count") is not None for c in ran), \
            f"{path.name}: not every code cell was executed"
        errors = [o for c in ran for o in c.get("outputs", []) if o.get("output_type") == "error"]
        assert not errors, f"{path.name}: error outputs {errors[:1]}"
    finally:
        os.environ.clear()
        os.environ.update(env_before)
