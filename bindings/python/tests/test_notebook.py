"""docs/notebooks/explain.ipynb, run from top to bottom as a reader runs it, so it cannot
go stale. Needs nbclient, ipykernel and matplotlib; skipped without them unless
RIA_NOTEBOOK=1 (tools/python_test.sh sets it), where their absence fails. With
RIA_CAPTUM=1 the Captum cell must have run too."""

import importlib
import os

import pytest

from test_ria import ROOT


def need(name):
    if os.environ.get("RIA_NOTEBOOK") == "1":
        return importlib.import_module(name)
    return pytest.importorskip(name)


def test_the_notebook_runs_and_shows_what_it_says():
    nbformat, nbclient = need("nbformat"), need("nbclient")
    need("ipykernel"), need("matplotlib")
    path = ROOT / "docs" / "notebooks" / "explain.ipynb"
    nb = nbformat.read(path, as_version=4)
    nbclient.NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    text = []
    images = 0
    for c in nb.cells:
        for out in c.get("outputs", []):
            text.append(out.get("text", ""))
            data = out.get("data", {})
            text.append(data.get("text/plain", "") + data.get("text/markdown", ""))
            images += "image/png" in data
    text = "\n".join(text)
    assert "sentence:" in text and "tape (recording)" in text, text
    assert "| attention |" in text and "| integrated_gradients |" in text, text
    assert "passed True" in text, text
    assert images >= 2, images
    if os.environ.get("RIA_CAPTUM") == "1":
        assert "Captum agreement" in text, text
