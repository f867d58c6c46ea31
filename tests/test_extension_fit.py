"""A fit that starts where the data are (issue "inference on real movies", item 1): twins of a
disk tissue that extends by half its size and more, made on a finer grid than the fit's, with
rim tracks, tracks that start late and 20% gaps. At the fit's start (m = 0) many tracks lie
outside the modelled tissue: their labels are held on the rim, the residuals stay finite, and
the fit brings the tissue out to them."""

import json
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import extending_disk_twin

import activesolid_jax as asj
from activesolid_jax import cli


def _truth(basis, stretch, seed):
    p = 0.1 * np.random.default_rng(100 + seed).standard_normal(basis.shape)
    p[0, 0, 0] += stretch  # a uniform shear on top: the tissue extends along x
    return jnp.asarray(p)


def _relative_error(basis, params, p_true):
    return float(jnp.sqrt(basis.amplitude(jnp.asarray(params) - p_true) / basis.amplitude(p_true)))


def test_a_fit_whose_tracks_start_outside_the_model_does_not_stop_at_its_start():
    """Coarse and quick: the tissue extends 1.5×, so many observations lie outside the
    undeformed disk; the fit runs (no FitError), the labels leave the rim, and a label
    outside the disk is held on it (project_labels) with finite residuals."""
    grid = asj.DiskGrid(6, 12)
    basis = asj.ZernikeRate(grid, 0, t_span=(0.0, 2.0))
    p_true = _truth(basis, 1.0, 0) * 0 + jnp.asarray([[[1.0, 0.0]]])
    data, noise, ext = extending_disk_twin(grid, basis, p_true, n_tracks=30, n_frames=4, noise_level=0.01, seed=1)
    assert ext > 1.5
    inf = asj.TrackInference(grid, basis, data, noise=noise)
    outside = np.abs(np.asarray(data.positions)[np.asarray(data.mask)]) > 1.0
    assert outside.sum() >= 10  # observations beyond the undeformed disk: held on its rim at m = 0
    res = inf.fit(max_iter=30)  # its first evaluation, at m = 0, is finite (no FitError)
    assert res.history.converged
    assert _relative_error(basis, res.params, p_true) < 0.02
    labels = np.asarray(res.predicted[1])
    assert grid.on_rim(labels).sum() <= 2  # at the end: rim tracks whose noise puts them just outside
    pts = jnp.asarray([0.3 + 0.1j, 1.7 - 0.4j])
    assert np.allclose(np.asarray(grid.project_labels(pts)), [0.3 + 0.1j, (1.7 - 0.4j) / abs(1.7 - 0.4j)])
    assert list(grid.on_rim(np.asarray(grid.project_labels(pts)))) == [False, True]


@pytest.mark.slow  # ~2 min: two fits of 24 coefficients to 150 tracks
def test_twin_that_extends_by_more_than_half_its_size():
    """Acceptance: a 1.6× extension (16×32 twin, 10×20 fit, time-dependent drive), 30% rim
    tracks, 30% late tracks, 20% gaps: m within 5% at 1% noise and 10% at 3%, and the 2σ
    coverage of the coefficients in [0.8, 1]."""
    fine, coarse = asj.DiskGrid(16, 32), asj.DiskGrid(10, 20)
    bf = asj.ZernikeRate(fine, 2, n_time=2, t_span=(0.0, 2.0))
    bc = asj.ZernikeRate(coarse, 2, n_time=2, t_span=(0.0, 2.0))
    p_true = _truth(bf, 1.2, 0)
    z = []
    for noise_level, tol in ((0.01, 0.05), (0.03, 0.10)):
        data, noise, ext = extending_disk_twin(fine, bf, p_true, n_tracks=150, n_frames=10,
                                               noise_level=noise_level, seed=0)
        assert ext > 1.5
        inf = asj.TrackInference(coarse, bc, data, noise=noise)
        assert inf.held_at_rim(bc.zeros()).sum() >= 20
        res = inf.fit(max_iter=60)
        err = _relative_error(bc, res.params, p_true)
        assert err < tol, (noise_level, err)
        z += list(np.ravel(np.abs(res.params - np.asarray(p_true)) / res.std))
    assert 0.8 <= np.mean(np.asarray(z) < 2) <= 1.0


@pytest.mark.slow  # ~1.5 min: the front door on an extending tissue in µm and minutes
def test_infer_command_on_a_tissue_that_extends(tmp_path):
    """``activesolid infer`` on the tracks of a tissue that extends 1.6× (a 300 µm disk over
    120 min, CSV in µm and minutes): it fits (no stop at the starting point), m within 5% at
    1% noise, and the summary counts the tracks held on the rim."""
    fine, coarse = asj.DiskGrid(16, 32), asj.DiskGrid(10, 20)
    bf = asj.ZernikeRate(fine, 2, t_span=(0.0, 2.0))
    bc = asj.ZernikeRate(coarse, 2, t_span=(0.0, 2.0))
    p_true = _truth(bf, 1.2, 1)
    data, noise, ext = extending_disk_twin(fine, bf, p_true, n_tracks=150, n_frames=10, noise_level=0.01, seed=1)
    assert ext > 1.5
    pos, mask, times = np.asarray(data.positions), np.asarray(data.mask), np.asarray(data.times)
    tid, tt = np.nonzero(mask)
    lines = ["track_id,t,x,y"] + [f"{i},{float(60.0 * times[k])!r},{float(250.0 + 150.0 * pos[i, k].real)!r},"
                                  f"{float(180.0 + 150.0 * pos[i, k].imag)!r}" for i, k in zip(tid, tt)]
    (tmp_path / "tracks.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "c.toml").write_text(f"""
[grid]
kind = "disk"
n_r = 10
n_theta = 20
[data]
tracks = "tracks.csv"
length_unit = "um"
time_unit = "min"
length_scale = 150.0
time_scale = 60.0
origin_x = 250.0
origin_y = 180.0
noise = {float(150.0 * noise)!r}
[basis]
max_order = 2
[model]
gamma_t1 = 0.0
mechanics = false
[fit]
max_iter = 60
""")
    out = tmp_path / "o"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        assert cli.main(["infer", str(tmp_path / "c.toml"), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] and s["unplaced_tracks"] == [] and s["tracks_held_on_rim"] <= 5
    err = _relative_error(bc, jnp.asarray(s["coefficients"]), p_true)
    assert err < 0.05, err
