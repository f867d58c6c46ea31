"""Matplotlib figures of statics, dynamics, design and sweep results, written to files.

Figures are built with ``matplotlib.figure.Figure`` directly (not ``pyplot``), so importing or
using this module neither selects a backend nor opens windows; the caller's matplotlib set-up
is left alone.

Public functions: meshes (`plot_mesh`, `plot_disk_mesh`), principal-stress crosses
(`plot_stress_crosses`), tension-anisotropy nematic bars (`plot_nematic`), scalar colour
maps with labelled colour bars (`plot_scalar_field`: pressure, curvature, density),
velocity arrows (`plot_velocity`), whole-state panels (`plot_state`: z, ζ and w side by
side plus the fields; `plot_trajectory`, `plot_statics`, `plot_disk_statics`), the
convergent-extension summary, design results (`plot_design`), phase diagrams
(`plot_phase_diagram`) and animations to GIF (pillow) or MP4 (ffmpeg, when present)
(`animate_boundary`).

This module sits at the edge of the package; the physics never imports it.
"""

from __future__ import annotations

import matplotlib
import numpy as np
from matplotlib.figure import Figure


def _subplots(*args, figsize=None, **kwargs):
    """``(fig, axes)`` of a pyplot-free figure (see the module docstring)."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)


def plot_mesh(ax, positions, *, stride: int = 1, color="k", lw=0.5):
    """Draw the deformed Lagrangian mesh given complex node positions (periodic images not drawn)."""
    p = np.asarray(positions)[::stride, ::stride]
    for row in p:
        ax.plot(row.real, row.imag, color=color, lw=lw)
    for col in p.T:
        ax.plot(col.real, col.imag, color=color, lw=lw)
    ax.set_aspect("equal")


def plot_statics(z_positions, w_positions, pressure, total_stress, path, *, p0=1.0, stride=2):
    """Reference ``z`` and physical ``w`` configurations, pressure and shear-stress maps; saved to `path`."""
    fig, axes = _subplots(1, 3, figsize=(13, 4.2))
    plot_mesh(axes[0], z_positions, stride=stride, color="tab:blue")
    axes[0].set_title("isothermal reference z")
    w = np.asarray(w_positions)
    im = axes[1].scatter(w.real.ravel(), w.imag.ravel(), c=np.asarray(pressure).ravel() / p0, s=6, cmap="viridis")
    plot_mesh(axes[1], w_positions, stride=stride, color="0.3", lw=0.3)
    fig.colorbar(im, ax=axes[1], label="pressure p / p0")
    axes[1].set_title("physical configuration w")
    st = np.asarray(total_stress)
    dev = np.sqrt(((st[..., 0, 0] - st[..., 1, 1]) / 2) ** 2 + st[..., 0, 1] ** 2) / p0
    im2 = axes[2].imshow(dev.T, origin="lower", cmap="magma")
    fig.colorbar(im2, ax=axes[2], label="max shear stress / p0")
    axes[2].set_title("residual shear stress (Lagrangian grid)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_disk_mesh(ax, positions, *, ring_stride: int = 1, spoke_stride: int = 2, color="k", lw=0.5):
    """Draw the image of the Lagrangian polar mesh (rings and spokes) and the tissue boundary.

    `positions` are complex node positions on a :class:`DiskGrid` (axis 0 radial, ring 0
    the boundary); rings are closed, spokes run through the centre.
    """
    p = np.asarray(positions)
    for row in p[::ring_stride]:
        ring = np.append(row, row[0])
        ax.plot(ring.real, ring.imag, color=color, lw=lw)
    nt = p.shape[1]
    for k in range(0, nt // 2, spoke_stride):
        spoke = np.concatenate([p[:, k], p[::-1, k + nt // 2]])
        ax.plot(spoke.real, spoke.imag, color=color, lw=lw)
    b = np.append(p[0], p[0, 0])
    ax.plot(b.real, b.imag, color=color, lw=2 * lw + 0.5)
    ax.set_aspect("equal")


def plot_stress_crosses(ax, positions, stress, *, stride: int = 2, scale: float | None = None):
    """Principal-stress crosses of a symmetric tensor field at the nodes (red: tension, blue: compression)."""
    p = np.asarray(positions)[::stride, ::stride].ravel()
    s = np.asarray(stress)[::stride, ::stride].reshape(-1, 2, 2)
    vals, vecs = np.linalg.eigh(s)
    if scale is None:
        span = np.ptp(p.real) + np.ptp(p.imag)
        scale = 0.04 * span / max(np.max(np.abs(vals)), 1e-300)
    for pos, lam, vec in zip(p, vals, vecs):
        for j in range(2):
            d = 0.5 * scale * lam[j] * (vec[0, j] + 1j * vec[1, j])
            ax.plot([pos.real - d.real, pos.real + d.real], [pos.imag - d.imag, pos.imag + d.imag],
                    color="tab:red" if lam[j] > 0 else "tab:blue", lw=1.0)
    ax.set_aspect("equal")


def plot_disk_statics(z_positions, w_positions, pressure, total_stress, path, *, p0=1.0):
    """Reference ``z``, physical ``w`` coloured by pressure, and total-stress crosses; saved to `path`."""
    fig, axes = _subplots(1, 3, figsize=(13, 4.4))
    plot_disk_mesh(axes[0], z_positions, color="tab:blue")
    axes[0].set_title("isothermal reference z (natural BCs)")
    w = np.asarray(w_positions)
    im = axes[1].scatter(w.real.ravel(), w.imag.ravel(), c=np.asarray(pressure).ravel() / p0, s=8, cmap="viridis")
    plot_disk_mesh(axes[1], w_positions, color="0.4", lw=0.3)
    fig.colorbar(im, ax=axes[1], label="pressure p / p0")
    axes[1].set_title("physical configuration w")
    plot_disk_mesh(axes[2], w_positions, color="0.8", lw=0.3)
    plot_stress_crosses(axes[2], w_positions, np.asarray(total_stress) / p0)
    axes[2].set_title("total stress σ - pI (red: tension)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_convergent_extension(traj_t1, traj_no, path, *, labels=("with T1s", "without T1s")):
    """Shape sequence, aspect ratio against time and tension anisotropy of two disk runs; saved to `path`."""
    from activesolid_jax import shape_aspect_ratio

    fig, axes = _subplots(1, 3, figsize=(14, 4.3))
    ts = np.asarray(traj_t1.ts)
    cmap = matplotlib.colormaps.get_cmap("viridis")
    plot_disk_mesh(axes[0], traj_t1.w[-1], color="0.8", lw=0.3, spoke_stride=4)
    for k, t in enumerate(ts):
        b = np.asarray(traj_t1.w[k][0])
        b = np.append(b, b[0])
        axes[0].plot(b.real, b.imag, color=cmap(0.9 * k / max(len(ts) - 1, 1)), lw=1.5, label=f"t = {t:.2g}")
    axes[0].set_title("tissue boundary over time (" + labels[0] + ")")
    axes[0].legend(fontsize=7, loc="upper right")
    for tr, lab, style in ((traj_t1, labels[0], "-"), (traj_no, labels[1], "--")):
        t = np.asarray(tr.ts)
        ar = [shape_aspect_ratio(np.asarray(tr.w[k][0])) for k in range(t.size)]
        axes[1].plot(t, ar, style, marker="o", label=lab)
        mu = np.max(np.abs(np.asarray(tr.mu_zeta_z)), axis=(1, 2))
        axes[2].plot(t, mu, style, marker="o", label=lab)
    axes[1].set_xlabel("time (1/rate units)")
    axes[1].set_ylabel("aspect ratio")
    axes[1].legend()
    axes[2].set_xlabel("time (1/rate units)")
    axes[2].set_ylabel("max |μ_ζ|z| (tension anisotropy)")
    axes[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def animate_boundary(traj, path, *, fps: int = 4):
    """Animate the deformed mesh over the saved times to a GIF (pillow) or, for ``.mp4``,
    ffmpeg (raises ``RuntimeError`` when ffmpeg is not installed)."""
    from matplotlib import animation

    if str(path).endswith(".mp4") and not animation.FFMpegWriter.isAvailable():
        raise RuntimeError("MP4 output needs ffmpeg on the PATH; write a .gif instead")
    fig, ax = _subplots(figsize=(4.5, 4.5))
    w = np.asarray(traj.w)
    lo = np.array([w.real.min(), w.imag.min()])
    hi = np.array([w.real.max(), w.imag.max()])
    pad = 0.05 * float(np.max(hi - lo))

    def frame(k):
        ax.clear()
        _draw_mesh(ax, traj.grid, w[k], color="tab:blue", lw=0.4)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_title(f"t = {float(traj.ts[k]):.3g}")

    anim = animation.FuncAnimation(fig, frame, frames=w.shape[0])
    writer = animation.FFMpegWriter(fps=fps) if str(path).endswith(".mp4") else animation.PillowWriter(fps=fps)
    anim.save(path, writer=writer)


def plot_phase_diagram(ds, var: str, path=None, *, x: str | None = None, y: str | None = None, ax=None,
                       label: str | None = None, cmap: str = "viridis"):
    """Colour map of the sweep observable `var` over two swept parameters `x`, `y` (an
    ``xarray.Dataset`` from :func:`activesolid_jax.sweep`), e.g. the final aspect ratio
    against ``gamma_t1`` and the drive amplitude. Saved to `path` when given."""
    if var not in ds:
        raise KeyError(f"`var` {var!r} is not in the dataset (variables: {list(ds.data_vars)})")
    da = ds[var]
    dims = list(da.dims)
    x = dims[1] if x is None else x
    y = dims[0] if y is None else y
    if len(dims) != 2 or set(dims) != {x, y}:
        raise ValueError(f"`{var}` must be a 2-D function of ({x!r}, {y!r}), it has dimensions {dims}")
    own = ax is None
    if own:
        fig, ax = _subplots(figsize=(5.2, 4.2))
    else:
        fig = ax.figure
    vals = np.asarray(da.transpose(y, x))
    im = ax.pcolormesh(np.asarray(ds[x]), np.asarray(ds[y]), vals, shading="nearest", cmap=cmap)
    fig.colorbar(im, ax=ax, label=label or var)
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    if path is not None:
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    return fig


def plot_trajectory(traj, path):
    """Overview of a saved or fresh trajectory: the physical configuration at the first and
    last saved times, and the tension anisotropy ``|μ_ζ|z|`` and pressure at the end."""
    w = np.asarray(traj.w)
    fig, axes = _subplots(1, 3, figsize=(13, 4.2))
    for k, color in ((0, "0.6"), (-1, "tab:blue")):
        _draw_mesh(axes[0], traj.grid, w[k], color=color, lw=0.4)
    axes[0].set_title(f"w at t = {float(traj.ts[0]):.3g} (grey) and t = {float(traj.ts[-1]):.3g} (blue)")
    axes[0].set_xlabel("x (ξ units)")
    axes[0].set_ylabel("y")
    for ax, field, label, cmap in ((axes[1], np.abs(np.asarray(traj.mu_zeta_z[-1])), "tension anisotropy |μ_ζ|z|",
                                    "viridis"),
                                   (axes[2], np.asarray(traj.pressure[-1]) / 1.0, "pressure p / p0", "magma")):
        im = ax.scatter(w[-1].real.ravel(), w[-1].imag.ravel(), c=field.ravel(), s=8, cmap=cmap)
        fig.colorbar(im, ax=ax, label=label)
        ax.set_aspect("equal")
        ax.set_title(label + " (final)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_design(boundary, target, path, *, rigid: bool = False, losses=None, title: str = "", drive=None,
                rate_unit: str = "1/time"):
    """Designed boundary against the target (aligned by the best rigid motion when `rigid`,
    as in ``boundary_loss(..., rigid=True)``), or the loss history when `boundary` is None;
    with `drive` ``(m, nodes)`` (``m`` ``(*grid, 2, 2)`` the designed drive, `nodes` the
    complex labels), a second panel maps the drive: its trace-free part as a nematic,
    coloured by its magnitude, over the Lagrangian labels."""
    m, nodes = (None, None) if drive is None else drive
    if m is not None:
        fig, (ax, ax_m) = _subplots(1, 2, figsize=(10.4, 4.6))
        mm = np.asarray(m)
        shear = 0.5 * (mm[..., 0, 0] - mm[..., 1, 1]) + 1j * mm[..., 0, 1]
        mag, ang = np.abs(shear), 0.5 * np.angle(shear)
        nd = np.asarray(nodes)
        q = ax_m.quiver(nd.real, nd.imag, mag * np.cos(ang), mag * np.sin(ang), mag, headwidth=0, headlength=0,
                        headaxislength=0, pivot="middle", cmap="magma")
        fig.colorbar(q, ax=ax_m, label=f"|trace-free m| [{rate_unit}]")
        ax_m.set_aspect("equal")
        ax_m.set_xlabel("ξ_x (labels)")
        ax_m.set_ylabel("ξ_y")
        ax_m.set_title("designed drive m at t = 0 (principal axis)", fontsize=9)
    else:
        fig, ax = _subplots(figsize=(5.2, 4.6))
    if boundary is not None:
        b, t = np.asarray(boundary), np.asarray(target)
        if rigid:
            from activesolid_jax import rigid_align

            b, t = (np.asarray(x) for x in rigid_align(b, t))
        ax.plot(np.append(t.real, t.real[0]), np.append(t.imag, t.imag[0]), "k--", lw=1.5, label="target")
        ax.plot(np.append(b.real, b.real[0]), np.append(b.imag, b.imag[0]), color="tab:red", lw=1.2,
                label="designed tissue at T")
        ax.set_aspect("equal")
        ax.set_xlabel("x (ξ units)")
        ax.set_ylabel("y")
        ax.legend(loc="best", fontsize=8)
    else:
        ax.semilogy(np.asarray(losses))
        ax.set_xlabel("iteration")
        ax.set_ylabel("loss")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _draw_mesh(ax, grid, positions, *, color="k", lw=0.5, stride: int = 1):
    """The image of `grid`'s mesh under node positions `positions`, and its rims drawn thick
    (``grid.mesh_lines``, ``grid.rim_lines``: any domain)."""
    for line in grid.mesh_lines(positions, stride):
        ax.plot(line.real, line.imag, color=color, lw=lw)
    for line in grid.rim_lines(positions):
        ax.plot(line.real, line.imag, color=color, lw=2 * lw + 0.5)
    ax.set_aspect("equal")


def plot_nematic(ax, positions, mu, *, stride: int = 2, scale: float | None = None, color="tab:green"):
    """Tension-anisotropy nematic bars: at each node a bar along the axis of largest
    tension, of length ``∝ |μ|`` (``μ`` a Beltrami coefficient such as ``mu_zeta_z``; the
    director angle is ``arg(μ)/2``, headless)."""
    p = np.asarray(positions)[::stride, ::stride].ravel()
    m = np.asarray(mu)[::stride, ::stride].ravel()
    if scale is None:
        span = np.ptp(p.real) + np.ptp(p.imag)
        scale = 0.05 * span / max(np.max(np.abs(m)), 1e-300)
    d = 0.5 * scale * np.abs(m) * np.exp(0.5j * np.angle(m))
    for pos, dd in zip(p, d):
        ax.plot([pos.real - dd.real, pos.real + dd.real], [pos.imag - dd.imag, pos.imag + dd.imag], color=color,
                lw=1.4, solid_capstyle="round")
    ax.set_aspect("equal")


def plot_scalar_field(ax, positions, field, *, label: str, cmap: str = "viridis", s: float = 10):
    """A scalar field (pressure, curvature, density, ...) at the deformed node positions,
    with a colour bar labelled `label` (include the units, e.g. ``"pressure p / p0"``)."""
    p = np.asarray(positions).ravel()
    im = ax.scatter(p.real, p.imag, c=np.asarray(field).ravel(), s=s, cmap=cmap)
    ax.figure.colorbar(im, ax=ax, label=label)
    ax.set_aspect("equal")
    return im


def plot_velocity(ax, positions, velocity, *, stride: int = 1, color="k", label: str = "speed (length/time)"):
    """The velocity field (complex ``ẇ`` at the nodes) as arrows coloured by speed."""
    p = np.asarray(positions)[::stride, ::stride].ravel()
    v = np.asarray(velocity)[::stride, ::stride].ravel()
    q = ax.quiver(p.real, p.imag, v.real, v.imag, np.abs(v), cmap="plasma", angles="xy")
    ax.figure.colorbar(q, ax=ax, label=label)
    ax.set_aspect("equal")
    return q


def trajectory_velocity(traj, k: int):
    """Central-difference physical velocity ``ẇ`` at saved index `k` (one-sided at the ends)."""
    w, ts = np.asarray(traj.w), np.asarray(traj.ts)
    lo, hi = max(k - 1, 0), min(k + 1, ts.size - 1)
    return (w[hi] - w[lo]) / (ts[hi] - ts[lo])


def plot_state(traj, path, *, index: int = -1, p0: float = 1.0):
    """The reference ``z``, adjacency ``ζ`` and physical ``w`` configurations side by side,
    then tension-anisotropy bars, pressure, curvature, cell density and the velocity field,
    at saved time `index` of a trajectory (disk or torus). Saved to `path`."""
    k = index % int(np.asarray(traj.ts).size)
    fig, axes = _subplots(2, 4, figsize=(17, 8.2))
    for ax, name, color in zip(axes[0, :3], ("z", "zeta", "w"), ("tab:blue", "tab:orange", "k")):
        _draw_mesh(ax, traj.grid, getattr(traj, name)[k], color=color, lw=0.4)
        ax.set_title({"z": "tension reference z\n(isothermal for the tension metric g: stress-free)",
                      "zeta": "adjacency reference ζ\n(isothermal for the adjacency metric a: the cells' topology)",
                      "w": "physical configuration w\n(force balance)"}[name], fontsize=9)
        ax.set_xlabel("x (ξ units)")
    w = np.asarray(traj.w[k])
    _draw_mesh(axes[0, 3], traj.grid, w, color="0.8", lw=0.3)
    plot_nematic(axes[0, 3], w, np.asarray(traj.mu_zeta_z[k]))
    axes[0, 3].set_title("tension anisotropy μ_ζ|z: the Beltrami coefficient\nof ζ relative to z (bar length |μ|, "
                         "along its axis)", fontsize=9)
    plot_scalar_field(axes[1, 0], w, np.asarray(traj.pressure[k]) / p0, label="pressure p / p0")
    plot_scalar_field(axes[1, 1], w, np.asarray(traj.curvature[k]), label="curvature K_g (1/length²)",
                      cmap="coolwarm")
    plot_scalar_field(axes[1, 2], w, np.asarray(traj.density[k]), label="cell density n / n0", cmap="cividis")
    if np.asarray(traj.ts).size > 1:
        plot_velocity(axes[1, 3], w, trajectory_velocity(traj, k), stride=2)
    axes[1, 3].set_title("velocity ẇ")
    fig.suptitle(f"t = {float(np.asarray(traj.ts)[k]):.3g}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_inference(tracks, field, path, *, units=("", "", ""), outline=None, held_out=None, holdout=None):
    """Three panels of an ``activesolid infer`` result, in the data's units.

    1. The tracks as displacement arrows from each track's first observation to its last,
       observed (black) and predicted (orange; dashed for the held-out tracks of a
       predictive check), magnified by a stated factor so that they can be compared; the
       tissue outline (`outline`, complex vertices) and the grid's node cloud behind them.
    2. The inferred tension-rate nematic (the principal axis of the trace-free part of `m`
       at the nodes, length ∝ its magnitude) coloured by its standard deviation.
    3. The residual magnitude against time (median and 90th percentile of the fitted
       tracks; the held-out tracks' median when there are any, with the `holdout` summary).

    `tracks`: ``(observed, predicted, mask, residual)``, each ``(n_tracks, n_frames)``;
    `field`: ``(nodes, m, m_std, times)``: the complex node positions of the grid in the data's
    frame, `m` and `m_std` ``(*grid, 2, 2)`` at one time, and the frame times; `units`:
    ``(length, rate, time)`` unit labels; `held_out`: ``(n_tracks,)`` bool or None."""
    (observed, predicted, mask, residual), (nodes, m, m_std, times) = tracks, field
    length_unit, rate_unit, time_unit = units
    fig, axes = _subplots(1, 3, figsize=(16, 5.0))
    ax = axes[0]
    obs, pred, mask = np.asarray(observed), np.asarray(predicted), np.asarray(mask, bool)
    held = np.zeros(obs.shape[0], bool) if held_out is None else np.asarray(held_out, bool)
    first = np.argmax(mask, axis=1)
    last = mask.shape[1] - 1 - np.argmax(mask[:, ::-1], axis=1)
    rows = np.arange(obs.shape[0])
    x0, x1 = obs[rows, first], obs[rows, last]
    p0, p1 = pred[rows, first], pred[rows, last]
    d_obs, d_pred = x1 - x0, p1 - p0
    nodes_ = np.asarray(nodes)
    size = float(np.ptp(nodes_.real)) if nodes_.size else 1.0
    typical = float(np.nanmedian(np.abs(d_obs))) if np.any(np.isfinite(d_obs)) else 0.0
    mag = 1.0 if typical <= 0 else 10 ** np.floor(np.log10(0.06 * size / typical))
    if outline is not None:
        ol = np.asarray(outline)
        ax.fill(ol.real, ol.imag, color="0.93", zorder=0)
        ax.plot(np.r_[ol.real, ol.real[:1]], np.r_[ol.imag, ol.imag[:1]], "-", color="0.4", lw=1.0, label="outline")
    ax.plot(nodes_.real.ravel(), nodes_.imag.ravel(), ".", color="0.75", ms=1.5, zorder=1)
    kw = dict(angles="xy", scale_units="xy", scale=1.0 / mag, width=0.003)
    ax.quiver(x0.real, x0.imag, d_obs.real, d_obs.imag, color="k", label="observed", zorder=3,
              **{**kw, "width": 0.0065})
    fit = ~held
    ax.quiver(x0.real[fit], x0.imag[fit], d_pred.real[fit], d_pred.imag[fit], color="tab:orange", alpha=0.8,
              label="predicted", zorder=4, **kw)
    if held.any():
        ax.quiver(x0.real[held], x0.imag[held], d_pred.real[held], d_pred.imag[held], color="tab:purple",
                  alpha=0.9, label="predicted, held out", zorder=4, **kw)
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"displacement, first to last observation (x{mag:g})", fontsize=10)
    ax.set_xlabel(f"x [{length_unit}]")
    ax.set_ylabel(f"y [{length_unit}]")
    _nematic_panel(fig, axes[1], nodes, m, m_std, rate_unit)
    axes[1].set_xlabel(f"x [{length_unit}]")
    axes[1].set_ylabel(f"y [{length_unit}]")
    res = np.asarray(residual, float)
    _residual_panel(axes[2], times, res[~held], f"|residual| [{length_unit}]", time_unit=time_unit)
    if held.any():
        ok = np.any(np.isfinite(res[held]), axis=0)
        axes[2].plot(np.asarray(times)[ok], np.nanmedian(res[held][:, ok], axis=0), "^:", color="tab:purple",
                     label="held out, median")
        axes[2].legend()
    if holdout:
        lu = length_unit
        axes[2].set_title(f"held-out error {holdout[f'rms_prediction_error_{lu}']:.3g} {lu} = "
                          f"{holdout['error_over_noise']:.2f} x noise, {holdout['error_over_baseline']:.2g} x no-drive",
                          fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_velocity_inference(points, vectors, field, path, *, units=("", "", "")):
    """Three panels of an ``activesolid infer`` result on PIV data, in the data's units: the
    observed (black) and predicted (blue) velocity vectors at the last observed frame; the
    inferred tension-rate nematic coloured by its standard deviation (as
    :func:`plot_inference`); and the residual magnitude against time.

    `points`: ``(n_points,)`` complex; `vectors`: ``(observed, predicted, mask, residual)``,
    each ``(n_frames, n_points)``; `field` ``(nodes, m, m_std, times)`` as :func:`plot_inference`;
    `units`: ``(length, velocity, rate)`` unit labels."""
    (observed, predicted, mask, residual), (nodes, m, m_std, times) = vectors, field
    length_unit, velocity_unit, rate_unit = units
    fig, axes = _subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    mask = np.asarray(mask, bool)
    k = int(np.flatnonzero(mask.any(axis=1))[-1])
    p, o, q = np.asarray(points)[mask[k]], np.asarray(observed)[k, mask[k]], np.asarray(predicted)[k, mask[k]]
    keep = decimate_points(p)  # a readable density of arrows (57k arrows were a solid blob)
    shown = f", {keep.size} of {p.size} vectors" if keep.size < p.size else ""
    p, o, q = p[keep], o[keep], q[keep]
    scale = np.max(np.abs(o)) if o.size else 1.0
    kw = dict(angles="xy", scale_units="xy", scale=scale / (0.08 * np.ptp(p.real) + 1e-300), width=0.004)
    ax.quiver(p.real, p.imag, o.real, o.imag, color="k", label="observed", **kw)
    ax.quiver(p.real, p.imag, q.real, q.imag, color="tab:blue", alpha=0.7, label="predicted", **kw)
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"velocity at t = {np.asarray(times)[k]:.3g} [{velocity_unit}]{shown}", fontsize=10)
    ax.set_xlabel(f"x [{length_unit}]")
    ax.set_ylabel(f"y [{length_unit}]")
    _nematic_panel(fig, axes[1], nodes, m, m_std, rate_unit)
    _residual_panel(axes[2], times, np.asarray(residual).T, f"|residual| [{velocity_unit}]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def decimate_points(points, per_side: int = 24) -> np.ndarray:
    """Indices of at most about ``per_side²`` of `points` (complex) for a quiver plot: the
    first point in each cell of a ``per_side × per_side`` grid over their bounding box (all
    of them when there are fewer)."""
    p = np.asarray(points).ravel()
    if p.size <= per_side * per_side:
        return np.arange(p.size)
    lo = np.array([p.real.min(), p.imag.min()])
    span = np.maximum(np.array([np.ptp(p.real), np.ptp(p.imag)]), 1e-300)
    ij = np.minimum((np.stack([p.real, p.imag], -1) - lo) / span * per_side, per_side - 1).astype(int)
    _, first = np.unique(ij[:, 0] * per_side + ij[:, 1], return_index=True)
    return np.sort(first)


def _nematic_panel(fig, ax, nodes, m, m_std, rate_unit):
    m = np.asarray(m)
    shear = 0.5 * (m[..., 0, 0] - m[..., 1, 1]) + 1j * m[..., 0, 1]
    mag = np.abs(shear)
    ang = 0.5 * np.angle(shear)
    std = np.sqrt(0.5 * (np.asarray(m_std)[..., 0, 0] ** 2 + np.asarray(m_std)[..., 1, 1] ** 2)
                  + np.asarray(m_std)[..., 0, 1] ** 2)
    nodes = np.asarray(nodes)
    q = ax.quiver(nodes.real, nodes.imag, mag * np.cos(ang), mag * np.sin(ang), std, headwidth=0, headlength=0,
                  headaxislength=0, pivot="middle", cmap="viridis")
    fig.colorbar(q, ax=ax, label=f"std of m [{rate_unit}]")
    ax.set_aspect("equal")
    ax.set_title(f"inferred tension-rate nematic (final frame, {rate_unit})\nbars: the shear part of m = g⁻¹∂t g, "
                 "length its magnitude, along its axis of extension", fontsize=9)


def _residual_panel(ax, times, residual, ylabel, time_unit=""):
    """Median and 90th percentile of `residual` ``(n_items, n_frames)`` against time."""
    res = np.asarray(residual)
    ok = np.any(np.isfinite(res), axis=0)
    t = np.asarray(times)[ok]
    ax.plot(t, np.nanmedian(res[:, ok], axis=0), "o-", label="median")
    ax.plot(t, np.nanpercentile(res[:, ok], 90, axis=0), "s--", label="90th percentile")
    ax.set_xlabel(f"time [{time_unit}]" if time_unit else "time")
    ax.set_ylabel(ylabel)
    ax.legend()
    ax.set_title("residuals against time")


def plot_cells(ax, tiling, vertices, box, tensions=None, *, cmap: str = "viridis", lw: float = 1.2,
               colorbar: bool = True, fill=None):
    """Draw a cell tiling (``activesolid_jax.cells``): each cell as a polygon (filled with
    `fill`, a value per cell such as its area, or a light grey), and each interface as a
    segment coloured by its tension ``τ`` (units of ``p0``; black when `tensions` is None).
    The box's periodic images are not drawn. Returns the interfaces' ``LineCollection``."""
    from matplotlib.collections import LineCollection, PolyCollection

    from .cells import interface_vectors
    from .cells._mechanics import _corners

    r = np.asarray(vertices)
    polys = np.asarray(_corners(tiling, r, np.asarray(box)))  # (C, K, 2), padded corners repeat
    pc = PolyCollection(list(polys), closed=True, edgecolors="none",
                        facecolors="0.92" if fill is None else None, zorder=1)
    if fill is not None:
        pc.set_array(np.asarray(fill))
        pc.set_cmap("Blues")
    ax.add_collection(pc)
    d = np.asarray(interface_vectors(tiling, vertices, box))
    a = r[np.asarray(tiling.edges)[:, 0]]
    segs = np.stack([a, a + d], axis=1)
    if tensions is None:
        lc = LineCollection(segs, colors="k", linewidths=lw, zorder=2)
    else:
        lc = LineCollection(segs, array=np.asarray(tensions), cmap=cmap, linewidths=lw, zorder=2)
    ax.add_collection(lc)
    ax.autoscale_view()
    ax.set_aspect("equal")
    ax.set_xlabel("x (tissue length units)")
    ax.set_ylabel("y")
    if colorbar and tensions is not None:
        ax.figure.colorbar(lc, ax=ax, label="interface tension τ / p0")
    return lc


def plot_cell_trajectory(traj, path, *, tensions=None, continuum_times=None, continuum_aspect=None):
    """A cell run (``activesolid_jax.cells.simulate``) in two panels, written to `path`: the
    tiling at the last saved time (coloured by `tensions` ``(E,)`` when given, the interfaces'
    tensions at that time) with each T1 event marked where its new interface formed, coloured
    by its time; and the T1 count and the aspect ratio over time (``traj.aspect_ratio()``: of the
    periods on the torus, of the rim on the disk), with the continuum's (`continuum_times`, `continuum_aspect`) when given.
    Returns the figure (its T1 axis has integer ticks from 0)."""
    fig, (ax0, ax1) = _subplots(1, 2, figsize=(11, 4.5))
    tiling, r, box = traj.tiling, traj.vertices[-1], np.asarray(traj.boxes[-1])
    plot_cells(ax0, tiling, r, box, tensions)  # the polygons; interfaces coloured by tension when given
    if traj.t1_events:
        c = np.asarray(traj.centroids[-1])
        pts, ts = [], []
        for t, _, (k, l) in traj.t1_events:
            d = traj.displacement(c[l] - c[k], box)  # the nearest periodic image of cell l on a periodic cell
            pts.append(c[k] + 0.5 * d)
            ts.append(t)
        pts = np.asarray(pts)
        sc = ax0.scatter(pts[:, 0], pts[:, 1], c=ts, cmap="autumn", s=12, zorder=3)
        fig.colorbar(sc, ax=ax0, label="T1 time")
    ax0.set_title(f"{tiling.n_cells} cells at t = {traj.times[-1]:g}, {len(traj.t1_events)} T1s")
    ax1.plot(traj.times, traj.aspect_ratio(), "o-",
             label="cells: aspect ratio " + traj.aspect_label)
    if continuum_aspect is not None:
        ax1.plot(continuum_times, continuum_aspect, "k--", label="continuum")
    ax1.set_xlabel("t")
    ax1.set_ylabel("aspect ratio")
    ax2 = ax1.twinx()
    from matplotlib.ticker import MaxNLocator

    counts = np.asarray(traj.t1_count)
    ax2.step(traj.times, counts, where="post", color="tab:red", label="T1s so far")
    ax2.set_ylabel("T1 count (rearrangements so far)", color="tab:red")
    ax2.yaxis.set_major_locator(MaxNLocator(integer=True))  # a count: integer ticks, from 0
    ax2.set_ylim(0, max(1, int(counts.max()) if counts.size else 0) * 1.05)
    ax1.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return fig
