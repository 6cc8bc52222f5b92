"""The walkthrough notebook runs, at a tiny size, and is committed without outputs."""

import os
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parent.parent / "notebooks" / "mission_walkthrough.ipynb"


def test_notebook_is_committed_with_outputs_cleared():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None


def test_notebook_executes_at_tiny_size(tmp_path, monkeypatch):
    monkeypatch.setenv("GAINFIELD_NOTEBOOK_TINY", "1")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    import json

    metrics = json.loads((tmp_path / "runs" / "notebook" / "metrics.json").read_text())
    assert metrics["status"] == "view budget captured", (metrics["status"], metrics.get("error"))
    assert metrics["views_captured"] == metrics["view_budget"] and "evaluation" in metrics
    assert 5.0 < metrics["evaluation"]["psnr"] < 40.0
