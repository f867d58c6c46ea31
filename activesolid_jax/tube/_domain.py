"""The tube behind the domain interface (see ``activesolid_jax._core.domain``): periodic around the
circumference, two rims; Fourier × Chebyshev collocation solvers."""

from __future__ import annotations

from .._core.domain import AbstractDomain, register_domain
from ._beltrami import tube_beltrami_flow, tube_isothermal
from ._equilibrium import tube_equilibrium
from ._refine import tube_refine
from ._grid import TubeGrid
from ._linear import tube_linear_equilibrium
from ._options import TubeOptions
from .._core.stress import Material
from .._core.tolerances import SolveControls
from ._rims import Clamped, Free, holds_ring


class TubeDomain(AbstractDomain):
    """The tube of Lagrangian labels: Fourier × Chebyshev solvers (``activesolid_jax.tube``)."""

    name = "tube"
    grid_type = TubeGrid
    options_type = TubeOptions
    config_grid_keys = {"n_s": (int, 16, 4, "tube: nodes along the axis, rims included"),
                        "n_theta": (int, 32, 8, "tube: nodes around (even)"),
                        "circumference": (float, 6.283185307179586, 0.0, "tube: circumference C (length units)",
                                          True),
                        "length": (float, 6.283185307179586, 0.0, "tube: length H along the axis", True)}
    config_model_keys = {
        "rims": (str, "free", ("free", "clamped", "clamped-free"),
                 "tube rims with mechanics: both free, both held by rings at their Lagrangian circumference and "
                 "position, or rim 0 held and rim 1 free"),
    }

    def check_config(self, config):
        if "data" in config:
            if config["data"]["piv"] is not None:
                raise ValueError("`data.piv` on a tube: PIV of a cylindrical pull-back is not read yet (its window "
                                 "would wrap at the seam); give tracks (`data.tracks`)")
            if config.get("model", {}).get("rims", "free") != "free":
                raise ValueError(f"`model.rims` = {config['model']['rims']!r}: `activesolid infer` fits a tube with "
                                 "free rims; use `model.rims` = 'free'")
        if config.get("cells", {}).get("n_cells"):
            raise ValueError("`cells.n_cells`: the cell model has periodic and disk tilings only, not a tube; use "
                             "`cells.n_cells` = 0 on `grid.kind` = 'tube'")

    config_data_keys = frozenset({"circumference"})

    def tracks_for_screening(self, tracks, grid, data: dict):
        """A cylindrical pull-back: unwrapped around by ``data.circumference`` (default
        ``grid.circumference × length_scale``) for the jump check, which would see a cell
        crossing the seam jump by the circumference; each track seen from the first frame must
        start between the rims (:func:`~activesolid_jax.tube.check_between_rims`). The fit
        itself reads the positions as they are (``TubeMap.fold``)."""
        from ._tracks import check_between_rims, unwrap_tracks

        P = data["circumference"] if data["circumference"] is not None else grid.circumference * data["length_scale"]
        out = unwrap_tracks(tracks, P)
        check_between_rims(out, grid, data)
        return out

    def options_from_config(self, model: dict, grid) -> TubeOptions:
        kind = model["rims"]
        if kind == "clamped":
            return TubeOptions((Clamped(grid.circumference), Clamped(grid.circumference, 1j * grid.length)))
        if kind == "clamped-free":
            return TubeOptions((Clamped(grid.circumference), Free()))
        return TubeOptions()

    def grid_from_metadata(self, meta: dict) -> TubeGrid:
        return TubeGrid(int(meta["n_s"]), int(meta["n_theta"]), float(meta["circumference"]), float(meta["length"]))

    def isothermal(self, grid, g, options: TubeOptions, *, throw):
        return tube_isothermal(grid, g, throw=throw, residual_tol=options.residual_tol)

    def beltrami_flow(self, grid, z, f, options, *, throw):
        return tube_beltrami_flow(grid, z, f, throw=throw)

    def equilibrium(self, grid, g, options, material, controls):
        if options.refine:
            return tube_refine(grid, g, material, options, controls)
        return tube_equilibrium(grid, g, material, options, controls)

    def linear_equilibrium(self, grid, log_lambda, delta_n, bulk_modulus, p0, options, *, resolution_tol=None,
                           require_resolved=False):
        return tube_linear_equilibrium(grid, log_lambda, delta_n, bulk_modulus, p0, options=options,
                                       resolution_tol=resolution_tol, require_resolved=require_resolved)

    def rate_basis(self, grid, order: int, **kwargs):
        from ._bases import TubeRate

        return TubeRate(grid, order, **kwargs)

    def area_is_free(self, options: TubeOptions) -> bool:
        return not any(holds_ring(r) for r in options.rims)

    def mechanics(self, grid, g, density, model, warm=None, t=None):
        opts = self.check_options(model.options, "model.options")
        return tube_equilibrium(grid, g, Material(model.bulk_modulus, model.p0, density=density),
                                opts, SolveControls(throw=False))

    def filter_rate(self, grid, rate):
        return grid.dealias(rate)  # keep Chebyshev/Fourier truncation noise from accumulating


TUBE = register_domain(TubeDomain())
