"""Exports as other software writes them (issue "inference on real movies", item 2): branched
tracks cut into segments (TrackMate CSV and XML, CellProfiler), pixels and frames with
``data.pixel_size`` and ``data.frame_interval`` (or the file's own calibration), files that
declare no units, a generic column mapping, TSI/OpenPIV ``.vec`` folders, a single PIV frame,
and PIV vectors outside the modelled window. The fixtures are small files written here with
the structure of the real formats (header rows, units rows, branching, masks, calibration);
each case reads with the right counts and units or ends in a one-line error naming the config
key, with no output folder left behind."""

import os
import shutil

import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax import cli
from activesolid_jax._results.config import example_dir, validate

TM_HEADER = ("LABEL,ID,TRACK_ID,QUALITY,POSITION_X,POSITION_Y,POSITION_Z,POSITION_T,FRAME\n"
             "Label,Spot ID,Track ID,Quality,X,Y,Z,T,Frame\nLabel,Spot ID,Track ID,Quality,X,Y,Z,T,Frame\n"
             ",,,(quality),({lu}),({lu}),({lu}),({tu}),\n")


def _division(n_before=5, n_after=6, cross=False):
    """One mother track (frames 0..n_before-1) dividing into two daughters (frames n_before..),
    plus a plain track: rows ``(track, frame, x, y, spot)`` and the edges of the lineage. With
    `cross`, the daughters swap sides half-way (nearest-position linking would confuse them;
    the edges do not)."""
    rows, edges, sid = [], [], 0
    last = None
    for k in range(n_before):
        rows.append((0, k, 10.0 + k, 20.0, sid))
        if last is not None:
            edges.append((last, sid))
        last, sid = sid, sid + 1
    mother_end = last
    for side in (-1, 1):
        prev = mother_end
        for k in range(n_before, n_before + n_after):
            off = side * (3.0 - (k - n_before)) if cross else side * (1.0 + 0.5 * (k - n_before))
            rows.append((0, k, 10.0 + k, 20.0 + off, sid))
            edges.append((prev, sid))
            prev, sid = sid, sid + 1
    prev = None
    for k in range(n_before + n_after):
        rows.append((1, k, 50.0, 5.0 + 0.5 * k, sid))
        if prev is not None:
            edges.append((prev, sid))
        prev, sid = sid, sid + 1
    return rows, edges


def _trackmate_csv(path, rows, lu="micron", tu="min", units_row=True):
    head = TM_HEADER.format(lu=lu, tu=tu)
    if not units_row:
        head = head.split("\n")[0] + "\n"
    lines = [head] + [f"ID{s},{s},{i},1.0,{x!r},{y!r},0.0,{float(t)!r},{t}\n" for i, t, x, y, s in rows]
    path.write_text("".join(lines))
    return path


def _trackmate_xml(path, rows, edges, lu="micron", tu="min"):
    xml = [f'<?xml version="1.0"?><TrackMate version="7.11.1"><Model spatialunits="{lu}" timeunits="{tu}">',
           '<AllSpots nspots="%d"><SpotsInFrame frame="0">' % len(rows)]
    xml += [f'<Spot ID="{s}" name="ID{s}" POSITION_X="{x!r}" POSITION_Y="{y!r}" POSITION_Z="0.0" '
            f'POSITION_T="{float(t)!r}" FRAME="{t}" QUALITY="1.0" />' for _, t, x, y, s in rows]
    xml.append("</SpotsInFrame></AllSpots><AllTracks>")
    track_of = {s: i for i, _, _, _, s in rows}
    for i in sorted(set(track_of.values())):
        es = [(a, b) for a, b in edges if track_of[a] == i]
        xml.append(f'<Track name="Track_{i}" TRACK_ID="{i}">'
                   + "".join(f'<Edge SPOT_SOURCE_ID="{a}" SPOT_TARGET_ID="{b}" />' for a, b in es) + "</Track>")
    xml.append("</AllTracks><FilteredTracks>" + "".join(f'<TrackID TRACK_ID="{i}" />' for i in set(track_of.values()))
               + '</FilteredTracks></Model><Settings><ImageData filename="movie.tif" pixelwidth="1.0" '
               'timeinterval="1.0" /></Settings></TrackMate>')
    path.write_text("\n".join(xml))
    return path


def _segments(tr):
    """``{track id: [(frame, y), ...]}`` of a Tracks, sorted by time."""
    out = {}
    for i, t, y in zip(tr.track_id, tr.t, tr.y):
        out.setdefault(int(i), []).append((float(t), float(y)))
    return {k: sorted(v) for k, v in out.items()}


def test_branched_trackmate_csv_is_cut_into_segments(tmp_path):
    rows, _ = _division()
    tr = asj.read_tracks(_trackmate_csv(tmp_path / "spots.csv", rows))
    assert tr.split == 1 and tr.skipped == 0 and tr.length_unit == "micron" and tr.time_unit == "min"
    seg = _segments(tr)
    assert len(seg) == 4  # the mother, two daughters, the plain track
    assert [t for t, _ in seg[0]] == [0, 1, 2, 3, 4]  # the mother keeps the id
    assert seg[1] == sorted((float(k), 5.0 + 0.5 * k) for k in range(11))  # the plain track is untouched
    daughters = [v for k, v in seg.items() if k > 1]
    assert sorted(len(v) for v in daughters) == [6, 6]
    for d in daughters:  # each daughter stays on its side (nearest-position linking)
        assert len({np.sign(y - 20.0) for _, y in d}) == 1
    # every observation is in the fit-ready grid (one label per segment)
    ids, frames, pos, mask = tr.as_grid()
    assert mask.sum() == len(rows)


def test_branched_trackmate_xml_follows_its_edges(tmp_path):
    """Daughters that swap sides: the edges, not proximity, decide which spot is whose."""
    rows, edges = _division(cross=True)
    tr = asj.read_tracks(_trackmate_xml(tmp_path / "t.xml", rows, edges))
    assert tr.split == 1 and tr.skipped == 0
    seg = _segments(tr)
    daughters = [v for k, v in seg.items() if k > 1]
    assert len(daughters) == 2
    for d in daughters:  # off = side * (3 - j): monotone in time for each daughter
        ys = [y for _, y in d]
        assert np.all(np.diff(ys) > 0) or np.all(np.diff(ys) < 0)


def test_cellprofiler_trackobjects_table_with_a_division(tmp_path):
    rows, edges = _division()
    parent = {b: a for a, b in edges}
    obj_of, n_in = {}, {}
    for i, t, x, y, s in rows:
        n_in[t] = n_in.get(t, 0) + 1
        obj_of[s] = (t + 1, n_in[t])  # (ImageNumber from 1, ObjectNumber from 1)
    lines = ["ImageNumber,ObjectNumber,Location_Center_X,Location_Center_Y,TrackObjects_Label_50,"
             "TrackObjects_ParentImageNumber_50,TrackObjects_ParentObjectNumber_50,TrackObjects_Lifetime_50"]
    for i, t, x, y, s in rows:
        pi, po = obj_of[parent[s]] if s in parent else (0, 0)
        img, obj = obj_of[s]
        lines.append(f"{img},{obj},{x},{y},{i + 1},{pi},{po},1")
    lines.append(f"1,{n_in[0] + 1},70.0,70.0,,0,0,")  # an object that was not tracked
    p = tmp_path / "Nuclei.csv"
    p.write_text("\n".join(lines) + "\n")
    tr = asj.read_tracks(p)
    assert tr.length_unit == "pixel" and tr.time_unit == "frame"
    assert tr.split == 1 and tr.skipped == 1 and len(_segments(tr)) == 4
    cal = asj.calibrate(tr, pixel_size=0.5, frame_interval=2.0, length_unit="um", time_unit="min")
    assert cal.length_unit == "um" and cal.time_unit == "min"
    assert np.allclose(cal.x, 0.5 * np.asarray(tr.x)) and np.allclose(cal.t, 2.0 * np.asarray(tr.t))
    with pytest.raises(asj.DataError, match=r"set `data.pixel_size`"):
        asj.calibrate(tr, frame_interval=2.0)
    with pytest.raises(asj.DataError, match=r"set `data.frame_interval`"):
        asj.calibrate(tr, pixel_size=0.5)


def test_generic_csv_through_a_column_mapping(tmp_path):
    p = tmp_path / "export.csv"
    p.write_text("Cell,Frame time,Centre X,Centre Y,Area\n" + "".join(
        f"{i},{k * 2.0},{1.0 + i + 0.1 * k},{3.0 - 0.2 * k},5\n" for i in range(3) for k in range(4)))
    with pytest.raises(asj.DataError, match="missing columns .*map the file's columns with `data.columns`"):
        asj.read_tracks(p)
    tr = asj.read_tracks(p, columns={"track_id": "cell", "t": "Frame time", "x": "Centre X", "y": "Centre Y"})
    assert np.unique(tr.track_id).size == 3 and tr.t.size == 12 and tr.length_unit is None
    with pytest.raises(asj.DataError, match=r"no column 'Xpos' for `data.columns.x`"):
        asj.read_tracks(p, columns={"track_id": "cell", "t": "Frame time", "x": "Xpos", "y": "Centre Y"})
    with pytest.raises(asj.DataError, match=r"unknown key\(s\) 'z'"):
        asj.read_tracks(p, columns={"z": "Area"})


def test_ctc_label_images_with_an_imagej_calibration(tmp_path):
    from PIL import Image, TiffImagePlugin

    lab = np.zeros((16, 16), np.uint16)
    (tmp_path / "res_track.txt").write_text("1 0 2 0\n")
    for k in range(3):
        lab[:] = 0
        lab[4 + k:7 + k, 5:8] = 1
        info = TiffImagePlugin.ImageFileDirectory_v2()
        info[270] = "ImageJ=1.54f\nunit=micron\n"
        info[282] = 4.0  # pixels per micron
        info[283] = 4.0
        Image.fromarray(lab).save(tmp_path / f"mask{k:03d}.tif", tiffinfo=info)
    tr = asj.read_tracks(tmp_path)
    assert tr.length_unit == "pixel" and tr.calibration == (0.25, "um")
    cal = asj.calibrate(tr, frame_interval=5.0, length_unit="um", time_unit="min")
    assert np.allclose(cal.x, 0.25 * 6.0) and np.allclose(cal.y, 0.25 * (5.0 + np.arange(3)))
    assert np.allclose(cal.t, [0.0, 5.0, 10.0])


def test_tsi_vec_folder_and_openpiv_units_header(tmp_path):
    x, y = np.linspace(0.0, 4.0, 5), np.linspace(0.0, 3.0, 4)
    X, Y = np.meshgrid(x, y)
    d = tmp_path / "vec"
    d.mkdir()
    for k in range(3):
        chc = np.ones(X.size)
        chc[3] = 0 if k == 1 else 1  # a rejected vector
        body = "\n".join(f"{a:.4f}, {b:.4f}, {0.1 * b + k:.5f}, {-0.2 * a:.5f}, {c:.0f}"
                         for a, b, c in zip(X.ravel(), Y.ravel(), chc))
        (d / f"exp_{k:05d}.vec").write_text(
            'TITLE="exp" VARIABLES="X mm", "Y mm", "U m/s", "V m/s", "CHC", DATASETAUXDATA Application="PIV"\n'
            f"ZONE I={x.size}, J={y.size}, F=POINT\n{body}\n")
    piv = asj.read_piv(d, frame_interval=0.5)
    assert np.allclose(piv.t, [0.0, 0.5, 1.0]) and piv.mask.sum() == 3 * X.size - 1
    assert np.allclose(piv.u[2], 0.1 * Y + 2, atol=1e-5) and np.allclose(piv.v[0], -0.2 * X, atol=1e-5)
    o = tmp_path / "openpiv"
    o.mkdir()
    for k in range(2):
        rows = np.stack([X.ravel(), Y.ravel(), 0 * X.ravel() + k, 0 * X.ravel(), 0 * X.ravel(), 0 * X.ravel()], 1)
        np.savetxt(o / f"f{k}.vec", rows, fmt="%8.4f", delimiter="\t",
                   header="x[px]\ty[px]\tu[px/s]\tv[px/s]\tflags\tmask")
    assert asj.read_piv(o, frame_interval=1.0).mask.sum() == 2 * X.size
    (tmp_path / "empty").mkdir()
    with pytest.raises(asj.DataError, match=r"no PIV text files \(OpenPIV or TSI: .txt, .vec, .dat\)"):
        asj.read_piv(tmp_path / "empty", frame_interval=1.0)


# ---------------------------------------------------------------- the front door
TORUS_PIV = """
[grid]
kind = "torus"
n = 8
[data]
piv = "piv.npz"
length_unit = "um"
time_unit = "min"
length_scale = {ls}
time_scale = 10.0
"""

DISK_TRACKS = """
[grid]
kind = "disk"
n_r = 8
n_theta = 16
[data]
tracks = "{tracks}"
length_unit = "um"
time_unit = "min"
length_scale = 150.0
time_scale = 60.0
origin_x = 250.0
origin_y = 180.0
{extra}
[fit]
max_iter = 1
"""


def _piv_npz(path, nt=3, extent=60.0):
    x = np.linspace(0.0, extent, 9)
    X, Y = np.meshgrid(x, x)
    u = np.stack([0.01 * np.sin(2 * np.pi * Y / extent) * (1 + k) for k in range(nt)])
    np.savez(path, x=x, y=x, t=np.arange(nt) * 5.0, u=u, v=0 * u)
    return path


def _prep(cfg_path):
    import tomllib

    from activesolid_jax.cli._common import _make_grid
    from activesolid_jax.cli._infer_steps import load_data

    cfg = validate(tomllib.loads(open(cfg_path).read()), "infer")
    return load_data(cfg, cfg_path, _make_grid(cfg))


def test_piv_outside_the_window_is_counted_and_a_single_frame_is_a_clear_error(tmp_path, capsys):
    _piv_npz(tmp_path / "piv.npz")
    cfg = tmp_path / "c.toml"
    # the window is the square of side 2π × 6 µm ≈ 37.7 µm: the vectors beyond it are dropped, counted
    cfg.write_text(TORUS_PIV.format(ls=6.0))
    prep = _prep(str(cfg))
    inside = np.linspace(0.0, 60.0, 9) <= 2 * np.pi * 6.0
    n_in = int(inside.sum()) ** 2
    assert prep.screening["outside_window"] == 3 * (81 - n_in) and int(np.asarray(prep.data.mask).sum()) == 3 * n_in
    assert any(f"{3 * (81 - n_in)} of 243 valid PIV vectors lie outside the observation window" in n
               for n in prep.notes)
    cfg.write_text(TORUS_PIV.format(ls=60.0 / (2 * np.pi)))
    assert _prep(str(cfg)).screening["outside_window"] == 0
    # one frame: a one-line error and no output folder
    _piv_npz(tmp_path / "piv.npz", nt=1)
    assert cli.main(["infer", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: ") and "a single PIV frame" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def _example_tracks_as(tmp_path, lu, tu, units_row=True):
    src = asj.read_tracks(os.path.join(example_dir(), "tracks_disk_example.csv"))
    rows = [(int(i), float(t), float(x), float(y), s) for s, (i, t, x, y) in
            enumerate(zip(src.track_id, src.t, src.x, src.y))]
    if lu == "pixel":  # 0.5 µm per pixel, 2 min per frame
        rows = [(i, t / 2.0, x / 0.5, y / 0.5, s) for i, t, x, y, s in rows]
    return _trackmate_csv(tmp_path / "spots.csv", rows, lu=lu, tu=tu, units_row=units_row), src


def test_pixels_and_frames_need_their_config_keys(tmp_path, capsys):
    path, src = _example_tracks_as(tmp_path, "pixel", "frame")
    cfg = tmp_path / "c.toml"
    cfg.write_text(DISK_TRACKS.format(tracks="spots.csv", extra=""))
    assert cli.main(["infer", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "the positions are in pixels" in err and "set `data.pixel_size`" in err and not (tmp_path / "o").exists()
    cfg.write_text(DISK_TRACKS.format(tracks="spots.csv", extra="pixel_size = 0.5"))
    assert cli.main(["infer", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "set `data.frame_interval`" in capsys.readouterr().err
    cfg.write_text(DISK_TRACKS.format(tracks="spots.csv", extra="pixel_size = 0.5\nframe_interval = 2.0"))
    prep = _prep(str(cfg))
    ids, frames, pos, mask = prep.tracks.as_grid()
    ids0, frames0, pos0, mask0 = src.as_grid()
    assert np.allclose(frames, frames0) and np.allclose(pos[mask], pos0[mask0]) and prep.tracks.length_unit == "um"
    assert any("positions in pixels, converted by `data.pixel_size` = 0.5" in n for n in prep.notes)
    assert any("times in frames, converted by `data.frame_interval` = 2 min" in n for n in prep.notes)


def test_a_file_without_units_is_read_with_a_warning(tmp_path):
    path, _ = _example_tracks_as(tmp_path, "micron", "min", units_row=False)
    cfg = tmp_path / "c.toml"
    cfg.write_text(DISK_TRACKS.format(tracks="spots.csv", extra=""))
    prep = _prep(str(cfg))
    assert any(n.startswith("warning: the file declares no length unit and no time unit; read as "
                            "`data.length_unit` = 'um', `data.time_unit` = 'min'") for n in prep.notes)
    lines = open(os.path.join(example_dir(), "tracks_disk_example.csv")).read().splitlines()
    assert lines[0] == "track_id,t [min],x [um],y [um]"  # the shipped example declares its units
    shutil.copy(os.path.join(example_dir(), "tracks_disk_example.csv"), tmp_path / "units.csv")
    cfg.write_text(DISK_TRACKS.format(tracks="units.csv", extra=""))
    assert not any("declares no" in n for n in _prep(str(cfg)).notes)
    (tmp_path / "plain.csv").write_text("\n".join(["track_id,t,x,y"] + lines[1:]) + "\n")
    cfg.write_text(DISK_TRACKS.format(tracks="plain.csv", extra=""))
    assert any("declares no length unit" in n for n in _prep(str(cfg)).notes)
    # a header unit other than the config's is refused with the values that give the same scales
    (tmp_path / "sec.csv").write_text("\n".join(["track_id,t (s),x (um),y (um)"] + lines[1:]) + "\n")
    cfg.write_text(DISK_TRACKS.format(tracks="sec.csv", extra=""))
    from activesolid_jax.cli._infer_steps import CommandError

    with pytest.raises(CommandError, match=r"the file's times are in 's' but `data.time_unit` = 'min'"):
        _prep(str(cfg))
    # a branched export through the front door: counted in the notes and the screening
    rows, _ = _division()
    rows = [(i, t, 250.0 + x, 180.0 + y, s) for i, t, x, y, s in rows]
    _trackmate_csv(tmp_path / "spots.csv", rows)
    cfg.write_text(DISK_TRACKS.format(tracks="spots.csv", extra=""))
    prep = _prep(str(cfg))
    assert prep.screening["branched_tracks_split"] == 1
    assert any("1 branched track(s)" in n for n in prep.notes)
