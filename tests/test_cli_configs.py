"""`activesolid run | design | sweep | examples` on tiny TOML configs, and config errors."""

import json
import os

import jax.tree_util as jtu
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax import cli
from activesolid_jax._results.config import ConfigError, example_dir, examples, load_config

TINY_RUN = """
[grid]
kind = "torus"
n = 8
[model]
gamma_t1 = 1.0
[drive]
kind = "uniform"
rate = 0.3
[time]
t_end = 0.6
n_saves = 4
"""


def _write(tmp_path, text, name="c.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_run_writes_a_complete_result_that_reloads_exactly(tmp_path, capsys):
    out = tmp_path / "res"
    assert cli.main(["run", _write(tmp_path, TINY_RUN), "--out", str(out)]) == 0
    for f in ("trajectory.nc", "trajectory.npz", "config.json", "provenance.json", "summary.json", "trajectory.png"):
        assert (out / f).exists(), f
    a = asj.load_trajectory_netcdf(out / "trajectory.nc")
    b = asj.load_trajectory(out / "trajectory.npz")
    assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jtu.tree_leaves(a), jtu.tree_leaves(b)))
    s = json.loads((out / "summary.json").read_text())
    assert not s["partial"] and abs(np.log(s["aspect_ratio"]) - 0.3 * 0.6) < 1e-6
    assert s["worst_resolution"] == float(b.worst_resolution)  # the run's resolution verdict is recorded
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["jax"] and prov["activesolid_jax"]
    assert json.loads((out / "config.json").read_text())["drive"]["rate"] == 0.3
    # never overwrite without --force
    assert cli.main(["run", _write(tmp_path, TINY_RUN), "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    # `activesolid plot` re-plots a torus run, from the folder and from the netCDF file
    assert cli.main(["plot", str(out), "--out", str(tmp_path / "re")]) == 0
    assert (tmp_path / "re" / "replot.png").exists() and (tmp_path / "re" / "replot_state.png").exists()
    assert cli.main(["plot", str(out / "trajectory.nc"), "--out", str(tmp_path / "re2")]) == 0
    assert cli.main(["plot", str(tmp_path / "missing")]) == 2


CELLS_RUN = """
[grid]
kind = "torus"
n = 8
[model]
gamma_t1 = 0.0
mechanics = true
[drive]
kind = "uniform"
rate = 0.3
[time]
t_end = 0.6
n_saves = 3
[output]
animation = false
[cells]
n_cells = 16
track_length_scale = 50.0
track_time_scale = 60.0
"""


@pytest.mark.slow
def test_run_with_cells_follows_the_continuum_and_writes_their_tracks(tmp_path):
    """``[cells]``: the cells follow the continuum run's g(t); their aspect ratio matches the
    continuum's, and cells.npz and cell_tracks.csv reload to the same centroids (µm, minutes)."""
    from activesolid_jax import cells

    out = tmp_path / "res"
    assert cli.main(["run", _write(tmp_path, CELLS_RUN), "--out", str(out)]) == 0
    for f in ("cells.npz", "cell_tracks.csv", "cells.png"):
        assert (out / f).exists(), f
    full = json.loads((out / "summary.json").read_text())
    s = full["cells"]
    # "done in" is the command's wall time: the continuum stage and the cells stage both inside it
    assert full["seconds"] >= full["continuum_seconds"] + s["seconds"]
    assert s["n_cells"] == 16 and s["stop"] == "t_end" and s["t_reached"] == 0.6
    assert abs(np.log(s["aspect_ratio_continuum"]) - 0.3 * 0.6) < 1e-6
    assert s["aspect_ratio_relative_difference"] < 1e-3, s
    tr = cells.load_trajectory(out / "cells.npz")
    assert tr.tiling.n_cells == 16 and tr.times.tolist() == [0.0, 0.3, 0.6]
    tracks = asj.read_tracks(out / "cell_tracks.csv")
    x = np.asarray(tracks.x).reshape(16, 3)
    np.testing.assert_allclose(x, 50.0 * tr.centroids[:, :, 0].T, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(tracks.t).reshape(16, 3)[0], [0.0, 18.0, 36.0])
    # the cells are force-balanced: a continuum without mechanics is a config error naming the key
    with pytest.raises(ConfigError, match="cells.n_cells.*model.mechanics"):
        load_config(_write(tmp_path, CELLS_RUN.replace("mechanics = true", "mechanics = false")), "run")
    with pytest.raises(ConfigError, match="at least 12"):
        load_config(_write(tmp_path, CELLS_RUN.replace("n_cells = 16", "n_cells = 5")), "run")


CELLS_DISK_RUN = """
[grid]
kind = "disk"
n_r = 8
n_theta = 16
[model]
gamma_t1 = 0.0
mechanics = true
boundary = "free"
[drive]
kind = "convergent_extension"
rate = 0.3
[time]
t_end = 0.6
n_saves = 3
[output]
animation = false
[cells]
n_cells = 60
"""


@pytest.mark.slow
@pytest.mark.parametrize("boundary, bound", [("free", 0.03), ("clamped", 0.01)])
def test_run_with_cells_on_the_disk_follows_the_continuum_rim(tmp_path, boundary, bound):
    """``[cells]`` on the disk: the cells' rim is the run's (free, or clamped on the unit circle);
    the aspect ratio of the cells' rim follows the continuum's outline, and cells.npz reloads as a
    disk run."""
    from activesolid_jax import cells

    out = tmp_path / "res"
    cfg = CELLS_DISK_RUN.replace('boundary = "free"', f'boundary = "{boundary}"')
    assert cli.main(["run", _write(tmp_path, cfg), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())["cells"]
    assert s["stop"] == "t_end" and s["t_reached"] == 0.6
    assert s["aspect_ratio_relative_difference"] < bound, s
    tr = cells.load_trajectory(out / "cells.npz")
    assert tr.bounded and abs(tr.aspect_ratio()[-1] - s["aspect_ratio"]) < 1e-12
    if boundary == "clamped":  # the rim vertices stay on the unit circle
        T = tr.tiling.n_triangles
        np.testing.assert_allclose(np.linalg.norm(tr.vertices[:, T:], axis=-1), 1.0, atol=1e-12)
    else:
        assert s["aspect_ratio_continuum"] > 1.05  # the drive elongates the tissue
        with pytest.raises(ConfigError, match="line_tension_rate"):  # the cells' rim tension is fixed in time
            load_config(_write(tmp_path, cfg.replace("mechanics = true", "mechanics = true\nline_tension_rate = 0.1")),
                        "run")


def test_interrupted_run_leaves_a_loadable_partial_result(tmp_path, monkeypatch):
    import activesolid_jax._dynamics.runs as _dynamics  # the run loop calls its `_segment`

    real, calls = _dynamics._segment, []

    def interrupt_second(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(_dynamics, "_segment", interrupt_second)
    out = tmp_path / "part"
    assert cli.main(["run", _write(tmp_path, TINY_RUN), "--out", str(out)]) == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] and s["t_reached"] == pytest.approx(0.2)
    tr = asj.load_trajectory_netcdf(out / "trajectory.nc")
    assert tr.ts.shape == (2,) and bool(np.all(np.asarray(tr.ok)))
    # --resume continues from the checkpoint to the end (no segment is recomputed)
    monkeypatch.setattr(_dynamics, "_segment", real)
    assert (out / "checkpoint.npz").exists()
    assert cli.main(["run", _write(tmp_path, TINY_RUN), "--out", str(out), "--resume"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert not s["partial"] and s["t_reached"] == pytest.approx(0.6)
    assert asj.load_trajectory_netcdf(out / "trajectory.nc").ts.shape == (4,)


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_design_subcommand_on_a_tiny_config(tmp_path):
    design = """
[grid]
kind = "disk"
n_r = 6
n_theta = 12
[design]
target = "ellipse"
aspect_ratio = 1.5
max_order = 0
n_steps = 2
optimizer = "adam"
learning_rate = 0.05
max_iter = 3
"""
    out = tmp_path / "d"
    assert cli.main(["design", _write(tmp_path, design), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["problem"] == "shape" and s["iterations"] >= 1 and (out / "design.png").exists()
    assert (out / "params.npy").exists() and (out / "design_state.eqx").exists()
    assert cli.main(["plot", str(out), "--out", str(tmp_path / "re")]) == 0 and (tmp_path / "re" / "replot.png").exists()


INFER = """
[grid]
kind = "disk"
n_r = 6
n_theta = 12
[data]
tracks = "tracks.csv"
length_unit = "um"
time_unit = "min"
length_scale = 150.0
time_scale = 60.0
origin_x = 250.0
origin_y = 180.0
[basis]
max_order = 1
[model]
gamma_t1 = 0.0
[fit]
max_iter = 3
"""


def test_infer_bad_data_are_refused_before_anything_is_written(tmp_path, capsys):
    """Bad data or units: a clear error naming the file, row and column (or the key), exit
    status 2, and no output directory."""
    (tmp_path / "tracks.csv").write_text("track_id,t,x,y\n1,0,250,180\n1,5,250,abc\n")
    assert cli.main(["infer", _write(tmp_path, INFER), "--out", str(tmp_path / "bad")]) == 2
    assert "row 3, column `y`: not a number" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    (tmp_path / "tracks.csv").write_text("track_id,t,x,y\n1,0,250,180\n1,5,250,181\n2,0,900,180\n2,5,901,180\n")
    assert cli.main(["infer", _write(tmp_path, INFER), "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "tracks.csv: 2 of 4 observations fail screening: row 4 (track 2, t = 0): the track starts" in err
    assert "outside the tissue disk" in err and "--drop-outliers" in err
    assert cli.main(["infer", _write(tmp_path, INFER.replace('length_unit = "um"', 'length_unit = "parsec"')),
                     "--out", str(tmp_path / "bad2")]) == 2
    assert "`length_unit` = 'parsec' is not a known unit" in capsys.readouterr().err
    assert cli.main(["infer", _write(tmp_path, INFER.replace('tracks = "tracks.csv"', 'tracks = "none.csv"')),
                     "--out", str(tmp_path / "bad3")]) == 2
    assert "none.csv: no such file" in capsys.readouterr().err


def _circle_outline(path, n=48):
    th = 2 * np.pi * np.arange(n) / n
    rows = [f"5.0,{250 + 150 * float(np.cos(t))!r},{180 + 150 * float(np.sin(t))!r}" for t in th]
    path.write_text("t,x,y\n" + "\n".join(rows) + "\n")


def test_infer_outline_checks(tmp_path, capsys):
    """With `data.outline`: tracks starting outside it are refused before anything is written;
    an outline on a torus, a self-intersecting one, are config or data errors."""
    _circle_outline(tmp_path / "outline.csv")
    cfg = INFER.replace('tracks = "tracks.csv"', 'tracks = "tracks.csv"\noutline = "outline.csv"')
    (tmp_path / "tracks.csv").write_text("track_id,t,x,y\n1,5,250,180\n1,10,250,181\n2,5,405,230\n2,10,406,230\n")
    assert cli.main(["infer", _write(tmp_path, cfg), "--out", str(tmp_path / "bad")]) == 2
    assert "row 4 (track 2, t = 5): 13.2 um outside the tissue outline at t = 5" in capsys.readouterr().err
    (tmp_path / "outline.csv").write_text("t,x,y\n5,0,0\n5,300,300\n5,300,0\n5,0,300\n")
    assert cli.main(["infer", _write(tmp_path, cfg), "--out", str(tmp_path / "bad")]) == 2
    assert "intersects itself" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    with pytest.raises(ConfigError, match="`data.outline` needs a domain with one rim, the outline \\(`grid.kind` = 'disk'\\); a torus has no outline"):
        load_config(_write(tmp_path, PIV_INFER.replace('piv = "piv.npz"', 'piv = "piv.npz"\noutline = "o.csv"')),
                    "infer")


@pytest.mark.slow
def test_infer_from_the_outline_of_the_example(tmp_path):
    """The example tracks with their first outline (a circle of 150 µm): the initial shape
    from the Riemann map, its misfit reported in µm."""
    import shutil

    shutil.copy(os.path.join(example_dir(), "tracks_disk_example.csv"), tmp_path / "tracks.csv")
    _circle_outline(tmp_path / "outline.csv", n=200)
    cfg = INFER.replace('tracks = "tracks.csv"', 'tracks = "tracks.csv"\noutline = "outline.csv"')
    out = tmp_path / "inf"
    assert cli.main(["infer", _write(tmp_path, cfg), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["outline_misfit_max_um"] < 0.5 and np.allclose(s["centre_um"], [250.0, 180.0], atol=0.01)


@pytest.mark.slow
def test_infer_subcommand_on_the_example_tracks(tmp_path, capsys):
    """``activesolid infer`` on the shipped example tracks (a tiny grid and few iterations):
    the data's units in and out, a complete result."""
    import shutil

    import xarray as xr

    shutil.copy(os.path.join(example_dir(), "tracks_disk_example.csv"), tmp_path / "tracks.csv")
    cfg = INFER
    out = tmp_path / "inf"
    assert cli.main(["infer", _write(tmp_path, cfg), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["tracks"] == 80 and s["frames"] == 12 and s["iterations"] >= 1 and "rms_residual_um" in s
    ds = xr.open_dataset(out / "inference.nc")
    assert ds["m"].attrs["units"] == "1/min" and ds["t"].attrs["units"] == "min"
    assert ds["m"].shape == (12, 6, 12, 2, 2) and ds["observed_x"].shape == (80, 12)
    assert float(ds["t"][0]) == 5.0  # times written back in the data's clock
    assert np.isfinite(ds["m_std"].values).all() and (out / "inference.png").exists()
    ds.close()


PIV_INFER = """
[grid]
kind = "torus"
n = 8
[data]
piv = "piv.npz"
length_unit = "um"
time_unit = "min"
length_scale = 30.0
time_scale = 60.0
[basis]
max_order = 1
[fit]
max_iter = 4
"""


def _piv_file(path, disk_outside=False):
    x = y = np.linspace(0.0, 180.0, 6)
    t = np.array([0.0, 30.0, 60.0])
    X, Y = np.meshgrid(x, y)
    u = np.broadcast_to(0.01 * (Y - 90.0), (3, 6, 6)).copy()  # µm/min, a shear flow
    np.savez(path, x=x - (600.0 if disk_outside else 0.0), y=y, t=t, u=u, v=0 * u)


def test_infer_piv_config_checks_and_bad_piv_data(tmp_path, capsys):
    """`data.tracks` xor `data.piv`; bad PIV arrays, and PIV with no vector inside the disk, are
    refused before anything is written."""
    with pytest.raises(ConfigError, match="exactly one of `data.tracks` and `data.piv`"):
        load_config(_write(tmp_path, PIV_INFER.replace('piv = "piv.npz"', 'piv = "piv.npz"\ntracks = "t.csv"')),
                    "infer")
    np.savez(tmp_path / "piv.npz", x=np.arange(3.0), y=np.arange(2.0), t=np.array([0.0, 1.0]),
             u=np.zeros((2, 2, 3)), v=np.zeros((2, 3, 2)))
    assert cli.main(["infer", _write(tmp_path, PIV_INFER), "--out", str(tmp_path / "bad")]) == 2
    assert "`v` must have shape (nt, ny, nx) = (2, 2, 3)" in capsys.readouterr().err
    _piv_file(tmp_path / "piv.npz", disk_outside=True)
    disk = PIV_INFER.replace('kind = "torus"\nn = 8', 'kind = "disk"\nn_r = 6\nn_theta = 12')
    assert cli.main(["infer", _write(tmp_path, disk), "--out", str(tmp_path / "bad")]) == 2
    assert "every valid PIV vector lies outside the tissue" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_infer_subcommand_on_a_piv_field(tmp_path):
    """``activesolid infer`` on a PIV file (torus window, µm and minutes): velocities in the
    data's units in and out, a complete result."""
    import xarray as xr

    _piv_file(tmp_path / "piv.npz")
    out = tmp_path / "inf"
    assert cli.main(["infer", _write(tmp_path, PIV_INFER), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["piv_vectors"] == 108 and s["frames"] == 3 and "rms_residual_um/min" in s
    with xr.open_dataset(out / "inference.nc") as ds:
        assert ds["observed_u"].attrs["units"] == "um/min" and ds["observed_u"].shape == (3, 36)
        np.testing.assert_allclose(ds["observed_u"].values[1], 0.01 * (np.meshgrid(
            np.linspace(0, 180, 6), np.linspace(0, 180, 6))[1].ravel() - 90.0))
        assert np.isfinite(ds["m_std"].values).all() and ds["m"].attrs["units"] == "1/min"
    assert (out / "inference.png").exists()


@pytest.mark.slow  # ~1 min: two PIV fits and a damaged file, then a rerun
def test_batch_inference_over_piv_files(tmp_path):
    """``activesolid infer CONFIG --datasets`` with a `data.piv` config: each PIV file is fitted
    in its own folder, in velocity units; a damaged one is listed as failed; a rerun skips the
    finished fits."""
    import csv

    _piv_file(tmp_path / "flow_a.npz")
    with np.load(tmp_path / "flow_a.npz") as f:
        np.savez(tmp_path / "flow_b.npz", **{k: (2 * f[k] if k == "u" else f[k]) for k in f.files})  # twice the shear
    np.savez(tmp_path / "flow_c.npz", x=np.arange(3.0), y=np.arange(2.0), t=np.array([0.0, 1.0]),
             u=np.zeros((2, 2, 3)), v=np.zeros((2, 3, 2)))  # v of the wrong shape
    out = tmp_path / "fits"
    args = ["infer", _write(tmp_path, PIV_INFER), "--datasets", str(tmp_path / "flow_*.npz"), "--out", str(out)]
    assert cli.main(args) == 1  # one dataset failed, the others were fitted
    rows = {r["dataset"].rsplit(os.sep, 1)[-1]: r for r in csv.DictReader(open(out / "index.csv"))}
    assert [rows[k]["status"] for k in sorted(rows)] == ["ok", "ok", "failed"]
    assert "`v` must have shape (nt, ny, nx) = (2, 2, 3)" in rows["flow_c.npz"]["error"]
    for k in ("flow_a", "flow_b"):
        s = json.loads((out / k / "summary.json").read_text())
        assert s["piv_vectors"] == 108 and s["frames"] == 3
        assert rows[k + ".npz"]["unit"] == "um/min"
        assert float(rows[k + ".npz"]["noise"]) == pytest.approx(s["noise_um/min"], rel=1e-12)
        assert np.isfinite(s["rms_residual_um/min"])
        import xarray as xr

        with xr.open_dataset(out / k / "inference.nc") as ds:
            obs = ds["observed_u"].values
        np.testing.assert_allclose(obs[1], (1 if k == "flow_a" else 2) * 0.01 * (np.meshgrid(
            np.linspace(0, 180, 6), np.linspace(0, 180, 6))[1].ravel() - 90.0))  # each fit read its own file
    stamp = (out / "flow_a" / "summary.json").stat().st_mtime
    assert cli.main(args) == 1
    assert (out / "flow_a" / "summary.json").stat().st_mtime == stamp


def test_sweep_subcommand_on_a_tiny_config(tmp_path):
    sweep = """
[grid]
kind = "torus"
n = 8
[drive]
kind = "uniform"
[time]
t_end = 0.5
[sweep]
gamma_t1 = [0.0, 1.0]
rate = [0.2, 0.4]
"""
    out = tmp_path / "s"
    assert cli.main(["sweep", _write(tmp_path, sweep, "s.toml"), "--out", str(out)]) == 0
    import xarray as xr

    with xr.open_dataset(out / "sweep.nc") as ds:
        np.testing.assert_allclose(np.log(ds["aspect_ratio"].values), 0.5 * np.array([[0.2, 0.4]] * 2), atol=1e-6)
    assert (out / "phase_diagram.png").exists()
    assert cli.main(["plot", str(out), "--out", str(tmp_path / "re")]) == 0 and (tmp_path / "re" / "replot.png").exists()


def test_examples_are_shipped_and_valid(capsys):
    names = examples()
    assert {"run_convergent_extension.toml", "design_ellipse.toml", "design_bean.toml", "infer_disk_tracks.toml",
            "design_flow_inference.toml", "sweep_t1_phase.toml"} <= set(names)
    for n in names:
        load_config(os.path.join(example_dir(), n), n.split("_")[0])
    assert cli.main(["examples"]) == 0
    assert "run_convergent_extension.toml" in capsys.readouterr().out
    assert cli.main(["run"]) == 2
    assert "examples" in capsys.readouterr().err


@pytest.mark.parametrize("text, match", [
    ("[grid]\nkind = 'disk'\nnr = 8\n", "unknown key `grid.nr`"),
    ("[grids]\nkind = 'disk'\n", r"unknown table `\[grids\]`"),
    ("[grid]\nn_r = 'eight'\n", "`grid.n_r` must be an integer"),
    ("[grid]\nn_r = 2\n", "`grid.n_r` = 2 is out of range"),
    ("[grid]\nkind = 'sphere'\n", "`grid.kind` must be one of"),
    ("[model]\nbulk_modulus = 0.4\n", "`model.bulk_modulus` = 0.4 is unstable"),
    ("[model]\nmechanics = 1\n", "`model.mechanics` must be true or false"),
    ("[grid]\nn_theta = 31\n", "`grid`: DiskGrid: `n_theta` must be an even integer"),
    ("[grid]\nkind = 'torus'\nn = 7\n", "`grid`: PeriodicGrid: `n` must be an even integer"),
    ("[grid]\nkind = 'torus'\nn_r = 8\n", r"`grid.n_r` does not apply to `grid.kind` = 'torus' \(it is a key of 'disk'\)"),
    ("[grid]\nkind = 'torus'\n[model]\nboundary = 'clamped'\n", "`model.boundary` does not apply to `grid.kind` = 'torus'"),
    ("[time]\nt_end = -1.0\n", "`time.t_end` = -1.0 is out of range"),
    ("[grid\n", "not valid TOML"),
    ("[metrics]\ng0 = 'anisotropic'\nanisotropy = 1.5\n", "`metrics.anisotropy` = 1.5 is out of range"),
    ("[precision]\ndevice = 'tpu'\n", "`precision.device` must be one of"),
    ("[model]\nline_tension = -0.1\n", "`model.line_tension` = -0.1 is out of range"),
    ("[grid]\nkind = 'torus'\n[model]\nline_tension = 0.1\n", "`model.line_tension` does not apply to `grid.kind` = 'torus'"),
    ("[model]\nline_tension = 0.1\n", r"rim cable\) need `model.mechanics` = true"),
    ("[model]\nmechanics = true\nboundary = 'clamped'\nline_tension = 0.1\n", "need `model.boundary` = 'free'"),
    ("[model]\nmechanics = true\nline_tension = 0.1\nline_tension_rate = -0.2\n[time]\nt_end = 1.0\n",
     "negative before `time.t_end`"),
    ("[grid]\nkind = 'tube'\n[model]\nrims = 'glued'\n", "`model.rims` must be one of"),
    ("[grid]\nkind = 'tube'\n[model]\nboundary = 'clamped'\n", "`model.boundary` does not apply to `grid.kind` = 'tube'"),
    ("[grid]\nkind = 'disk'\n[model]\nrims = 'clamped'\n", r"`model.rims` does not apply to `grid.kind` = 'disk' \(it is a key of 'tube'\)"),
    ("[grid]\nkind = 'tube'\nn_s = 3\n", "`grid.n_s` = 3 is out of range"),
    ("[grid]\nkind = 'tube'\n[model]\nmechanics = true\n[cells]\nn_cells = 100\n", "periodic and disk tilings only"),
])
def test_bad_configs_name_the_key(tmp_path, capsys, text, match):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=match):
        load_config(path, "run")
    assert cli.main(["run", path, "--out", str(tmp_path / "x")]) == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "x" / "summary.json").exists()


def test_infer_on_a_tube_reads_tracks_and_refuses_piv(tmp_path):
    """The tube in `activesolid infer` (tests/test_tube_inference.py): tracks are read; PIV of a
    pull-back is refused by name."""
    head = "[grid]\nkind = 'tube'\n[data]\nlength_unit = 'um'\ntime_unit = 'min'\nlength_scale = 50.0\ntime_scale = 60.0\n"
    cfg = load_config(_write(tmp_path, head + "tracks = 'x.csv'\ncircumference = 310.0\n"), "infer")
    assert cfg["data"]["circumference"] == 310.0
    with pytest.raises(ConfigError, match="`data.piv` on a tube"):
        load_config(_write(tmp_path, head + "piv = 'x.npz'\n"), "infer")


def test_design_config_cross_checks(tmp_path):
    with pytest.raises(ConfigError, match="flow_inference"):
        load_config(_write(tmp_path, "[design]\nproblem = 'flow_inference'\n"), "design")
    with pytest.raises(ConfigError, match="convergent_extension"):
        load_config(_write(tmp_path, "[grid]\nkind = 'torus'\n[drive]\nkind = 'convergent_extension'\n"), "run")
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml", "run")


def test_line_tension_keys_build_a_rim_cable(tmp_path):
    """`model.line_tension` (and `_rate`): the run's model carries Free(line_tension=Γ0 + Γ̇ t)."""
    grid = asj.DiskGrid(8, 16)
    cfg = load_config(_write(tmp_path, "[model]\nmechanics = true\nline_tension = 0.1\n"), "run")
    assert float(cli._make_model(cfg, grid).options.boundary.line_tension) == 0.1
    cfg = load_config(_write(tmp_path, "[model]\nmechanics = true\nline_tension = 0.1\nline_tension_rate = 0.2\n"),
                      "run")
    bc = cli._make_model(cfg, grid).options.boundary
    assert isinstance(bc(0.5), asj.Free) and abs(float(bc(0.5).line_tension) - 0.2) < 1e-15
    assert bc == cli._make_model(cfg, grid).options.boundary  # hashable and equal: one compile per config


def test_bending_keys_build_a_bending_cable(tmp_path):
    """`model.bending` (and `_rate`): Free(bending=K0 + K̇ t); a negative stiffness, or one that
    a rate drives negative before t_end, is refused naming the key."""
    grid = asj.DiskGrid(8, 16)
    cfg = load_config(_write(tmp_path, "[model]\nmechanics = true\nbending = 0.01\n"), "run")
    assert float(cli._make_model(cfg, grid).options.boundary.bending) == 0.01
    cfg = load_config(_write(tmp_path, "[model]\nmechanics = true\nline_tension = 0.1\nbending = 0.01\n"
                                       "bending_rate = 0.02\n"), "run")
    bc = cli._make_model(cfg, grid).options.boundary
    assert abs(float(bc(0.5).bending) - 0.02) < 1e-15 and float(bc(0.5).line_tension) == 0.1
    with pytest.raises(ConfigError, match="bending"):
        load_config(_write(tmp_path, "[model]\nmechanics = true\nbending = -0.01\n"), "run")
    with pytest.raises((ConfigError, ValueError), match="bending_rate"):
        cfg = load_config(_write(tmp_path, "[model]\nmechanics = true\nbending = 0.01\nbending_rate = -1.0\n"
                                           "[time]\nt_end = 1.0\n"), "run")
        cli._make_model(cfg, grid)


def test_a_shape_design_with_mechanics_designs_the_force_balanced_shape(tmp_path):
    """`model.mechanics = true` in a shape design: the rim from the model's cable keys and its
    material; without it the stress-free reference (rim None)."""
    from activesolid_jax.cli._design import _shape_problem

    grid = asj.DiskGrid(8, 16)
    base = "[grid]\nkind = 'disk'\nn_r = 8\nn_theta = 16\n[design]\nproblem = 'shape'\ntarget = 'bean'\n"
    prob = _shape_problem(load_config(_write(tmp_path, base), "design"), grid)
    assert prob.rim is None and prob.material is None
    cfg = load_config(_write(tmp_path, base + "[model]\nmechanics = true\nbending = 0.01\nbulk_modulus = 3.0\n"),
                      "design")
    prob = _shape_problem(cfg, grid)
    assert isinstance(prob.rim, asj.Free) and float(prob.rim.bending) == 0.01
    assert float(prob.material.bulk_modulus) == 3.0


@pytest.mark.slow
def test_the_germband_tube_config_runs(tmp_path):
    """The shipped germband-on-a-tube config: a band around the circumference lengthens the
    tube (its modulus, length over circumference, grows from 1), with T1s and free rims."""
    out = tmp_path / "gb"
    assert cli.main(["run", os.path.join(example_dir(), "run_germband_tube.toml"), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "trajectory.nc").exists() and (out / "state.png").exists()
    assert asj.load_trajectory(out / "trajectory.npz").grid == asj.tube.TubeGrid(10, 20)
    assert 1.05 < summary["aspect_ratio"] < 1.5, summary
