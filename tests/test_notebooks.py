"""Every notebook runs top to bottom on the shipped data; each asserts its own numbers last."""

import time
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path):
    book = nbformat.read(path, as_version=4)
    assert all(not cell.get("outputs") for cell in book.cells if cell.cell_type == "code"), (
        f"{path.name}: outputs must be stripped in git")
    start = time.perf_counter()
    # a cell's limit, with room for a slow machine: notebook 03's first cell compiles two replay
    # gradients and takes 24 Adam steps (the whole notebook: 429 s in CI)
    NotebookClient(book, timeout=1800, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    print(f"\n[{path.name}] {time.perf_counter() - start:.1f} s")
    last = book.cells[-1]
    assert any("ok" in out.get("text", "") for out in last.outputs)


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 3
