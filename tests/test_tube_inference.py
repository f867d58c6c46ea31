"""The tube in ``activesolid infer`` (issue "inference on real movies", item 3): tracks on a
cylindrical pull-back (x the arclength around from the seam, y along the axis), periodic
around and bounded along; the fit folds each residual by the model's own circumference
(``TubeMap.fold``), so cells that cross the seam need no unwrapping, and the screening
unwraps around before its jump check. The shipped example is a twin made on a finer grid."""

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest
import tomllib

import activesolid_jax as asj
from activesolid_jax import cli, tube
from activesolid_jax._results.config import ConfigError, example_dir, validate


def _cfg_text(extra_data="", model="gamma_t1 = 0.0\nmechanics = false"):
    return open(os.path.join(example_dir(), "infer_tube_tracks.toml")).read().replace(
        'origin_y = 20.0                      # y of rim 0', 'origin_y = 20.0\n' + extra_data).replace(
        "gamma_t1 = 0.0\nmechanics = false", model)


def test_fold_takes_the_nearest_periodic_image():
    g = tube.TubeGrid(6, 12, 2 * np.pi, 3.0)
    w = g.map(1.3 * g.xi)  # period 1.3 × 2π
    P = complex(w.period)
    d = jnp.asarray([0.2 + 0.1j, 0.2 - P, 0.2 + 2 * P + 0.5j])
    assert np.allclose(np.asarray(w.fold(d)), [0.2 + 0.1j, 0.2, 0.2 + 0.5j])
    disk = asj.DiskGrid(6, 12)
    assert np.allclose(np.asarray(disk.map(disk.xi).fold(d)), np.asarray(d))  # no period: the identity


def test_tube_infer_config_reads_and_screens_the_shipped_pull_back(tmp_path):
    """The example's tracks cross the seam (steps of about the circumference): the screening
    unwraps them and passes; the fit gets the positions as the pull-back gives them."""
    from activesolid_jax.cli._common import _make_grid
    from activesolid_jax.cli._infer_steps import load_data

    path = os.path.join(example_dir(), "infer_tube_tracks.toml")
    cfg = validate(tomllib.loads(open(path).read()), "infer")
    prep = load_data(cfg, path, _make_grid(cfg))
    x = np.asarray(prep.tracks.x)
    assert x.min() >= 0 and x.max() < 1.1 * 300.0  # still wrapped on [0, P(t))
    steps = np.abs(np.diff(np.where(np.asarray(prep.data.mask), np.asarray(prep.data.positions).real, np.nan), axis=1))
    assert np.nanmax(steps) > 3.0  # a seam crossing, in simulation units (C = 2π)
    assert prep.screening["checked"] == int(np.asarray(prep.data.mask).sum())
    # bad configs on a tube, each a one-line error naming the key
    for text, match in ((_cfg_text(model="gamma_t1 = 0.0\nmechanics = true\nrims = 'clamped'"), "`model.rims`"),
                        (_cfg_text().replace('tracks = "tracks_tube_example.csv"', 'piv = "p.npz"'),
                         "`data.piv` on a tube")):
        with pytest.raises(ConfigError, match=match):
            validate(tomllib.loads(text), "infer")
    disk = open(os.path.join(example_dir(), "infer_disk_tracks.toml")).read().replace(
        "origin_y = 180.0", "origin_y = 180.0\ncircumference = 300.0")
    with pytest.raises(ConfigError, match=r"`data.circumference` does not apply to `grid.kind` = 'disk' \(it is a key of 'tube'\)"):
        validate(tomllib.loads(disk), "infer")
    # a track that starts beyond a rim is named
    lines = open(os.path.join(example_dir(), "tracks_tube_example.csv")).read().splitlines()
    (tmp_path / "tracks_tube_example.csv").write_text("\n".join(lines + ["999,0.0,10.0,900.0", "999,7.0,10.0,901.0"]))
    (tmp_path / "c.toml").write_text(open(path).read())
    assert cli.main(["infer", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


@pytest.mark.slow  # ~30 s: the shipped tube example through the front door
def test_shipped_tube_example_recovers_its_truth(tmp_path, capsys):
    """``activesolid infer infer_tube_tracks``: m within 5% of the truth (1% noise, 20% gaps,
    8 seam crossings, made on a 12×24 grid, fitted on 8×16), and the 2σ coverage of the
    coefficients at least 0.8."""
    out = tmp_path / "o"
    assert cli.main(["infer", "infer_tube_tracks", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    truth = json.load(open(os.path.join(example_dir(), "tracks_tube_example_truth.json")))
    c, ct = np.asarray(s["coefficients"]), np.asarray(truth["coefficients"])
    assert np.linalg.norm(c - ct) / np.linalg.norm(ct) < 0.05
    assert np.mean(np.abs(c - ct) / np.asarray(s["coefficient_std"]) < 2) >= 0.8
    assert s["converged"] and s["unplaced_tracks"] == []
    assert (out / "inference.png").exists() and (out / "inference.nc").exists()
