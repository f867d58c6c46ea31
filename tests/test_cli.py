import json

import matplotlib.image as mpimg
import numpy as np

import pytest

import activesolid_jax as asj
from activesolid_jax.cli import main


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_demo_quick_convergent_extension(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["aspect_ratio"] > 1.3  # the band extends the tissue
    assert summary["tension_anisotropy_with_t1"] < summary["tension_anisotropy_without_t1"]
    img = mpimg.imread(out / "convergent_extension.png")
    assert img.shape[0] > 300 and img.shape[1] > 1000 and img.std() > 0.01  # non-empty, expected size
    assert (out / "convergent_extension.gif").stat().st_size > 1000
    traj = asj.load_trajectory(out / "trajectory_t1.npz")
    assert traj.ts.shape == (4,) and np.isfinite(np.asarray(traj.w)).all()
    # an existing result is not overwritten without --force
    assert main(["demo", "--quick", "--out", str(out)]) == 2
    assert "aspect ratio" in capsys.readouterr().out
    # the saved result re-plots
    assert main(["plot", str(out), "--out", str(tmp_path / "re")]) == 0
    img = mpimg.imread(tmp_path / "re" / "replot.png")
    assert img.shape[1] > 1000 and img.std() > 0.01
    assert main(["plot", str(tmp_path / "nothing.npz")]) == 2


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_statics_demo(tmp_path):
    out = tmp_path / "statics"
    assert main(["demo", "--statics", "--quick", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["force_residual"] <= 1e-9 and summary["traction_residual"] <= 1e-9
    assert summary["aspect_ratio"] > 1.02
    img = mpimg.imread(out / "statics.png")
    assert img.shape[0] > 100 and img.shape[1] > 300 and img.std() > 0.01


def test_info(capsys):
    assert main(["info"]) == 0
    assert "activesolid_jax" in capsys.readouterr().out
