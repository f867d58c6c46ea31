"""Plot functions render to PNG with Agg: image-level checks (non-empty, expected size)."""

import jax.numpy as jnp
import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib import animation

import activesolid_jax as asj
from activesolid_jax import plotting


@pytest.fixture(scope="module")
def trajectories():
    out = {}
    for name, grid in (("torus", asj.PeriodicGrid(8)), ("disk", asj.DiskGrid(8, 16))):
        eye = jnp.broadcast_to(jnp.eye(2), grid.shape + (2, 2))
        model = asj.ActiveSolid(m=asj.rate_from_complex(0.4 + 0.2 * grid.xi.real + 0j, 0.1), gamma_t1=1.0,
                                mechanics=False)
        out[name] = asj.simulate(grid, eye, model=model, ts=[0.0, 0.25, 0.5], progress=False)
    return out


def _check_png(path, min_h, min_w):
    img = mpimg.imread(path)
    assert img.shape[0] >= min_h and img.shape[1] >= min_w, img.shape
    assert img[..., :3].std() > 0.02  # not blank
    return img


@pytest.mark.parametrize("name", ["torus", "disk"])
def test_state_panel_and_overview(trajectories, tmp_path, name):
    tr = trajectories[name]
    plotting.plot_state(tr, tmp_path / "state.png")
    _check_png(tmp_path / "state.png", 700, 1500)  # 17 x 8.2 in at 100 dpi
    plotting.plot_trajectory(tr, tmp_path / "traj.png")
    _check_png(tmp_path / "traj.png", 400, 1300)
    plotting.animate_boundary(tr, tmp_path / "anim.gif")
    assert (tmp_path / "anim.gif").stat().st_size > 1000


def test_individual_plot_functions(trajectories, tmp_path):
    tr = trajectories["disk"]
    from matplotlib.figure import Figure

    fig = Figure(figsize=(16, 4))
    axes = fig.subplots(1, 4)
    plotting.plot_nematic(axes[0], tr.w[-1], tr.mu_zeta_z[-1])
    plotting.plot_scalar_field(axes[1], tr.w[-1], tr.pressure[-1], label="pressure p / p0")
    plotting.plot_velocity(axes[2], tr.w[-1], plotting.trajectory_velocity(tr, 2))
    plotting.plot_stress_crosses(axes[3], tr.w[-1], jnp.broadcast_to(jnp.diag(jnp.array([1.0, -0.5])),
                                                                      tr.grid.shape + (2, 2)))
    fig.savefig(tmp_path / "panels.png", dpi=100)
    _check_png(tmp_path / "panels.png", 400, 1600)
    assert len(axes[0].lines) > 10 and len(fig.axes) == 6  # bars drawn; two colour bars added
    b = np.asarray(asj.upsample_closed_curve(tr.boundary[-1], 128))
    plotting.plot_design(b, np.asarray(asj.ellipse_curve(1.5)), tmp_path / "design.png", title="t")
    _check_png(tmp_path / "design.png", 400, 500)


def test_importing_plotting_leaves_the_backend_alone():
    import subprocess
    import sys

    # no pyplot, and the backend still unresolved (rcParams' backend untouched)
    code = ("import sys, matplotlib; before = dict.__getitem__(matplotlib.rcParams, 'backend'); "
            "import activesolid_jax.plotting; assert 'matplotlib.pyplot' not in sys.modules; "
            "assert dict.__getitem__(matplotlib.rcParams, 'backend') is before")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_mp4_needs_ffmpeg(trajectories, tmp_path):
    path = tmp_path / "anim.mp4"
    if animation.FFMpegWriter.isAvailable():
        plotting.animate_boundary(trajectories["torus"], path)
        assert path.stat().st_size > 1000
    else:
        with pytest.raises(RuntimeError, match="ffmpeg"):
            plotting.animate_boundary(trajectories["torus"], path)


def test_piv_arrows_are_decimated_to_a_readable_density(tmp_path):
    """A PIV figure of tens of thousands of vectors shows at most about 24² arrows, one per
    cell of a grid over the field (57k arrows were a solid blob), and says how many it shows."""
    from activesolid_jax.plotting import decimate_points, plot_velocity_inference

    rng = np.random.default_rng(0)
    p = rng.uniform(0, 300, 57_000) + 1j * rng.uniform(0, 200, 57_000)
    keep = decimate_points(p)
    assert 400 < keep.size <= 24 * 24 and np.all(np.diff(keep) > 0)
    assert decimate_points(p[:100]).size == 100  # a sparse field is drawn whole
    n = 20_000
    pts = p[:n]
    obs = np.stack([0.01 * pts, 0.02 * pts])
    nodes = np.linspace(0, 300, 4)[:, None] + 1j * np.linspace(0, 200, 4)[None, :]
    m = np.broadcast_to(np.diag([0.1, -0.1]), nodes.shape + (2, 2))
    plot_velocity_inference(pts, (obs, 0.9 * obs, np.ones((2, n), bool), np.abs(0.1 * obs)),
                            (nodes, m, 0.1 * np.abs(m), [0.0, 1.0]), tmp_path / "piv.png",
                            units=("um", "um/min", "1/min"))
    assert (tmp_path / "piv.png").stat().st_size > 10_000
