import json

import matplotlib.image as mpimg

from activesolid_jax.cli import main


def test_demo_quick_writes_figure_and_summary(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["force_residual"] <= 1e-9
    assert summary["traction_residual"] <= 1e-9
    assert summary["aspect_ratio"] > 1.02  # the anisotropic band elongates the free tissue
    img = mpimg.imread(out / "statics.png")
    assert img.shape[0] > 100 and img.shape[1] > 300 and img.std() > 0.01  # non-empty picture
    # an existing result is not overwritten without --force
    assert main(["demo", "--quick", "--out", str(out)]) == 2
    assert "aspect ratio" in capsys.readouterr().out


def test_info(capsys):
    assert main(["info"]) == 0
    assert "activesolid_jax" in capsys.readouterr().out
