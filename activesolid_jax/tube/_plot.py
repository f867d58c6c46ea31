"""Plots of the tube in three dimensions: the strip rolled up with its period (the unrolled
plots are the generic ones of :mod:`activesolid_jax.plotting`). Matplotlib is imported here
only, when a plot is asked for; the solvers never import this module."""

from __future__ import annotations

import numpy as np

from ._grid import TubeGrid, TubeMap


def plot_cylinder(ax, w: TubeMap, field=None, *, stride: int = 1, cmap: str = "viridis", color="k", lw=0.5,
                  label: str = ""):
    """Draw the tube `w` on a 3-D axes `ax` (``fig.add_subplot(projection="3d")``): its mesh
    lines (every `stride`-th ring and generator) and, with `field` ``(n_s, n_theta)`` (e.g. the
    pressure), the surface coloured by it (colour bar labelled `label`). Lengths are those of
    ``w``; the axis of the tube is vertical. Returns `ax`."""
    import matplotlib.pyplot as plt

    if not isinstance(w, TubeMap):
        raise TypeError(f"plot_cylinder: `w` must be a TubeMap, got {type(w).__name__}")
    X = np.asarray(w.cylinder())
    close = np.concatenate([X, X[:, :1]], axis=1)  # the seam closed
    if field is not None:
        f = np.asarray(field)
        if f.shape != w.grid.shape:
            raise ValueError(f"plot_cylinder: `field` must have shape {w.grid.shape}, got {f.shape}")
        f = np.concatenate([f, f[:, :1]], axis=1)
        norm = plt.Normalize(np.min(f), np.max(f))
        ax.plot_surface(close[..., 0], close[..., 1], close[..., 2], facecolors=plt.get_cmap(cmap)(norm(f)),
                        shade=False, linewidth=0, antialiased=False)
        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        ax.figure.colorbar(sm, ax=ax, shrink=0.6, label=label)
    for j in range(0, close.shape[0], stride):
        ax.plot(close[j, :, 0], close[j, :, 1], close[j, :, 2], color=color, lw=lw)
    for k in range(0, close.shape[1], stride):
        ax.plot(close[:, k, 0], close[:, k, 1], close[:, k, 2], color=color, lw=lw)
    R = np.max(np.hypot(X[..., 0], X[..., 1]))
    zlo, zhi = float(np.min(X[..., 2])), float(np.max(X[..., 2]))
    half = max(R, (zhi - zlo) / 2)
    mid = (zlo + zhi) / 2
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_zlim(mid - half, mid + half)
    ax.set_box_aspect((1, 1, 1))
    return ax


def plot_tube_state(traj, path, *, index: int = -1, stride: int = 1):
    """A tube trajectory's state at `index`: the unrolled strip (reference ``z`` grey, physical
    ``w`` black, with the rims) and the rolled-up tube coloured by the pressure. Saves to
    `path`; returns the figure."""
    from matplotlib.figure import Figure

    grid = traj.grid
    if not isinstance(grid, TubeGrid):
        raise TypeError(f"plot_tube_state: the trajectory's grid must be a TubeGrid, got {type(grid).__name__}")
    w = grid.map(np.asarray(traj.w[index]))
    z = grid.map(np.asarray(traj.z[index]))
    fig = Figure(figsize=(10, 4.5))
    ax = fig.add_subplot(1, 2, 1)
    for m, col in ((z, "0.7"), (w, "k")):
        for line in grid.mesh_lines(m, stride):
            ax.plot(np.real(line), np.imag(line), color=col, lw=0.5)
        for rim in grid.rim_lines(m):
            ax.plot(np.real(rim), np.imag(rim), color="tab:red" if col == "k" else "0.5", lw=1.2)
    ax.set_aspect("equal")
    ax.set_title(f"unrolled, t = {float(traj.ts[index]):.3g}\n(grey: reference z, black: physical w, red: rims)",
                 fontsize=10)
    ax.set_xlabel("x: around the tube (circumference; the strip is periodic in x)")
    ax.set_ylabel("y: along the tube (axis, rim to rim)")
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    plot_cylinder(ax3, w, np.asarray(traj.pressure[index]), stride=stride, label="pressure p / p0")
    ax3.set_title("rolled up (coloured by pressure)")
    ax3.set_zlabel("along the tube (axis)")
    fig.savefig(path, dpi=120)
    return fig
