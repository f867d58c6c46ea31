"""Why the Krylov solve fails with a strong line tension (issue 40, RESULTS "The bending
continuation under jit"): at the start of the 32×64 free-rim solve with ``Free(line_tension=Γ)``
(``disk_metric_with_max_mu(grid, MU)``), the eigenvalues of the flat-preconditioned Jacobian
(assembled densely) and the GMRES(10) residual history on the first Newton step; then Newton with
exact (dense) linear solves on the preconditioned residual, its step count to 1e-9; last, the
equilibrium itself with the Krylov and with the dense backend.

    python benchmarks/probe_cable_spectrum.py [GAMMA=1.0] [MU=0.3] [N=32]
"""

import os
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse.linalg as sla

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

import activesolid_jax as asj  # noqa: E402
from activesolid_jax._core.stress import Material  # noqa: E402
from activesolid_jax.disk import _equilibrium as E  # noqa: E402
from activesolid_jax.disk._cable_force import _cable_means, cable_force  # noqa: E402
from activesolid_jax.disk._modes import KrylovCollocation, _vec  # noqa: E402
from helpers import disk_metric_with_max_mu  # noqa: E402


def main():
    G = float(sys.argv[1]) if len(sys.argv) > 1 else 1.0
    MU = float(sys.argv[2]) if len(sys.argv) > 2 else 0.3
    n = int(sys.argv[3]) if len(sys.argv) > 3 else 32
    warnings.simplefilter("ignore")
    grid = asj.DiskGrid(n, 2 * n)
    mat = Material(bulk_modulus=2.0).at(grid, disk_metric_with_max_mu(grid, MU))
    data = (asj.Free(line_tension=G) if G > 0 else asj.Free()).resolve(grid, jnp.float64)
    cable = data.cable
    w0 = E._initial_guess(grid, mat, KrylovCollocation(), *_cable_means(cable))
    nbar = grid.mean(mat.density)
    p_ref = mat.eos(nbar)
    B_ref = jnp.maximum(mat.stability(nbar, True, "x"), 0.51) * mat.p0 / p_ref
    radius = jnp.mean(jnp.abs(grid.partial_theta(w0[:1])[0]))
    pre = E._preconditioner(grid, 0.0, True, B_ref, p_ref, jnp.float64, cable, radius)
    shape = (grid.n_r, grid.n_theta, 2)

    def R(x):
        w, lam = x[:-3].reshape(shape), x[-3:]
        cfn = None if cable is None else (lambda wb: cable_force(grid, wb, cable))
        res, gauge, _, _ = E._collocation_residual(grid, mat.piola, (w, lam), (
            data.weight, data.position, lambda F: E._load(grid, False, data.load(None), F), cfn), True, mat.p0)
        r, gg = pre.apply(res, gauge)
        return jnp.concatenate([r.ravel(), gg])

    Rj, Jj = jax.jit(R), jax.jit(jax.jacfwd(R))
    x = jnp.concatenate([_vec(w0).ravel(), jnp.zeros(3)])
    J, r = np.asarray(Jj(x)), np.asarray(Rj(x))
    ev = np.linalg.eigvals(J)
    print(f"{n}x{2 * n}, Γ = {G}, max|mu| {MU}, start radius {float(radius):.3f}: eigenvalues of the preconditioned "
          f"Jacobian: |λ| in [{np.abs(ev).min():.3f}, {np.abs(ev).max():.2f}], {np.sum(ev.real < 0)} with Re λ < 0, "
          f"{100 * np.mean(np.abs(ev - 1) > 0.5):.0f}% with |λ - 1| > 0.5")
    hist = []
    sla.gmres(J, -r, restart=10, maxiter=3, rtol=1e-10, callback=lambda pr: hist.append(pr), callback_type="pr_norm")
    print(f"GMRES(10) on the first Newton step: relative residual {hist[9]:.1e} after 10 iterations, "
          f"{hist[-1]:.1e} after {len(hist)}")
    for it in range(40):
        r = Rj(x)
        m0 = 0.5 * float(r @ r)
        if float(jnp.max(jnp.abs(r))) < 1e-9:
            break
        d = -jnp.linalg.solve(Jj(x), r)
        a = 1.0
        for _ in range(12):
            rt = Rj(x + a * d)
            if 0.5 * float(rt @ rt) <= (1 - 1e-4 * a) * m0:
                break
            a *= 0.5
        x = x + a * d
    print(f"Newton with exact linear solves (Armijo on the preconditioned residual): max|R| "
          f"{float(jnp.max(jnp.abs(Rj(x)))):.1e} after {it} steps")
    for solver in (asj.KrylovCollocation(), asj.DenseCollocation()):
        e = asj.equilibrium(grid, mat.g, bulk_modulus=2.0, throw=False,
                            options=asj.DiskOptions(boundary=asj.Free(line_tension=G) if G > 0 else asj.Free(), solver=solver))
        print(f"equilibrium with {type(solver).__name__}: converged {bool(e.converged)}, {int(e.num_steps)} Newton steps, "
              f"{int(e.descent_steps)} descent steps, resolution {float(e.resolution):.1e}")


if __name__ == "__main__":
    main()
