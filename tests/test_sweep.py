"""Batch sweeps: labelled output, one compilation per sweep, sharding over 4 fake CPU devices."""

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import activesolid_jax as asj

GRID = asj.PeriodicGrid(8)
TRACES = []


def observables(p):
    """Uniform drive with T1s: the anisotropy saturates at rate/(2γ) (m_zz = 2 rate)."""
    TRACES.append(1)  # runs once per trace (compilation), not per sample
    eye = jnp.broadcast_to(jnp.eye(2), GRID.shape + (2, 2))
    model = asj.ActiveSolid(m=jnp.diag(jnp.stack([p["rate"], -p["rate"]])), gamma_t1=p["gamma_t1"], mechanics=False)
    g, a = asj.integrate(GRID, eye, eye, model=model, ts=jnp.array([0.0, 1.0]), rtol=1e-9, atol=1e-11)
    f = asj.derive_fields(GRID, model, 1.0, g[-1], a[-1])
    periods = f.boundary
    return {"aspect_ratio": jnp.abs(periods[0]) / jnp.abs(periods[1]), "anisotropy": jnp.abs(f.mu_zeta_z[0, 0]),
            "periods": jnp.stack([jnp.real(periods), jnp.imag(periods)], axis=-1)}


def test_sweep_labelled_dataset_single_compilation_and_physics(tmp_path):
    TRACES.clear()
    rates, gammas = np.array([0.2, 0.5]), np.array([0.0, 1.0, 3.0])
    ds = asj.sweep(observables, {"rate": rates, "gamma_t1": gammas}, progress=False, chunk_size=2)
    assert ds["aspect_ratio"].dims == ("rate", "gamma_t1") and ds["periods"].dims == ("rate", "gamma_t1",
                                                                                      "periods_0", "periods_1")
    np.testing.assert_array_equal(ds["rate"].values, rates)
    assert ds.attrs["n_chunks"] == 3  # 6 samples in chunks of 2: compiled once, reused
    assert len(TRACES) == 1
    # free uniform drive: log aspect ratio = rate * t, independent of T1s (they only relax a)
    np.testing.assert_allclose(np.log(ds["aspect_ratio"].values), rates[:, None] * np.ones((1, 3)), atol=1e-7)
    mu = ds["anisotropy"].values
    np.testing.assert_allclose(mu[:, 0], np.tanh(rates / 2), atol=1e-7)
    assert np.all(np.diff(mu, axis=1) < 0)  # T1s reduce the tension anisotropy
    # zipped sweep, same function, same chunk shape: still no new compilation
    dz = asj.sweep(observables, {"rate": [0.3, 0.4], "gamma_t1": [1.0, 1.0]}, product=False, progress=False,
                   chunk_size=2)
    assert dz["anisotropy"].dims == ("sample",) and len(TRACES) == 1
    # lax.map inside the device instead of vmap: same numbers
    dm = asj.sweep(observables, {"rate": [0.3, 0.4], "gamma_t1": [1.0, 1.0]}, product=False, progress=False,
                   chunk_size=2, inner="map")
    np.testing.assert_allclose(dm["anisotropy"].values, dz["anisotropy"].values, rtol=1e-12)
    assert asj.sweep_cache_size(observables) == 2  # the vmap and the map variants
    # save and reload the labelled dataset (netCDF through xarray, scipy engine)
    path = tmp_path / "sweep.nc"
    ds.to_netcdf(path)
    import xarray as xr

    with xr.open_dataset(path) as back:
        np.testing.assert_array_equal(back["anisotropy"].values, ds["anisotropy"].values)


def test_interrupted_sweep_keeps_finished_chunks(monkeypatch):
    import activesolid_jax._distributed.sweep as _sweep

    real, calls = _sweep._place, []

    def place(x, sharding):
        calls.append(1)
        if len(calls) > 2:  # two parameters per chunk: interrupt while placing the second chunk
            raise KeyboardInterrupt
        return real(x, sharding)

    monkeypatch.setattr(_sweep, "_place", place)
    ds = asj.sweep(observables, {"rate": [0.2, 0.5], "gamma_t1": [0.0, 1.0, 3.0]}, progress=False, chunk_size=2)
    assert ds.attrs["partial"] == 1
    flat = ds["anisotropy"].values.reshape(-1)
    assert np.all(np.isfinite(flat[:2])) and np.all(np.isnan(flat[2:]))


def test_sweep_bad_input():
    with pytest.raises(ValueError, match="params"):
        asj.sweep(observables, {})
    with pytest.raises(ValueError, match=r"params\['rate'\]"):
        asj.sweep(observables, {"rate": [[0.1]], "gamma_t1": [1.0]})
    with pytest.raises(ValueError, match="one length"):
        asj.sweep(observables, {"rate": [0.1, 0.2], "gamma_t1": [1.0]}, product=False)
    with pytest.raises(ValueError, match="NaN"):
        asj.sweep(observables, {"rate": [np.nan], "gamma_t1": [1.0]})


def test_phase_diagram_figure(tmp_path):
    import xarray as xr

    from activesolid_jax.plotting import plot_phase_diagram

    ds = xr.Dataset({"aspect": (("gamma_t1", "rate"), np.arange(6.0).reshape(2, 3))},
                    coords={"gamma_t1": [0.0, 1.0], "rate": [0.1, 0.2, 0.3]})
    path = tmp_path / "phase.png"
    plot_phase_diagram(ds, "aspect", path, x="rate", y="gamma_t1", label="final aspect ratio")
    from PIL import Image

    img = np.asarray(Image.open(path))
    assert img.shape[0] > 300 and img.shape[1] > 400 and img.std() > 10
    with pytest.raises(KeyError, match="nope"):
        plot_phase_diagram(ds, "nope")


SHARDED = textwrap.dedent(
    """
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    assert len(jax.devices()) == 4, jax.devices()
    import activesolid_jax as asj
    import tests.test_sweep as ts
    params = {"rate": [0.1, 0.3, 0.5], "gamma_t1": [0.0, 0.5, 1.0, 2.0]}  # 12 samples: 3 per device
    ts.TRACES.clear()
    sharded = asj.sweep(ts.observables, params, progress=False)
    assert sharded.attrs["n_devices"] == 4 and len(ts.TRACES) == 1, ts.TRACES
    single = asj.sweep(ts.observables, params, devices=jax.devices()[:1], progress=False)
    for k in ("aspect_ratio", "anisotropy", "periods"):
        np.testing.assert_allclose(sharded[k].values, single[k].values, rtol=1e-13, atol=1e-15)
    # uneven batch (padded to a multiple of 4 devices)
    odd = asj.sweep(ts.observables, {"rate": [0.2, 0.4, 0.6], "gamma_t1": [1.0]}, progress=False)
    ref = asj.sweep(ts.observables, {"rate": [0.2, 0.4, 0.6], "gamma_t1": [1.0]}, devices=jax.devices()[:1],
                    progress=False)
    np.testing.assert_allclose(odd["anisotropy"].values, ref["anisotropy"].values, rtol=1e-13)
    print("SHARDED-OK")
    """
)


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_sharded_sweep_on_four_fake_cpu_devices_matches_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", SHARDED], cwd=root, env=env, capture_output=True, text=True,
                         timeout=900)
    assert "SHARDED-OK" in out.stdout, out.stdout + out.stderr


@pytest.mark.slow  # long: runs in CI's slow phase (README: the default suite stays short)
def test_vmapped_disk_sweep_with_t1s_and_force_balance_runs_on_cpu():
    """Formerly hung XLA:CPU (dense LU solves inside the vmapped ODE loop); now one batched
    program. T1s relax the tension anisotropy: it falls as γ_T1 grows."""
    import equinox as eqx

    from activesolid_jax._dynamics.examples import convergent_extension

    grid = asj.DiskGrid(8, 16)

    def obs(p):
        g0, a0, model = convergent_extension(grid, rate=0.5, gamma_t1=1.0, mechanics=True)
        model = eqx.tree_at(lambda m: m.gamma_t1, model, p["gamma_t1"])
        g, a = asj.integrate(grid, g0, a0, model=model, ts=jnp.array([0.0, 0.5]), rtol=1e-6, atol=1e-8)
        f = asj.derive_fields(grid, model, 0.5, g[-1], a[-1])
        return {"anisotropy": jnp.max(jnp.abs(f.mu_zeta_z)), "ok": f.ok.astype(float)}

    ds = asj.sweep(obs, {"gamma_t1": np.array([0.5, 1.0, 2.0, 4.0])}, inner="vmap", progress=False)
    assert np.all(ds["ok"].values == 1.0)
    an = ds["anisotropy"].values
    assert np.all(np.isfinite(an)) and np.all(np.diff(an) < 0), an
