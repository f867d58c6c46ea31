"""Inference in the field: real exports (TrackMate CSV with its units row, TrackMate XML, the
Cell Tracking Challenge format), screening of every observation, the Levenberg–Marquardt
solver (robust loss, resume, interrupt, failed trial points), and the ``infer`` front door on
damaged copies of the shipped example (jumped points, seconds, bad ``--out``)."""

import json
import os
import shutil
import time

import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax import cli
from activesolid_jax._results.config import example_dir
from activesolid_jax._inference.lsq import LMState, levenberg_marquardt

TM_HEADER = ("LABEL,ID,TRACK_ID,QUALITY,POSITION_X,POSITION_Y,POSITION_Z,POSITION_T,FRAME\n"
             "Label,Spot ID,Track ID,Quality,X,Y,Z,T,Frame\nLabel,Spot ID,Track ID,Quality,X,Y,Z,T,Frame\n"
             ",,,(quality),(micron),(micron),(micron),({tu}),\n")


def _trackmate_csv(path, tracks, tu="sec", factor=60.0, orphan=True):
    """`tracks` (data in µm and minutes) as a TrackMate spot table with times in `tu`."""
    lines = [TM_HEADER.format(tu=tu)]
    sid = 0
    for i, t, x, y in zip(tracks.track_id, tracks.t, tracks.x, tracks.y):
        lines.append(f"ID{sid},{sid},{i},1.0,{float(x)!r},{float(y)!r},0.0,{float(t) * factor!r},{sid}\n")
        sid += 1
    if orphan:  # a spot of no track, as real exports have
        lines.append(f"ID{sid},{sid},,1.0,10.0,10.0,0.0,0.0,0\n")
    path.write_text("".join(lines))
    return path


def test_trackmate_units_row_and_spots_without_a_track(tmp_path):
    src = asj.read_tracks(os.path.join(example_dir(), "tracks_disk_example.csv"))
    tm = asj.read_tracks(_trackmate_csv(tmp_path / "s.csv", src))
    assert tm.time_unit == "sec" and tm.length_unit == "micron" and tm.skipped == 1
    assert np.allclose(tm.t / 60.0, src.t) and np.array_equal(tm.track_id, src.track_id)
    assert list(tm.rows[:2]) == [5, 6]  # after TrackMate's four header rows


def _trackmate_xml(path, tracks, branched=False):
    """A TrackMate XML export of `tracks` (the format's own structure: AllSpots by frame,
    AllTracks of edges, FilteredTracks), plus a spot of no track and a filtered-out track."""
    frames = np.unique(tracks.t)
    spots, edges, sid = [], {}, 0
    last = {}
    for i, t, x, y in sorted(zip(tracks.track_id, tracks.t, tracks.x, tracks.y), key=lambda r: (r[0], r[1])):
        k = int(np.searchsorted(frames, t))
        spots.append((k, sid, t, x, y))
        if i in last:
            edges.setdefault(i, []).append((last[i], sid))
        last[i] = sid
        sid += 1
    spots.append((0, sid, frames[0], 1.0, 1.0))  # no track
    by_frame = {}
    for k, s, t, x, y in spots:
        by_frame.setdefault(k, []).append(
            f'<Spot ID="{s}" name="ID{s}" QUALITY="1.0" POSITION_T="{float(t)!r}" POSITION_X="{float(x)!r}" '
            f'POSITION_Y="{float(y)!r}" POSITION_Z="0.0" FRAME="{k}" RADIUS="2.0" VISIBILITY="1" />')
    xml = ['<?xml version="1.0" encoding="UTF-8"?>\n<TrackMate version="7.11.1">',
           '<Model spatialunits="micron" timeunits="min"><FeatureDeclarations /><AllSpots nspots="%d">' % len(spots)]
    for k in sorted(by_frame):
        xml.append(f'<SpotsInFrame frame="{k}">' + "".join(by_frame[k]) + "</SpotsInFrame>")
    xml.append("</AllSpots><AllTracks>")
    for i, es in edges.items():
        xml.append(f'<Track name="Track_{i}" TRACK_ID="{i}" NUMBER_SPOTS="{len(es) + 1}">' + "".join(
            f'<Edge SPOT_SOURCE_ID="{a}" SPOT_TARGET_ID="{b}" />' for a, b in es) + "</Track>")
    xml.append("</AllTracks><FilteredTracks>" + "".join(f'<TrackID TRACK_ID="{i}" />' for i in list(edges)[:-1])
               + "</FilteredTracks></Model><Settings /></TrackMate>")
    path.write_text("\n".join(xml))
    return path, list(edges)[-1]


def test_trackmate_xml_reader(tmp_path):
    src = asj.read_tracks(os.path.join(example_dir(), "tracks_disk_example.csv"))
    path, filtered_out = _trackmate_xml(tmp_path / "t.xml", src)
    tr = asj.read_tracks(path)
    keep = src.track_id != filtered_out
    assert tr.length_unit == "micron" and tr.time_unit == "min"
    assert tr.skipped == 1 + int((~keep).sum())  # the orphan spot and the filtered-out track's spots
    ids, frames, pos, mask = tr.as_grid()
    ids0, frames0, pos0, mask0 = src.subset(keep).as_grid()
    assert np.array_equal(ids, ids0) and np.allclose(frames, frames0) and np.array_equal(mask, mask0)
    assert np.allclose(pos, pos0)
    (tmp_path / "bad.xml").write_text("<TrackMate><Model>")
    with pytest.raises(asj.DataError, match="bad.xml: not valid XML"):
        asj.read_tracks(tmp_path / "bad.xml")


def test_cell_tracking_challenge_reader(tmp_path):
    """A CTC result: res_track.txt and 16-bit label images; positions are label centroids."""
    from PIL import Image

    rng = np.random.default_rng(1)
    truth = {}
    for k in range(3):
        lab = np.zeros((40, 50), np.uint16)
        for L, (cx, cy) in ((1, (10 + 2 * k, 12)), (2, (30, 20 + k)), (3, (40, 30))):
            if L == 3 and k == 0:
                continue  # track 3 begins at frame 1
            lab[cy - 2:cy + 3, cx - 2:cx + 3] = L
            truth[(L, k)] = (cx, cy)
        Image.fromarray(lab).save(tmp_path / f"mask{k:03d}.tif")
    (tmp_path / "res_track.txt").write_text("1 0 2 0\n2 0 2 0\n3 1 2 1\n")
    tr = asj.read_tracks(tmp_path)
    assert tr.length_unit == "pixel" and tr.time_unit == "frame"
    for L, t, x, y in zip(tr.track_id, tr.t, tr.x, tr.y):
        assert (x, y) == truth[(int(L), int(t))]
    assert len(tr.t) == len(truth)
    (tmp_path / "res_track.txt").write_text("1 0 2 0\n2 0 3 0\n")
    with pytest.raises(asj.DataError, match="frame 3"):
        asj.read_tracks(tmp_path / "res_track.txt")
    del rng


# ---------------------------------------------------------------- screening
def _example_tracks():
    return asj.read_tracks(os.path.join(example_dir(), "tracks_disk_example.csv"))


def test_screening_names_a_jumped_point_and_an_outlier_outside_the_outline():
    tr = _example_tracks()
    x = np.asarray(tr.x).copy()
    order = np.flatnonzero(tr.track_id == 7)
    mid = order[len(order) // 2]
    x[mid] = 5000.0  # a jump mid-track
    bad = asj.Tracks(tr.track_id, tr.t, x, tr.y, source="t.csv", rows=tr.rows)
    outline = asj.read_outline(os.path.join(example_dir(), "outline_disk_example.csv"))
    rep = asj.screen_tracks(bad, max_speed=2.5, length_unit="um", time_unit="min", outline=outline, margin=7.5)
    assert [o.index for o in rep.offences] == [mid]
    assert f"row {tr.rows[mid]} (track 7" in rep.message() and "jump of" in rep.message()
    assert asj.screen_tracks(tr, max_speed=2.5, outline=outline, margin=7.5).ok  # the clean data pass
    # a point jumping to another place inside the tissue for one frame: the speed test
    x2 = np.asarray(tr.x).copy()
    x2[mid] += 60.0
    rep2 = asj.screen_tracks(asj.Tracks(tr.track_id, tr.t, x2, tr.y, rows=tr.rows), max_speed=2.5,
                             outline=outline, margin=7.5)
    assert [o.index for o in rep2.offences] == [mid]
    # dropping keeps every other observation
    kept = bad.subset(rep.keep(rep.checked))
    assert kept.t.size == tr.t.size - 1 and 7 in kept.track_id


def test_screening_jump_at_the_first_or_last_point():
    t = np.array([0.0, 1.0, 2.0, 3.0] * 2)
    tid = np.repeat([1, 2], 4)
    x = np.array([50.0, 0.1, 0.2, 0.3, 0.0, 0.1, 0.2, 40.0])
    rep = asj.screen_tracks(asj.Tracks(tid, t, x, 0 * x), max_speed=1.0)
    assert sorted(o.index for o in rep.offences) == [0, 7]


# ---------------------------------------------------------------- the solver
def _exp_fit_problem(outlier=False):
    t = np.linspace(0.0, 2.0, 30)
    y = 2.0 * np.exp(-1.3 * t) + 0.3
    if outlier:
        y = y.copy()
        y[10] += 5.0

    def rj(c):
        a, k, b = c
        e = np.exp(-k * t)
        r = a * e + b - y
        J = np.stack([e, -a * t * e, np.ones_like(t)], axis=1)
        return np.concatenate([r, 0 * r]), np.concatenate([J, 0 * J])  # complex-like layout: imaginary parts 0

    return rj


def test_levenberg_marquardt_converges_resumes_and_survives_failed_trials(tmp_path):
    rj = _exp_fit_problem()
    res = levenberg_marquardt(rj, [1.0, 0.5, 0.0], ftol=1e-14, xtol=1e-14)
    assert res.converged and np.allclose(res.params, [2.0, 1.3, 0.3], atol=1e-8)
    # three iterations, then resume from the checkpoint: the same result
    ck = str(tmp_path / "ck.npz")
    part = levenberg_marquardt(rj, [1.0, 0.5, 0.0], max_iter=3, checkpoint=ck)
    state, _ = LMState.load(ck)
    assert np.allclose(state.params, part.params)
    rest = levenberg_marquardt(rj, [0.0, 0.0, 0.0], state=state, ftol=1e-14, xtol=1e-14)
    assert np.allclose(rest.params, res.params, atol=1e-10)
    # a model that fails (NaN) for large k: those trial points are rejected, not fatal

    def fragile(c):
        r, J = rj(c)
        return (r * np.nan, J) if c[1] > 1.6 else (r, J)

    res_f = levenberg_marquardt(fragile, [1.0, 0.5, 0.0], ftol=1e-14, xtol=1e-14)
    assert np.allclose(res_f.params, [2.0, 1.3, 0.3], atol=1e-6)
    with pytest.raises(asj.FitError, match="not finite at the starting point"):
        levenberg_marquardt(fragile, [1.0, 2.0, 0.0])


def test_levenberg_marquardt_converges_where_the_loss_is_flat_to_its_noise():
    """A loss with a kink 1e-8 from the smooth minimum that the Jacobian does not see (as an
    adaptive ODE solve's step changes make one): every step from the kink is refused, the
    gradient stays far above 1e-6 Φ, but the undamped Gauss-Newton step predicts a relative
    decrease below ftol: converged, with that reason."""
    t = np.linspace(0.0, 2.0, 30)
    s = 1e4
    y = 2.0 * np.exp(-1.3 * t) + 0.3 + 0.01 * np.sin(7.0 * t)  # phi_min ~ 1e5 at this weight

    def smooth(c):
        a, k, b = c
        e = np.exp(-k * t)
        return s * (a * e + b - y), s * np.stack([e, -a * t * e, np.ones_like(t)], axis=1)

    best = levenberg_marquardt(smooth, [1.0, 0.5, 0.0], ftol=1e-14).params
    kink_at = best + 1e-8

    def rj(c):
        r, J = smooth(c)
        kink = np.sqrt(1e4 * np.sum(np.abs(c - kink_at)))  # adds 5e3 |c - c*|₁ to the loss, invisible to J
        return np.concatenate([r, [kink]]), np.concatenate([J, np.zeros((1, 3))])

    res = levenberg_marquardt(rj, kink_at, max_iter=200)
    assert res.converged and "flat to its evaluation noise" in res.reason, res.reason
    assert np.allclose(res.params, best, atol=1e-7)


def test_levenberg_marquardt_interrupt_and_huber():
    rj = _exp_fit_problem(outlier=True)
    calls = []

    def interrupting(c):
        calls.append(1)
        if len(calls) == 4:
            raise KeyboardInterrupt
        return rj(c)

    cut = levenberg_marquardt(interrupting, [1.0, 0.5, 0.0])
    assert cut.interrupted and "interrupted" in cut.reason and np.all(np.isfinite(cut.params))
    ls = levenberg_marquardt(rj, [1.0, 0.5, 0.0], ftol=1e-14)
    hub = levenberg_marquardt(rj, [1.0, 0.5, 0.0], robust=0.05, ftol=1e-14, max_iter=200)
    err_ls = np.abs(ls.params - [2.0, 1.3, 0.3]).max()
    err_hub = np.abs(hub.params - [2.0, 1.3, 0.3]).max()
    assert err_hub < 0.05 * err_ls  # the outlier weighs linearly under Huber's loss


# ---------------------------------------------------------------- the front door
INFER_EXAMPLE = """
[grid]
kind = "disk"
n_r = 10
n_theta = 20
[data]
tracks = "{tracks}"
outline = "outline.csv"
length_unit = "um"
time_unit = "{tu}"
length_scale = 150.0
time_scale = {ts}
origin_x = 250.0
origin_y = 180.0
[basis]
max_order = 2
[model]
gamma_t1 = 1.0
mechanics = true
[fit]
max_iter = 100
{extra}
"""


def _example_copy(tmp_path, tracks="tracks.csv", tu="min", ts=60.0, extra=""):
    shutil.copy(os.path.join(example_dir(), "outline_disk_example.csv"), tmp_path / "outline.csv")
    if not (tmp_path / "tracks.csv").exists():
        shutil.copy(os.path.join(example_dir(), "tracks_disk_example.csv"), tmp_path / "tracks.csv")
    p = tmp_path / "c.toml"
    p.write_text(INFER_EXAMPLE.format(tracks=tracks, tu=tu, ts=ts, extra=extra))
    return str(p)


def _jump(tmp_path, value):
    lines = (tmp_path / "tracks.csv").read_text().splitlines()
    rows = [i for i, ln in enumerate(lines) if ln.startswith("7,")]
    i = rows[len(rows) // 2]
    parts = lines[i].split(",")
    parts[2] = value
    lines[i] = ",".join(parts)
    (tmp_path / "tracks.csv").write_text("\n".join(lines) + "\n")
    return i + 1  # the file's row number


def test_damaged_inputs_stop_fast_with_file_row_and_track(tmp_path, capsys):
    cfg = _example_copy(tmp_path)
    row = _jump(tmp_path, "5000.0")
    t0 = time.perf_counter()
    assert cli.main(["infer", cfg, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert time.perf_counter() - t0 < 30
    assert err.startswith("error: ") and "tracks.csv" in err and f"row {row} (track 7" in err and "jump of" in err
    assert not (tmp_path / "o").exists()
    _jump(tmp_path, "1e300")
    assert cli.main(["infer", cfg, "--out", str(tmp_path / "o")]) == 2
    assert f"row {row} (track 7), column `x`: 1e+300 is not a plausible" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_trackmate_seconds_against_a_config_in_minutes(tmp_path, capsys):
    src = _example_tracks()
    _trackmate_csv(tmp_path / "spots.csv", src)
    cfg = _example_copy(tmp_path, tracks="spots.csv")
    assert cli.main(["infer", cfg, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "the file's times are in 'sec' but `data.time_unit` = 'min'" in err
    assert "`data.time_scale` = 3600" in err and not (tmp_path / "o").exists()


def test_bad_out_and_config_by_name(tmp_path, capsys):
    cfg = _example_copy(tmp_path)
    (tmp_path / "afile").write_text("x")
    assert cli.main(["infer", cfg, "--out", str(tmp_path / "afile")]) == 2
    assert "--out" in capsys.readouterr().err
    assert cli.main(["infer", cfg, "--out", str(tmp_path / "afile" / "sub")]) == 2
    assert "cannot create the directory" in capsys.readouterr().err
    assert cli.main(["infer", "no_such_example", "--out", str(tmp_path / "x")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_atomic_files_are_world_readable(tmp_path):
    from activesolid_jax._results.atomic import atomic_path

    with atomic_path(tmp_path / "f.json", ".json") as tmp, open(tmp, "w") as f:
        f.write("{}")
    mask = os.umask(0)
    os.umask(mask)
    assert os.stat(tmp_path / "f.json").st_mode & 0o777 == 0o666 & ~mask


@pytest.mark.slow
def test_drop_outliers_recovers_the_clean_fit_and_seconds_equal_minutes(tmp_path):
    """The shipped example: clean, with one jumped point dropped (`--drop-outliers`), and as
    a TrackMate export in seconds (config in seconds): the same m within 2%."""
    clean_dir = tmp_path / "clean"
    clean_dir.mkdir()
    assert cli.main(["infer", _example_copy(clean_dir), "--out", str(clean_dir / "o")]) == 0
    clean = json.loads((clean_dir / "o" / "summary.json").read_text())
    truth = np.asarray(json.load(open(os.path.join(example_dir(), "tracks_disk_example_truth.json")))["coefficients"])
    c0 = np.asarray(clean["coefficients"])
    assert np.linalg.norm(c0 - truth) / np.linalg.norm(truth) < 0.02
    jumped = tmp_path / "jumped"
    jumped.mkdir()
    cfg = _example_copy(jumped)
    _jump(jumped, "5000.0")
    assert cli.main(["infer", cfg, "--out", str(jumped / "o"), "--drop-outliers"]) == 0
    s = json.loads((jumped / "o" / "summary.json").read_text())
    assert s["screening"]["dropped"] == 1
    c1 = np.asarray(s["coefficients"])
    assert np.linalg.norm(c1 - c0) / np.linalg.norm(c0) < 0.02
    sec = tmp_path / "sec"
    sec.mkdir()
    _trackmate_csv(sec / "spots.csv", _example_tracks())
    assert cli.main(["infer", _example_copy(sec, tracks="spots.csv", tu="s", ts=3600.0),
                     "--out", str(sec / "o")]) == 0
    s2 = json.loads((sec / "o" / "summary.json").read_text())
    # the same data in other units: the same fit, to far below its error bars (the stopping
    # rule ends each fit within 1% of a standard deviation)
    assert np.all(np.abs(np.asarray(s2["coefficients"]) - c0) < 0.05 * np.asarray(clean["coefficient_std"]))
    assert s2["screening"]["spots_without_track"] == 1


@pytest.mark.slow
def test_holdout_prediction_error_within_noise_on_the_example(tmp_path):
    import xarray as xr

    cfg = _example_copy(tmp_path, extra="holdout = 0.2")
    assert cli.main(["infer", cfg, "--out", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    h = s["holdout"]
    assert h["tracks"] == 16 and h["error_over_noise"] < 1.5 and h["error_over_baseline"] < 0.1
    ds = xr.open_dataset(tmp_path / "o" / "inference.nc")
    for dim in ds.dims:
        assert dim in ds.coords, dim  # a coordinate on every dimension
    assert int(ds["held_out"].sum()) == 16 and ds.attrs["partial"] == 0
    ds.close()
    assert oct(os.stat(tmp_path / "o" / "summary.json").st_mode & 0o777) in ("0o644", "0o664", "0o666")
    conf = json.loads((tmp_path / "o" / "config.json").read_text())
    assert "n" not in conf["grid"] and "length" not in conf["grid"]
    assert cli.main(["plot", str(tmp_path / "o"), "--out", str(tmp_path / "re")]) == 0
    assert (tmp_path / "re" / "replot.png").exists()


@pytest.mark.slow
def test_ctrl_c_writes_a_partial_result_and_resume_finishes_it(tmp_path):
    """``activesolid infer`` in a subprocess: Ctrl-C at the first iteration stops within a few
    seconds, exits 130 and leaves ``summary.json`` with ``partial: true``; ``--resume`` then
    continues from the checkpoint to a complete result."""
    import signal
    import subprocess
    import sys

    cfg = _example_copy(tmp_path)
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "activesolid_jax.cli", "infer", cfg, "--out", str(out), "--quick"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if "iter   1" in line:
            break
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=120)
    waited = time.perf_counter() - t0
    assert proc.returncode == 130, "".join(lines) + rest
    assert waited < 30, waited
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and (out / "checkpoint.npz").exists()
    import xarray as xr

    with xr.open_dataset(out / "inference.nc") as ds:  # the partial result docs/cli.md promises
        assert int(ds.attrs["partial"]) == 1 and np.all(np.isfinite(ds["m"].values))
    done = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is False and s["converged"] and not (out / "checkpoint.npz").exists()


@pytest.mark.slow
def test_held_back_twin_fits_under_the_watchdog(tmp_path):
    """The case that hung and that came back as zeros: tracks made on a 32×64 disk with T1s
    and force balance (500 off-grid cells out to radius 0.95, 31 irregular frames, 20%
    missing, 1.5 µm noise), fitted on 16×32 by ``activesolid infer`` under the watchdog: it
    completes, and the coefficients agree with the truth within 3 standard deviations."""
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    from make_twin_tracks import make_twin

    cfg = make_twin(tmp_path / "twin")
    with open(cfg, "a") as fh:
        fh.write("watchdog = 400.0\n")
    out = tmp_path / "o"
    assert cli.main(["infer", cfg, "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    truth = np.asarray(json.loads((tmp_path / "twin" / "truth.json").read_text())["coefficients"])
    z = (np.asarray(s["coefficients"]) - truth) / np.asarray(s["coefficient_std"])
    assert s["converged"] and np.all(np.isfinite(z)) and np.max(np.abs(z)) < 3.0, z
    assert 1.2 < s["noise_um"] < 1.8  # the estimated noise: 1.5 µm per coordinate


def test_a_failed_fit_exits_non_zero_and_writes_nothing(tmp_path, capsys, monkeypatch):
    """The command's side of a fit that cannot start (FitError): exit 1, a message naming the
    file and the failing tracks, and no result directory."""
    cfg = _example_copy(tmp_path)

    def failing(self, *a, **k):
        raise asj.FitError("the model is not finite at the starting point of the fit (stage 1 of 2): no label",
                           {"frames": [], "times": [], "tracks": [0, 3]})

    monkeypatch.setattr(asj.TrackInference, "fit", failing)
    assert cli.main(["infer", cfg, "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "tracks.csv" in err and "tracks 1, 4" in err and "nothing written" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_track_outside_the_tissue_is_named_and_dropped_with_the_option():
    """Six cells that stay put and one track at 1.6 radii that no drive of the basis can
    reach without moving them: its label is held on the rim (the fit does not stop at its
    start), it is named as unplaced, and ``unplaced="drop"`` refits without it (then m = 0)."""
    grid = asj.DiskGrid(6, 12)
    basis = asj.ZernikeRate(grid, 0, t_span=(0.0, 1.0))
    rng = np.random.default_rng(0)
    inner = 0.5 * rng.uniform(size=(6, 1)) * np.exp(2j * np.pi * rng.uniform(size=(6, 1)))
    pos = np.concatenate([inner + 1e-3 * rng.standard_normal((6, 3)), np.full((1, 3), 1.6 + 0.3j)])
    data = asj.ObservedTracks.from_arrays([0.0, 0.5, 1.0], pos, np.ones(pos.shape, bool))
    inf = asj.TrackInference(grid, basis, data, noise=1e-3)
    assert list(np.flatnonzero(inf.held_at_rim(basis.zeros()))) == [6]
    res = inf.fit(max_iter=10, max_step=0.5)
    pred, labels, raw = inf.predict_and_residuals(jnp.asarray(res.params))
    assert list(inf.unplaced(labels, raw, 1e-3)) == [6]
    again = inf.fit(max_iter=10, max_step=0.5, unplaced="drop")
    assert list(again.dropped) == [6] and again.history.stages == 2
    assert np.max(np.abs(again.params)) < 0.01  # the six cells alone: no drive


def _piv_truth():
    x, y = np.linspace(0.0, 90.0, 5), np.linspace(0.0, 60.0, 4)
    X, Y = np.meshgrid(x, y)
    u = np.stack([0.01 * (Y - 30.0) * (1 + k) for k in range(3)])
    v = np.stack([0.02 * (X - 45.0) for k in range(3)])
    return x, y, X, Y, u, v


def test_pivlab_mat_and_openpiv_text_readers(tmp_path):
    """PIVlab's MAT export (cell arrays per frame, typevector 0 = masked) and OpenPIV's text
    files (``# x y u v flags mask``, one per frame), as their tools write them."""
    import scipy.io

    x, y, X, Y, u, v = _piv_truth()
    tv = np.ones(u.shape)
    tv[1, 2, 3] = 0  # a masked vector

    def cell(arrs):  # a 1 x n MATLAB cell array
        c = np.empty((1, len(arrs)), dtype=object)
        for k, a in enumerate(arrs):
            c[0, k] = np.asarray(a, float)
        return c

    scipy.io.savemat(tmp_path / "PIVlab.mat", {"x": cell([X] * 3), "y": cell([Y] * 3), "u_original": cell(u),
                                               "v_original": cell(v), "typevector_original": cell(tv),
                                               "u_filtered": cell(u), "v_filtered": cell(v),
                                               "typevector_filtered": cell(tv)})
    piv = asj.read_piv(tmp_path / "PIVlab.mat", frame_interval=5.0)
    assert np.allclose(piv.x, x) and np.allclose(piv.y, y) and np.allclose(piv.t, [0.0, 5.0, 10.0])
    assert np.allclose(piv.u[piv.mask], u[tv == 1]) and not piv.mask[1, 2, 3] and piv.mask.sum() == u.size - 1
    with pytest.raises(asj.DataError, match="frame_interval"):
        asj.read_piv(tmp_path / "PIVlab.mat")
    d = tmp_path / "openpiv"
    d.mkdir()
    for k in range(3):
        flags = np.zeros(X.size)
        if k == 2:
            flags[5] = 1  # an outlier flagged by OpenPIV's validation
        rows = np.stack([X.ravel(), Y.ravel(), u[k].ravel(), v[k].ravel(), flags, np.zeros(X.size)], 1)
        np.savetxt(d / f"frame_{k:04d}.txt", rows, fmt="%8.4f", delimiter="\t", header="x\ty\tu\tv\tflags\tmask")
    op = asj.read_piv(d, frame_interval=2.0)
    assert np.allclose(op.t, [0, 2, 4]) and op.mask.sum() == u.size - 1
    assert np.allclose(op.u[op.mask], u[op.mask], atol=1e-4)
    assert np.allclose(asj.read_piv(str(d / "*.txt"), frame_interval=2.0).v, op.v)


_LONG_COMPILED_CALL = r"""
import os, sys, time
import jax, jax.numpy as jnp
from activesolid_jax.cli._infer_steps import Supervisor

def on_stall(message):
    open(sys.argv[1], "w").write(message)
    return "wrote " + os.path.basename(sys.argv[1])

@jax.jit
def spin(x):  # tens of seconds inside one compiled call, never back in Python
    return jax.lax.fori_loop(0, 2_000_000_000, lambda i, y: jnp.sin(y) + 1e-9 * i, x)

spin.lower(1.0).compile()
with Supervisor(watchdog=0, on_stall=on_stall, grace=2.0) as sup:
    sup.beat("spinning")
    print("ready", flush=True)
    spin(1.0).block_until_ready()
print("returned", flush=True)
"""


def test_ctrl_c_inside_a_long_compiled_call_stops_within_the_grace_period(tmp_path):
    """Ctrl-C while the main thread sits in compiled code (as in a cold compile): the signal
    may land on an XLA thread, and Python would only see it when the call returns; the
    Supervisor's wakeup pipe sees it at once, and after the grace period `on_stall` writes
    what it can and the process exits with 130."""
    import signal
    import subprocess
    import sys

    script, marker = tmp_path / "spin.py", tmp_path / "stalled.txt"
    script.write_text(_LONG_COMPILED_CALL)
    proc = subprocess.Popen([sys.executable, str(script), str(marker)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    waited = time.perf_counter() - t0
    assert proc.returncode == 130, err
    assert waited < 10, waited
    assert "returned" not in out
    assert marker.read_text() == "interrupted while spinning"
    assert "error: interrupted while spinning; wrote stalled.txt" in err


def test_a_stalled_or_interrupted_fit_leaves_a_partial_inference_nc(tmp_path):
    """The watchdog's and the interrupt's writer (the main thread busy in compiled code):
    ``summary.json`` and ``inference.nc`` with ``partial: true`` from the checkpoint; a dataset
    builder that fails leaves the coefficients alone in the file."""
    import xarray as xr

    from activesolid_jax.cli._infer_steps import write_partial_from_checkpoint

    ck = str(tmp_path / "checkpoint.npz")
    levenberg_marquardt(_exp_fit_problem(), [1.0, 0.5, 0.0], max_iter=2, checkpoint=ck)
    msg = write_partial_from_checkpoint(str(tmp_path), ck, "interrupted while fitting",
                                        dataset=lambda flat: xr.Dataset({"m": (("c",), 2.0 * flat)}))
    assert msg.startswith("wrote summary.json, inference.nc (partial: true)")
    state, _ = LMState.load(ck)
    with xr.open_dataset(tmp_path / "inference.nc") as ds:
        assert int(ds.attrs["partial"]) == 1 and np.allclose(ds["m"].values, 2.0 * state.params)
    assert json.loads((tmp_path / "summary.json").read_text())["partial"] is True

    def broken(flat):
        raise RuntimeError("no device")

    write_partial_from_checkpoint(str(tmp_path), ck, "stalled", dataset=broken)
    with xr.open_dataset(tmp_path / "inference.nc") as ds:
        assert np.allclose(ds["coefficients_flat"].values, state.params) and ds.attrs["reason"] == "stalled"


def test_the_supervisor_says_it_is_still_working_during_a_silent_stretch(capsys):
    """A compilation that prints nothing: a heartbeat line every `heartbeat` seconds, naming the
    stage (docs/cli.md: no silent stretch over 10 s)."""
    from activesolid_jax.cli._infer_steps import Supervisor

    err = ""
    with Supervisor(watchdog=0, on_stall=None, heartbeat=1.0) as sup:
        sup.beat("compiling the model (first run only)")
        deadline = time.monotonic() + 20.0  # a loaded CI machine may starve the thread a while
        while err.count("... still working (") < 2 and time.monotonic() < deadline:
            time.sleep(0.5)
            err += capsys.readouterr().err
    assert err.count("... still working (") >= 2 and "s): compiling the model (first run only)" in err
