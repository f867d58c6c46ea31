"""Execute the notebooks' code cells (small grids) so that they cannot rot."""

import json
import os
import pathlib

import pytest

NOTEBOOKS = sorted((pathlib.Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
# long notebooks (L-BFGS through the dynamics; disk runs) run in CI's slow phase
SLOW = {"inverse_design.ipynb", "qc_flow_convergent_extension.ipynb", "disk_statics.ipynb", "track_inference.ipynb",
        "cells_and_continuum.ipynb", "germband_tube.ipynb"}
PARAMS = [pytest.param(p, marks=pytest.mark.slow) if p.name in SLOW else p for p in NOTEBOOKS]


@pytest.mark.parametrize("path", PARAMS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    nb = json.loads(path.read_text())
    ns: dict = {}
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            src = cell["source"] if isinstance(cell["source"], str) else "".join(cell["source"])
            exec(compile(src, f"{path.name}", "exec"), ns)
    pngs = [p for p in os.listdir(tmp_path) if p.endswith(".png")]
    assert pngs, "a notebook should write at least one figure"
