"""Inference from observed tracks: readers and units, off-grid evaluation, label inversion,
the fit's gradient, and twin experiments (data made on a finer grid with adaptive steps,
random off-grid cells, irregular frames, 20% missing, noise, in µm and minutes)."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj
from activesolid_jax._inference.track_fit import TrackInference
from activesolid_jax._inference.labels import _invert
from activesolid_jax._inference.observed import ObservedTracks


# ---------------------------------------------------------------- readers and units
def _write(path, text):
    path.write_text(text)
    return path


def test_units_convert_once_and_back():
    u = asj.Units(length_unit="µm", time_unit="min", length_scale=150.0, time_scale=60.0)
    assert np.allclose(u.length([150.0, 300.0]), [1.0, 2.0]) and np.allclose(u.time(120.0), 2.0)
    assert np.allclose(u.to_rate(1.0), 1 / 60.0) and np.allclose(u.velocity(2.5), 1.0)
    for kw, match in [(dict(length_unit=""), "`length_unit` is missing"),
                      (dict(length_unit="furlong"), "`length_unit` = 'furlong' is not a known unit"),
                      (dict(time_unit="fortnight"), "`time_unit`"),
                      (dict(length_scale=-1.0), "`length_scale` must be a positive number"),
                      (dict(time_scale=float("nan")), "`time_scale`")]:
        args = dict(length_unit="um", time_unit="min", length_scale=1.0, time_scale=1.0) | kw
        with pytest.raises(asj.DataError, match=match):
            asj.Units(**args)


def test_track_readers_csv_trackmate_npz(tmp_path):
    rows = "track_id,t,x,y\n1,0,0.0,1.0\n1,5,0.5,1.2\n2,0,3.0,4.0\n2,5,3.1,4.4\n"
    tr = asj.read_tracks(_write(tmp_path / "a.csv", rows))
    ids, frames, pos, mask = tr.as_grid()
    assert list(ids) == [1, 2] and list(frames) == [0.0, 5.0] and mask.all()
    assert pos[1, 1] == 3.1 + 4.4j
    tm = ("LABEL,ID,TRACK_ID,QUALITY,POSITION_X,POSITION_Y,POSITION_Z,POSITION_T,FRAME\n"
          "Label,Spot ID,Track ID,Quality,X,Y,Z,T,Frame\nLabel,Spot ID,Track ID,Quality,X,Y,Z,T,Frame\n"
          ",,,(quality),(micron),(micron),(micron),(min),\n"
          "ID1,1,1,1.0,0.0,1.0,0,0,0\nID2,2,1,1.0,0.5,1.2,0,5,1\nID3,3,2,1.0,3.0,4.0,0,0,0\nID4,4,2,1.0,3.1,4.4,0,5,1\n")
    tm_tracks = asj.read_tracks(_write(tmp_path / "tm.csv", tm))
    assert np.array_equal(tm_tracks.as_grid()[2], pos)
    np.savez(tmp_path / "a.npz", track_id=tr.track_id, t=tr.t, x=tr.x, y=tr.y)
    assert np.array_equal(asj.read_tracks(tmp_path / "a.npz").as_grid()[2], pos)


@pytest.mark.parametrize("text,match", [
    ("track_id,t,x\n1,0,0\n1,1,1\n", "missing column `y`"),
    ("track_id,t,x,y\n1,0,0,0\n1,1,abc,1\n", r"row 3, column `x`: not a number \('abc'\)"),
    ("track_id,t,x,y\n1,0,0,0\n1,1,nan,1\n", r"row 3 \(track 1\), column `x`: NaN"),
    ("track_id,t,x,y\n1,0,0,0\n1,1,1e300,1\n", r"row 3 \(track 1\), column `x`: 1e\+300 is not a plausible"),
    ("track_id,t,x,y\n1,0,0,0\n1,0,1,1\n", r"duplicated \(track, time\) = \(1, 0\)"),
    ("track_id,t,x,y\n1,0,0,0\n1,1,1,1\n2,0,5,5\n", "track 2 has a single point"),
    ("track_id,t,x,y\n1.5,0,0,0\n1.5,1,1,1\n", "a track id must be an integer"),
])
def test_bad_track_files_name_the_row_and_column(tmp_path, text, match):
    with pytest.raises(asj.DataError, match=match):
        asj.read_tracks(_write(tmp_path / "bad.csv", text))


def test_piv_and_outline_readers(tmp_path):
    x, y, t = np.linspace(0, 1, 4), np.linspace(0, 1, 3), np.array([0.0, 1.0])
    u = np.ones((2, 3, 4))
    mask = np.ones((2, 3, 4), bool)
    mask[1, 2, 3] = False
    u_nan = u.copy()
    u_nan[1, 2, 3] = np.nan
    np.savez(tmp_path / "piv.npz", x=x, y=y, t=t, u=u_nan, v=u, mask=mask)
    piv = asj.read_piv(tmp_path / "piv.npz")
    tt, pts, vel = piv.samples()
    assert tt.size == 23 and np.all(np.isfinite(vel))
    np.savez(tmp_path / "bad.npz", x=x, y=y, t=t, u=u_nan, v=u, mask=np.ones((2, 3, 4), bool))
    with pytest.raises(asj.DataError, match=r"`u`\[1, 2, 3\] is NaN or infinite where `mask` is True"):
        asj.read_piv(tmp_path / "bad.npz")
    np.savez(tmp_path / "short.npz", x=x, y=y, t=t, u=u)
    with pytest.raises(asj.DataError, match="missing column `v`"):
        asj.read_piv(tmp_path / "short.npz")
    sq = "t,x,y\n0,0,0\n0,1,0\n0,1,1\n0,0,1\n"
    out = asj.read_outline(_write(tmp_path / "o.csv", sq))
    out.check_inside(np.array([0.5 + 0.5j]), "track")
    with pytest.raises(asj.DataError, match=r"track 1 at .* lies outside the tissue outline"):
        out.check_inside(np.array([0.5 + 0.5j, 2.0 + 0.5j]), "track")
    bowtie = "t,x,y\n0,0,0\n0,1,1\n0,1,0\n0,0,1\n"
    with pytest.raises(asj.DataError, match="intersects itself"):
        asj.read_outline(_write(tmp_path / "b.csv", bowtie))


# ---------------------------------------------------------------- off-grid evaluation
@pytest.mark.parametrize("domain", ["torus", "disk"])
def test_map_interpolation_converges_spectrally(domain):
    """``map.interpolate`` at off-grid labels: exact at the nodes, error falling by orders of
    magnitude as the grid doubles."""
    rng = np.random.default_rng(1)
    if domain == "torus":
        grids = [asj.PeriodicGrid(n) for n in (8, 16, 32)]
        pts = rng.uniform(0, 2 * np.pi, 20) + 1j * rng.uniform(0, 2 * np.pi, 20)

        def exact(x):
            return 1.1 * x + 0.1j * jnp.conj(x) + 0.2 * jnp.exp(1j * jnp.sin(x.real) + 0.5j * jnp.cos(2 * x.imag))
    else:
        grids = [asj.DiskGrid(n, 2 * n) for n in (6, 12, 24)]
        pts = 0.95 * np.sqrt(rng.uniform(size=20)) * np.exp(2j * np.pi * rng.uniform(size=20))

        def exact(x):
            return x + 0.1 * x**2 + 0.05 * jnp.conj(x) * jnp.exp(x.real)
    errs = []
    for grid in grids:
        vals = exact(grid.xi)
        m = grid.map(vals, periods=((1.1 + 0.1j) * grid.length, 1j * (1.1 - 0.1j) * grid.length)) \
            if domain == "torus" else grid.map(vals)
        assert float(jnp.max(jnp.abs(m.interpolate(grid.xi) - vals))) < 1e-12
        errs.append(float(jnp.max(jnp.abs(m.interpolate(jnp.asarray(pts)) - exact(jnp.asarray(pts))))))
    assert errs[2] < 1e-8 and errs[1] < errs[0] / 30 and errs[2] < errs[1] / 30, errs


def test_label_inversion_and_its_implicit_gradient():
    """Newton on the interpolant recovers the label; its derivative w.r.t. the map (implicit,
    one adjoint solve) matches central differences."""
    grid = asj.PeriodicGrid(16)
    xi0 = 1.3 + 2.1j

    def vals(eps):
        x = grid.xi
        return x + eps * (0.3 * jnp.sin(x.real) + 0.2j * jnp.cos(x.imag))

    target = grid.map(vals(0.5)).interpolate(xi0)
    xi, ok = _invert(grid, vals(0.5), target, target)
    assert bool(ok) and abs(complex(xi - xi0)) < 1e-12
    f = lambda e: jnp.real(_invert(grid, vals(e), target, target)[0])  # noqa: E731
    h = 1e-6
    fd = (float(f(0.5 + h)) - float(f(0.5 - h))) / (2 * h)
    assert abs(float(jax.grad(f)(0.5)) - fd) < 1e-7


# ---------------------------------------------------------------- twin experiments
def _twin(fine, coarse, basis_fine, basis_coarse, p_true, *, n_tracks, n_frames, noise_level, seed, units=None,
          tmp_path=None, noise_seeds=None):
    """Tracks of `n_tracks` random cells, made on `fine` with adaptive steps, at irregular
    frame times, 20% of the samples missing, Gaussian noise on each coordinate of standard
    deviation `noise_level` times the displacement RMS; optionally written to a CSV in µm and
    minutes and read back. With `noise_seeds` (a list), the same cells with one noise draw per
    seed: a list of ``(data, noise)``."""
    rng = np.random.default_rng(seed)
    T = basis_fine.t_span[1]
    times = np.sort(np.concatenate([[0.0], rng.uniform(0.05 * T, T, n_frames - 1)]))
    g0 = jnp.broadcast_to(jnp.eye(2), fine.shape + (2, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(fine, g0, model=asj.ActiveSolid(m=basis_fine.rate(p_true)), ts=times, rtol=1e-10,
                            atol=1e-12)
    if fine.n_rims > 0:
        labels = 0.9 * np.sqrt(rng.uniform(size=n_tracks)) * np.exp(2j * np.pi * rng.uniform(size=n_tracks))
        maps = [fine.map(traj.w[k]) for k in range(times.size)]
    else:
        labels = fine.length * (rng.uniform(size=n_tracks) + 1j * rng.uniform(size=n_tracks))
        maps = [fine.map(traj.w[k], periods=traj.boundary[k]) for k in range(times.size)]
    pos = np.stack([np.asarray(m.interpolate(jnp.asarray(labels))) for m in maps], 1)
    mask = rng.uniform(size=pos.shape) > 0.2
    mask[mask.sum(axis=1) < 2, :2] = True
    rms = np.sqrt(np.mean(np.abs(pos[:, 1:] - pos[:, :1]) ** 2))
    noise = noise_level * rms
    if noise_seeds is not None:
        draws = [np.random.default_rng(1000 + s) for s in noise_seeds]
        return [(ObservedTracks.from_arrays(times, pos + noise * (r.standard_normal(pos.shape) + 1j * r.standard_normal(
            pos.shape)), mask), noise) for r in draws]
    obs = pos + noise * (rng.standard_normal(pos.shape) + 1j * rng.standard_normal(pos.shape))
    if units is None:
        return ObservedTracks.from_arrays(times, obs, mask), noise
    # in the data's units, through a file, and back
    tid, tt = np.nonzero(mask)
    x = units.to_length(obs.real)[tid, tt] + 100.0
    y = units.to_length(obs.imag)[tid, tt] - 40.0
    path = tmp_path / "tracks.csv"
    lines = ["track_id,t,x,y"] + [f"{i},{float(units.to_time(times[k]))!r},{float(a)!r},{float(b)!r}"
                                  for i, k, a, b in zip(tid, tt, x, y)]
    path.write_text("\n".join(lines) + "\n")
    data = ObservedTracks.from_tracks(asj.read_tracks(path), units, origin=100.0 - 40.0j)
    return data, noise


def _piv_twin(fine, basis_fine, p_true, *, n_side, n_frames, noise_level, seed):
    """A PIV field made on `fine` with adaptive steps: an ``n_side²`` lattice of fixed lab
    points, irregular frame times, the velocity ``∂_t w`` at the labels under each point,
    20% of the valid vectors masked (and, on the disk, the points outside the tissue),
    Gaussian noise on each component of `noise_level` times the velocity RMS."""
    from activesolid_jax._inference.labels import _invert_map
    from activesolid_jax._inference.observed import ObservedVelocities

    rng = np.random.default_rng(seed)
    T = basis_fine.t_span[1]
    times = np.sort(np.concatenate([[0.0], rng.uniform(0.05 * T, T, n_frames - 1)]))
    model = asj.ActiveSolid(m=basis_fine.rate(p_true))
    g0 = jnp.broadcast_to(jnp.eye(2), fine.shape + (2, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(fine, g0, model=model, ts=times, rtol=1e-10, atol=1e-12)
    s = (np.arange(n_side) + 0.5) / n_side
    if fine.n_rims > 0:
        s = 2.4 * s - 1.2
    else:
        s = fine.length * s
    pts = jnp.asarray((s[None, :] + 1j * s[:, None]).ravel())
    vel, mask = [], []
    for k in range(times.size):
        w, v = asj.map_velocity(fine, model, times[k], traj.g[k], traj.a[k])
        wmap = fine.map(w)
        xi, ok = jax.vmap(lambda x: _invert_map(wmap, x, x))(pts)
        inside = np.asarray(ok) & (np.abs(np.asarray(xi)) < 0.9 if fine.n_rims > 0 else True)
        vel.append(np.asarray(fine.map(v).interpolate(xi)))
        mask.append(inside & (rng.uniform(size=pts.shape) > 0.2))
    vel, mask = np.stack(vel), np.stack(mask)
    noise = noise_level * float(np.sqrt(np.mean(np.abs(vel[mask]) ** 2)))
    obs = np.where(mask, vel + noise * (rng.standard_normal(vel.shape) + 1j * rng.standard_normal(vel.shape)), 0.0)
    return ObservedVelocities.from_arrays(times, np.asarray(pts), obs, mask), noise


@pytest.mark.slow
@pytest.mark.parametrize("domain,noise_level,tol", [("torus", 0.01, 0.05), ("torus", 0.03, 0.10),
                                                    ("disk", 0.01, 0.05), ("disk", 0.03, 0.10)])
def test_twin_in_micrometres_and_minutes(tmp_path, domain, noise_level, tol):
    """Twins in µm and minutes (a 300 µm tissue, or window, over 120 min; data on a finer grid
    with adaptive steps, random off-grid cells, irregular frames, 20% missing, written to CSV
    and read back): m recovered within 5% (L2) at 1% noise and 10% at 3%, on both domains."""
    if domain == "torus":
        units = asj.Units(length_unit="µm", time_unit="min", length_scale=300.0 / (2 * np.pi), time_scale=60.0)
        fine, coarse = asj.PeriodicGrid(24), asj.PeriodicGrid(12)
        bf, bc = asj.FourierRate(fine, 1, t_span=(0.0, 2.0)), asj.FourierRate(coarse, 1, t_span=(0.0, 2.0))
        p_true = jnp.asarray(0.3 * np.random.default_rng(7).standard_normal(bf.shape))
        n_tracks, n_frames = 60, 6
    else:
        units = asj.Units(length_unit="µm", time_unit="min", length_scale=150.0, time_scale=60.0)
        fine, coarse = asj.DiskGrid(16, 32), asj.DiskGrid(10, 20)
        bf, bc = asj.ZernikeRate(fine, 2, t_span=(0.0, 2.0)), asj.ZernikeRate(coarse, 2, t_span=(0.0, 2.0))
        p_true = jnp.asarray(0.15 * np.random.default_rng(100).standard_normal(bf.shape))
        n_tracks, n_frames = 100, 10
    data, noise = _twin(fine, coarse, bf, bc, p_true, n_tracks=n_tracks, n_frames=n_frames, noise_level=noise_level,
                        seed=3, units=units, tmp_path=tmp_path)
    assert abs(float(data.times[-1]) - 2.0) < 0.4  # 120 min in units of 60 min
    inf = TrackInference(coarse, bc, data, noise=noise, smoothness=0.0)
    res = inf.fit(max_iter=100)
    err = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params) - p_true) / bc.amplitude(p_true)))
    assert err < tol, err
    z = np.abs(res.params - np.asarray(p_true)) / res.std
    assert np.mean(z < 3) >= 0.8  # one seed: the calibration over seeds is a benchmark
    rate_per_min = units.to_rate(res.m)
    assert rate_per_min.shape == (data.times.size,) + coarse.shape + (2, 2)


@pytest.mark.slow
def test_inference_loss_gradient_matches_central_differences():
    """The gradient of the fit's loss (through the dynamics, the maps, the label inversion and
    the interpolation) matches central differences in float64."""
    fine = coarse = asj.PeriodicGrid(8)
    bf = asj.FourierRate(fine, 1, t_span=(0.0, 1.0))
    p_true = jnp.asarray(0.3 * np.random.default_rng(2).standard_normal(bf.shape))
    data, noise = _twin(fine, coarse, bf, bf, p_true, n_tracks=12, n_frames=3, noise_level=0.01, seed=5)
    inf = TrackInference(coarse, bf, data, noise=noise, smoothness=1e-3, rtol=1e-10, atol=1e-12)
    p = 0.8 * p_true
    d = jnp.asarray(np.random.default_rng(3).standard_normal(bf.shape))
    loss = eqx_jit(inf.loss)
    g = float(jnp.sum(eqx_jit(jax.grad(inf.loss))(p) * d))
    h = 1e-5
    fd = (float(loss(p + h * d)) - float(loss(p - h * d))) / (2 * h)
    assert abs(g - fd) <= 1e-5 * max(1.0, abs(fd)), (g, fd)


def eqx_jit(f):
    import equinox as eqx

    return eqx.filter_jit(f)


# ---------------------------------------------------------------- PIV (Eulerian velocities)
@pytest.mark.parametrize("mechanics", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_map_velocity_matches_central_differences_in_time(mechanics):
    """``∂_t w`` of :func:`map_velocity` (one JVP along the dynamics) against the central
    difference of the simulated map in time, with T1s on."""
    grid = asj.PeriodicGrid(8)
    basis = asj.FourierRate(grid, 1, t_span=(0.0, 1.0))
    p = jnp.asarray(0.3 * np.random.default_rng(4).standard_normal(basis.shape))
    model = asj.ActiveSolid(m=basis.rate(p), gamma_t1=0.5, mechanics=mechanics)
    g0 = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
    t, h = 0.5, 1e-3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", asj.ResolutionWarning)
        traj = asj.simulate(grid, g0, model=model, ts=[0.0, t - h, t, t + h], rtol=1e-12, atol=1e-13)
        w, v = asj.map_velocity(grid, model, t, traj.g[2], traj.a[2])
    assert float(jnp.max(jnp.abs(w - traj.w[2]))) < 1e-9
    fd = (traj.w[3] - traj.w[1]) / (2 * h)
    scale = float(jnp.max(jnp.abs(fd)))
    assert scale > 1e-2 and float(jnp.max(jnp.abs(v - fd))) < 1e-5 * scale


def test_piv_units_and_bad_piv_data():
    """PIV in µm and minutes becomes simulation units once; bad arrays get named errors."""
    from activesolid_jax._inference.observed import ObservedVelocities

    x, y, t = np.array([0.0, 30.0]), np.array([0.0, 15.0, 30.0]), np.array([10.0, 20.0, 40.0])
    u = np.full((3, 3, 2), 1.5)  # µm/min
    mask = np.ones((3, 3, 2), bool)
    mask[2, 0, 0] = False
    piv = asj.PIVField(x, y, t, u, 0 * u, mask)
    units = asj.Units(length_unit="µm", time_unit="min", length_scale=30.0, time_scale=10.0)
    d = ObservedVelocities.from_piv(piv, units, origin=15.0 + 15.0j, t0=0.0)
    assert np.allclose(d.times, [0.0, 1.0, 2.0, 4.0]) and not bool(d.mask[0].any())  # t0 adds a frame
    assert np.allclose(d.velocities[d.mask], 0.5) and d.n_obs == 17
    assert np.isclose(complex(d.points[0]), -0.5 - 0.5j) and np.isclose(complex(d.points[-1]), 0.5 + 0.5j)
    with pytest.raises(asj.DataError, match="`t0` = 15 is after the first PIV frame"):
        ObservedVelocities.from_piv(piv, units, t0=15.0)
    with pytest.raises(asj.DataError, match=r"`velocities`\[0, 1\] is NaN"):
        ObservedVelocities.from_arrays([0.0, 1.0], [0j, 1j], [[0, np.nan], [0, 0]], np.ones((2, 2), bool))
    with pytest.raises(asj.DataError, match="no valid vector"):
        ObservedVelocities.from_arrays([0.0, 1.0], [0j, 1j], np.zeros((2, 2)), np.zeros((2, 2), bool))
    with pytest.raises(asj.DataError, match="must have shape"):
        ObservedVelocities.from_arrays([0.0, 1.0], [0j, 1j], np.zeros((3, 2)), np.ones((3, 2), bool))


@pytest.mark.slow
def test_piv_twin_on_the_torus_agrees_with_the_track_fit():
    """Torus: the PIV fit recovers m within 5% at 1% noise, and agrees with the track fit of
    the same drive within 10%."""
    fine, coarse = asj.PeriodicGrid(16), asj.PeriodicGrid(8)
    bf, bc = asj.FourierRate(fine, 1), asj.FourierRate(coarse, 1)
    p_true = jnp.asarray(0.4 * np.random.default_rng(0).standard_normal(bf.shape))
    data, sigma = _piv_twin(fine, bf, p_true, n_side=10, n_frames=4, noise_level=0.01, seed=0)
    res = asj.VelocityInference(coarse, bc, data, noise=sigma, smoothness=0.0).fit(max_iter=80)
    err = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params) - p_true) / bc.amplitude(p_true)))
    assert err < 0.05, err
    assert res.m_std.shape == res.m.shape and np.all(res.m_std > 0)
    tracks, noise = _twin(fine, coarse, bf, bc, p_true, n_tracks=60, n_frames=4, noise_level=0.01, seed=1)
    res_t = TrackInference(coarse, bc, tracks, noise=noise, smoothness=0.0).fit(max_iter=80)
    diff = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params - res_t.params)) / bc.amplitude(res_t.params)))
    assert diff < 0.10, diff


@pytest.mark.slow
def test_piv_twin_on_the_disk_agrees_with_the_track_fit():
    """Disk: PIV vectors inside the moving tissue only; m within 5% at 1% noise, and within
    10% of the track fit of the same drive."""
    fine, coarse = asj.DiskGrid(16, 32), asj.DiskGrid(10, 20)
    bf, bc = asj.ZernikeRate(fine, 2), asj.ZernikeRate(coarse, 2)
    p_true = jnp.asarray(0.3 * np.random.default_rng(100).standard_normal(bf.shape))
    data, sigma = _piv_twin(fine, bf, p_true, n_side=12, n_frames=5, noise_level=0.01, seed=0)
    res = asj.VelocityInference(coarse, bc, data, noise=sigma, smoothness=0.0).fit(max_iter=100)
    err = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params) - p_true) / bc.amplitude(p_true)))
    assert err < 0.05, err
    tracks, noise = _twin(fine, coarse, bf, bc, p_true, n_tracks=100, n_frames=5, noise_level=0.01, seed=1)
    res_t = TrackInference(coarse, bc, tracks, noise=noise, smoothness=0.0).fit(max_iter=100)
    diff = float(jnp.sqrt(bc.amplitude(jnp.asarray(res.params - res_t.params)) / bc.amplitude(res_t.params)))
    assert diff < 0.10, diff


# ---------------------------------------------------------------- the initial shape from an outline
def test_riemann_map_onto_an_outline_converges_spectrally():
    """The Riemann map onto the image of ``f(ξ) = ξ + 0.2ξ² + 0.05ξ³`` (closed form, sampled
    as a fine polygon): the error falls by orders of magnitude with the modes kept; the flat
    metric ``|f'|² 𝟙`` has ``f`` as its natural-BC isothermal map (the tissue starts in the
    observed shape); an ellipse's map converges as the grid doubles."""
    th = np.linspace(0, 2 * np.pi, 20000, endpoint=False)

    def exact(x):
        return x + 0.2 * x**2 + 0.05 * x**3

    grid = asj.DiskGrid(16, 32)
    errs = []
    for k in (4, 8, 16):
        om = asj.riemann_map(grid, exact(np.exp(1j * th)), centre=0.0, n_modes=k)
        errs.append(float(jnp.max(jnp.abs(om.values - exact(grid.xi)))))
    assert errs[2] < 1e-7 and errs[1] < errs[0] / 30 and errs[2] < errs[1] / 100, errs
    assert om.map_error < 1e-7 and om.misfit_max < 1e-5 and abs(complex(om(0.3j)) - exact(0.3j)) < 1e-7
    iso = asj.isothermal_coordinates(grid, om.g0)
    assert float(jnp.max(jnp.abs(iso.map.values - exact(grid.xi)))) < 1e-7
    assert float(jnp.max(jnp.abs(asj.gaussian_curvature(grid, om.g0)))) < 1e-4  # flat: stress-free
    ellipse = 1.3 * np.cos(th[::20]) + 1j * np.sin(th[::20]) + (2.0 - 1.0j)
    mis = [asj.riemann_map(asj.DiskGrid(n, 2 * n), ellipse).misfit_max for n in (8, 16)]
    assert mis[1] < 2e-4 and mis[1] < mis[0] / 10, mis
    om = asj.riemann_map(asj.DiskGrid(8, 16), ellipse)
    assert abs(om.centre - (2.0 - 1.0j)) < 1e-9  # the area centroid


def test_riemann_map_bad_outlines():
    grid = asj.DiskGrid(8, 16)
    th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    star = (1 + 0.7 * np.cos(5 * th)) * np.exp(1j * th)
    with pytest.raises(asj.DataError, match="intersects itself"):
        asj.riemann_map(grid, np.exp(2j * th))
    with pytest.raises(asj.DataError, match="at least 8 finite vertices"):
        asj.riemann_map(grid, [0, 1, 1j])
    with pytest.raises(asj.DataError, match="not star-shaped"):
        asj.riemann_map(grid, star, centre=0.9)
    with pytest.raises(TypeError, match="DiskGrid"):
        asj.riemann_map(asj.PeriodicGrid(8), star)


def test_a_drift_of_the_frame_biases_no_label():
    """A translation of every frame (stage drift, or a tissue whose mean moves while the
    model's is pinned) is a gauge of the residuals: at the true drive, the residuals with a
    drift of 20% of the motion are as small as without (before the labels' second pass they
    leaked about 1% of the drift, which biased the cell-track fits by 1.2%)."""
    import equinox as eqx

    fine = coarse = asj.PeriodicGrid(8)
    bf = asj.FourierRate(fine, 1, t_span=(0.0, 1.0))
    p_true = jnp.asarray(0.3 * np.random.default_rng(2).standard_normal(bf.shape))
    data, noise = _twin(fine, coarse, bf, bf, p_true, n_tracks=12, n_frames=4, noise_level=0.0, seed=5)
    times, pos, mask = (np.asarray(a) for a in (data.times, data.positions, data.mask))
    rms_motion = np.sqrt(np.mean(np.abs(pos[:, 1:] - pos[:, :1])[mask[:, 1:]] ** 2))
    drift = 0.2 * rms_motion * (times / times[-1]) * (1 + 0.5j)
    out = []
    for shift in (0.0 * drift, drift):
        d = ObservedTracks.from_arrays(times, np.where(mask, pos + shift[None, :], 0.0), mask)
        inf = TrackInference(coarse, bf, d, noise=1.0, rtol=1e-10, atol=1e-12)
        r = np.asarray(eqx.filter_jit(lambda s, q: s.residuals(q))(inf, p_true))
        out.append(np.sqrt(np.mean(r**2)))
    assert out[1] <= 1e-4 * np.max(np.abs(drift)) + 10 * out[0], (out, rms_motion)  # one pass: 4e-3
