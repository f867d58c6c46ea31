"""Trajectories as labelled ``xarray`` datasets and netCDF files.

``trajectory_to_dataset`` gives dimensions ``t`` (saved times), ``i``, ``j`` (the grid
indices: ``(x, y)`` on the torus, ``(ring, angle)`` on the disk, ring 0 the rim) and
``a``, ``b`` for tensor components; coordinates ``t`` and the labels ``xi_x``, ``xi_y``.
Complex fields (positions ``z``, ``zeta``, ``w``, Beltrami coefficients, ...) are stored
as ``<name>_re`` and ``<name>_im`` so that the file is plain netCDF3 (scipy engine) or
netCDF4. ``load_trajectory_netcdf`` rebuilds exactly the :class:`Trajectory` that
:func:`simulate` returned (float64 round trip is bit-exact).
"""

from __future__ import annotations


import jax.numpy as jnp
import numpy as np

from .atomic import atomic_path
from .._dynamics.dynamics import Fields
from .._dynamics.runs import Trajectory
from .._core.domain import grid_from_metadata


def _dims(name, arr):
    if name == "boundary":
        return ("t", "boundary_k")
    return (("t",), None, ("t", "i", "j"), ("t", "i", "j", "a"), ("t", "i", "j", "a", "b"))[arr.ndim - 1]


def trajectory_to_dataset(traj: Trajectory, attrs: dict | None = None):
    """The trajectory as an ``xarray.Dataset`` (see the module docstring)."""
    import xarray as xr

    grid = traj.grid
    data = {}
    for k in Fields.__dataclass_fields__:
        if k == "t":  # the coordinate
            continue
        arr = np.asarray(getattr(traj.fields, k))
        dims = _dims(k, arr)
        if np.iscomplexobj(arr):
            data[f"{k}_re"] = (dims, arr.real)
            data[f"{k}_im"] = (dims, arr.imag)
        elif arr.dtype == bool:
            data[k] = (dims, arr.astype(np.int8))
        else:
            data[k] = (dims, arr)
    steps = np.asarray(traj.num_steps, dtype=np.int32)
    data["num_steps"] = (("segment",), steps)
    data["num_rejected"] = (("segment",), np.asarray(traj.num_rejected, dtype=np.int32))
    xi = np.asarray(grid.xi)
    coords = {"t": np.asarray(traj.ts), "xi_x": (("i", "j"), xi.real), "xi_y": (("i", "j"), xi.imag)}
    meta = grid.metadata()
    if traj.resolution_tol is not None:
        meta["resolution_tol"] = float(traj.resolution_tol)
    meta.update(attrs or {})
    return xr.Dataset(data, coords=coords, attrs=meta)


def trajectory_from_dataset(ds) -> Trajectory:
    """Rebuild the :class:`Trajectory` from :func:`trajectory_to_dataset` output."""
    a = ds.attrs
    grid = grid_from_metadata(a)
    vals = {}
    for k in Fields.__dataclass_fields__:
        if k == "t":
            vals[k] = jnp.asarray(ds["t"].values)
        elif f"{k}_re" in ds:
            vals[k] = jnp.asarray(ds[f"{k}_re"].values + 1j * ds[f"{k}_im"].values)
        elif k == "ok":
            vals[k] = jnp.asarray(ds[k].values.astype(bool))
        elif k not in ds and k == "resolution":  # written before the field existed: unknown
            vals[k] = jnp.full(ds["t"].shape, jnp.nan)
        else:
            vals[k] = jnp.asarray(ds[k].values)
    tol = a.get("resolution_tol")
    return Trajectory(grid, jnp.asarray(ds["t"].values), Fields(**vals), jnp.asarray(ds["num_steps"].values),
                      jnp.asarray(ds["num_rejected"].values), None if tol is None else float(tol))


def save_trajectory_netcdf(path, traj: Trajectory, attrs: dict | None = None) -> None:
    """Write the trajectory to netCDF (atomic: write to a temporary file, then rename)."""
    ds = trajectory_to_dataset(traj, attrs)
    with atomic_path(path, ".nc") as tmp:
        ds.to_netcdf(tmp)


def load_trajectory_netcdf(path) -> Trajectory:
    """Read a trajectory written by :func:`save_trajectory_netcdf`."""
    import xarray as xr

    with xr.open_dataset(path) as ds:
        return trajectory_from_dataset(ds.load())
