"""Matplotlib figures of statics results (headless: the Agg backend).

This module sits at the edge of the package; the physics never imports it.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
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
    plt.close(fig)
