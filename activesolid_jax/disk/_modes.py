"""Per-Fourier-mode solvers for the flat (constant-coefficient) collocation operators of
:class:`DiskGrid`.

**Why they decouple.** On the Fourier–Chebyshev grid every discrete Cartesian
derivative is a composition of the discrete Wirtinger operators

    ∂̄ (a(r) e^{ikθ}) = ½ (D_k - k̃/r) a · e^{i(k+1)θ},
    ∂  (a(r) e^{ikθ}) = ½ (D_k + k̃/r) a · e^{i(k-1)θ},

where ``D_k = E1 + (-1)^k E2`` is the parity-folded Chebyshev derivative seen by
mode ``k`` (the fold ``θ → θ + π`` multiplies mode ``k`` by ``(-1)^k``) and ``k̃`` the
signed wavenumber with the Nyquist mode zeroed, as in ``DiskGrid.partial_theta``.
Multiplying by ``e^{±iθ}`` is an exact cyclic shift of the discrete Fourier index, so
the discrete identities ``∂1 = ∂ + ∂̄``, ``∂2 = i(∂ - ∂̄)`` hold exactly and:

- the flat Laplacian ``4∂∂̄`` (discretely ``2(∂∂̄ + ∂̄∂)``) maps mode ``k`` to mode ``k``:
  an ``n_r × n_r`` real block per mode, ``A_p - k² R⁻²`` away from the Nyquist mode, so the
  Dirichlet and biharmonic (Airy) systems are block diagonal and one diagonalisation per
  parity solves every mode (:func:`_laplacian_diagonalisation`);
- the Navier operator of a displacement ``U = u1 + i u2``,
  ``p0[2∂∂̄U + (2B-1)(∂̄∂U + ∂̄∂̄Ū)]`` (the linearised force balance, paper eq. navier),
  and its traction ``p0[e^{-iθ}∂̄U + (B-½)e^{iθ}(∂U + ∂̄Ū)]`` couple mode ``m`` of
  ``U`` with mode ``2 - m`` of ``Ū``: a real ``2 n_r`` block per pair ``{m, 2 - m}``,
  bordered by the rigid-motion multipliers in the pairs ``{0, 2}`` and ``{1}``.

The blocks are assembled from a few ``n_r × n_r`` matrices, never by probing the dense
operator. The scalar solves need only the per-parity diagonalisation (``O(n_r²)`` compiled
constants) and dense blocks for the two modes at the Nyquist; a solve is one FFT in θ and
four ``n_r × n_r`` matrix products over all modes at once. The Navier blocks (which depend
on the bulk modulus) are inverted at run time, once per solve and outside every loop, and
applied as a batched ``n_r × n_r`` product per mode. JAX transposes all of it exactly
(FFTs, gathers and matrix products), so adjoint solves reuse the same operators.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._grid import DiskGrid, _disk_tables
from .._core.krylov import FloorGMRES  # noqa: F401  (re-exported for the disk solvers)
from .._core.tolerances import tolerance


# ------------------------------------------------------------------ radial pieces
@functools.lru_cache(maxsize=16)
def _radial(n_r: int, n_theta: int):
    t = _disk_tables(n_r, n_theta)
    Dp = np.stack([t["E1"] + t["E2"], t["E1"] - t["E2"]])  # parity 0 (even k), 1 (odd k)
    return Dp, 1.0 / t["r"], np.asarray(t["kd"]), t["weights"][:, 0]


def _wirtinger_blocks(n_r: int, n_theta: int, ks: np.ndarray):
    """``(Dbar_k, Dd_k)`` for the Fourier indices `ks` (taken mod n_theta), numpy ``(K, n_r, n_r)``."""
    Dp, rinv, kd, _ = _radial(n_r, n_theta)
    ks = np.asarray(ks) % n_theta
    D = Dp[ks % 2]
    kr = kd[ks][:, None, None] * np.diag(rinv)[None]
    return 0.5 * (D - kr), 0.5 * (D + kr)


def _laplacian_blocks(n_r: int, n_theta: int, ks: np.ndarray) -> np.ndarray:
    """Blocks of ``DiskGrid.laplacian`` (``2(∂∂̄ + ∂̄∂)``) for the modes `ks`."""
    ks = np.asarray(ks)
    dbar_k, dd_k = _wirtinger_blocks(n_r, n_theta, ks)
    dbar_m, _ = _wirtinger_blocks(n_r, n_theta, ks - 1)
    _, dd_p = _wirtinger_blocks(n_r, n_theta, ks + 1)
    return 2.0 * (dd_p @ dbar_k + dbar_m @ dd_k)


# --------------------------------------------------------------- scalar solvers
def _rmodes(n_theta):
    return np.arange(n_theta // 2 + 1)


def _special_blocks(M: np.ndarray, ks: np.ndarray):
    """``(M_k, M_k⁻¹)`` of the few modes solved densely (near the Nyquist mode, and mode 0 of
    the Neumann system): small constants, ``O(n_r²)`` each."""
    return M[ks], np.linalg.inv(M[ks])


@functools.lru_cache(maxsize=16)
def _laplacian_diagonalisation(n_r: int, n_theta: int):
    """The flat Laplacian's mode blocks, diagonalised once for all modes (per parity).

    Away from the Nyquist mode the mode-``k`` block of ``DiskGrid.laplacian`` is
    ``L_k = A_p - k² R⁻²`` with ``A_p = D_{1-p} D_p + R⁻¹ D_p`` (``p = k mod 2``, ``R`` the
    radii). With the boundary value eliminated, ``R_I² L_{k,II} = C_p - k² I`` on the interior
    rings, and ``C_p = R_I² A_{p,II} = V Λ V⁻¹`` does not depend on ``k``: every mode's
    Dirichlet solve is two products with ``V``, ``V⁻¹`` and a division by ``Λ - k²``. ``Λ`` is
    real and negative and ``cond V`` is small (17 at ``n_r = 256``), so this is as accurate as
    a per-mode LU, and it needs ``O(n_r²)`` constants instead of ``O(n_θ n_r²)``.

    Returns, per parity: ``(A_p, V, V⁻¹, Λ)`` (numpy)."""
    Dp, rinv, _, _ = _radial(n_r, n_theta)
    out = []
    for p in (0, 1):
        A = Dp[1 - p] @ Dp[p] + rinv[:, None] * Dp[p]
        lam, V = np.linalg.eig(A[1:, 1:] / rinv[1:, None] ** 2)
        if np.max(np.abs(lam.imag)) > 1e-8 * np.max(np.abs(lam)) or np.max(lam.real) >= 0:
            raise AssertionError(f"flat Laplacian blocks not diagonalisable as expected (n_r={n_r})")
        lam, V = lam.real, V.real
        out.append((A, V, np.linalg.inv(V), lam))
    return out


def _generic_modes(n_theta: int):
    """The rfft modes solved by the diagonalisation, per parity (all but the last two)."""
    ks = np.arange(n_theta // 2 - 1)
    return [ks[ks % 2 == p] for p in (0, 1)]


def _rmat(M, X):
    """A real matrix times a complex array as two real products (no complex constant)."""
    return M @ jnp.real(X) + 1j * (M @ jnp.imag(X))


def _generic_parts(grid: DiskGrid, dtype):
    """Per parity: the mode list, its column slice, and the constants of the diagonalised solve."""
    n_r = grid.n_r
    rinv = _radial(n_r, grid.n_theta)[1]
    modes = _generic_modes(grid.n_theta)
    cols = np.cumsum([0, modes[0].size, modes[1].size])
    for p, ((A, V, Vi, lam), ks) in enumerate(zip(_laplacian_diagonalisation(n_r, grid.n_theta), modes)):
        yield (slice(cols[p], cols[p + 1]), ks, *(jnp.asarray(x, dtype) for x in (A, V, Vi)),
               jnp.asarray(lam[:, None] - (ks**2)[None, :], dtype), jnp.asarray((ks**2)[None, :], dtype),
               jnp.asarray(rinv[1:, None] ** 2, dtype))


def _generic_apply(grid: DiskGrid, x, dtype):
    """The exact flat Dirichlet blocks on the generic modes: rim row ``x_0``, interior rows
    ``A_p x - k² R⁻² x``."""
    outs = []
    for cs, ks, A, V, Vi, den, k2, rinv2 in _generic_parts(grid, dtype):
        xk = x[:, cs]
        outs.append(jnp.concatenate([xk[:1], _rmat(A[1:], xk) - k2 * rinv2 * xk[1:]], axis=0))
    return jnp.concatenate(outs, axis=1)


def _refines(dtype) -> bool:
    """Whether the diagonalised solves take a step of iterative refinement: in float64 only.

    The refinement's residual ``b - L x`` carries the collocation roundoff ``eps·n_r⁴|x|``.
    In float64 that is far below the solve's own error and the step gains up to a digit; in
    float32 it is not, and the step made the Neumann solve 5-30× less accurate (32×64 to
    128×256), so float32 solves are not refined."""
    return jnp.dtype(dtype) == jnp.float64


def _dirichlet_generic(grid: DiskGrid, b, dtype, refine: bool = True):
    """Dirichlet solves of the generic modes ``_generic_modes(n_theta)``: `b` holds their
    rfft coefficients in that order (parity 0 first; row 0 the boundary values, the others
    ``Δu``), and so does the result. `refine`: one step of iterative refinement against the
    exact blocks (where :func:`_refines`)."""

    def solve(c):
        outs = []
        for cs, ks, A, V, Vi, den, k2, rinv2 in _generic_parts(grid, dtype):
            ck = c[:, cs]
            xi = _rmat(V, _rmat(Vi, (ck[1:] - A[1:, :1] * ck[:1]) / rinv2) / den)
            outs.append(jnp.concatenate([ck[:1], xi], axis=0))
        return jnp.concatenate(outs, axis=1)

    x = solve(b)
    if refine and _refines(dtype):
        x = x + solve(b - _generic_apply(grid, x, dtype))
    return x


def _in_fft_order(n_theta: int, special):
    """The static gather that puts ``[generic parity 0, generic parity 1, special…]`` in mode order."""
    return np.argsort(np.concatenate(_generic_modes(n_theta) + [np.asarray(special)]))


@functools.lru_cache(maxsize=16)
def _dirichlet_special(n_r: int, n_theta: int):
    ks = np.arange(n_theta // 2 - 1, n_theta // 2 + 1)
    L = _laplacian_blocks(n_r, n_theta, ks)
    L[:, 0, :] = 0.0
    L[:, 0, 0] = 1.0
    L[-1] = np.eye(n_r)  # Nyquist: pinned (identity on its coefficient)
    return ks, (L, np.linalg.inv(L))


@functools.lru_cache(maxsize=16)
def _harmonic_modes(n_r: int, n_theta: int):
    """Per generic mode ``k``: ``h_k``, the flat-harmonic mode with boundary value 1
    (``L_k h = 0`` inside, ``h_0 = 1``), ``(n_r, K)`` in generic order. The Airy system's
    ``∂_rθ`` row is met by adding the multiple of ``h_k`` that corrects it (a capacitance
    correction)."""
    rinv = _radial(n_r, n_theta)[1]
    hs = []
    for (A, V, Vi, lam), ks in zip(_laplacian_diagonalisation(n_r, n_theta), _generic_modes(n_theta)):
        hi = V @ ((Vi @ (-A[1:, 0] / rinv[1:] ** 2))[:, None] / (lam[:, None] - (ks**2)[None, :]))
        hs.append(np.concatenate([np.ones((1, ks.size)), hi], axis=0))
    return np.concatenate(hs, axis=1)


@functools.lru_cache(maxsize=16)
def _airy_special(n_r: int, n_theta: int):
    """Blocks and inverse blocks of ``Δθ = ψ``, ``Δψ = s`` with ``θ`` and ``∂_rθ`` on the rim
    (``2 n_r`` per mode), for the two modes next to and at the Nyquist."""
    ks = np.arange(n_theta // 2 - 1, n_theta // 2 + 1)
    Dp, _, _, _ = _radial(n_r, n_theta)
    L = _laplacian_blocks(n_r, n_theta, ks)
    K = ks.size
    M = np.zeros((K, 2 * n_r, 2 * n_r))
    M[:, :n_r, :n_r] = L
    M[:, :n_r, n_r:] = -np.eye(n_r)
    M[:, n_r:, n_r:] = L
    M[:, 0, :] = 0.0
    M[:, 0, 0] = 1.0
    M[:, n_r, :] = 0.0
    M[:, n_r, :n_r] = Dp[ks % 2][:, 0, :]
    M[-1] = np.eye(2 * n_r)
    return ks, (M, np.linalg.inv(M))


@functools.lru_cache(maxsize=16)
def _gradient_energy_sqrt_inverse(n_r: int, n_theta: int) -> np.ndarray:
    """``A_k^{-1/2}`` for every Fourier mode ``k`` (``(n_theta, n_r, n_r)``), where
    ``A_k = Ddᵀ W Dd + D̄ᵀ W D̄`` is the mode-``k`` block of the quadrature Dirichlet energy
    ``Σ weights (|∂U|² + |∂̄U|²) = ¼ Σ weights |∇u|²`` of a displacement ``U = u1 + i u2``
    (mode-diagonal: ``∂`` and ``∂̄`` shift every mode by the same amount, and Parseval turns
    the θ-sum into a sum over modes). Null directions (the translations in mode 0, and what
    the Nyquist fold hides) map to zero. The change of variables of the energy descent."""
    ks = np.arange(n_theta)
    dbar, dd = _wirtinger_blocks(n_r, n_theta, ks)
    wr = _radial(n_r, n_theta)[3]
    W = np.abs(wr)[None, :, None]
    A = np.swapaxes(dd, 1, 2) @ (W * dd) + np.swapaxes(dbar, 1, 2) @ (W * dbar)
    A = 0.5 * (A + np.swapaxes(A, 1, 2))
    ev, V = np.linalg.eigh(A)
    keep = ev > 1e-10 * ev.max()
    isq = np.where(keep, 1.0 / np.sqrt(np.where(keep, ev, 1.0)), 0.0)
    return (V * isq[:, None, :]) @ np.swapaxes(V, 1, 2)


def gradient_energy_sqrt_inverse_apply(grid: DiskGrid, v: Float[Array, "n_r n_theta 2"]) -> Float[Array, "n_r n_theta 2"]:
    """``U = A^{-1/2} V`` mode by mode (see :func:`_gradient_energy_sqrt_inverse`), on real
    Cartesian components: FFT in θ, one ``n_r × n_r`` product per mode, inverse FFT."""
    S = jnp.asarray(_gradient_energy_sqrt_inverse(grid.n_r, grid.n_theta), v.dtype)
    Vh = jnp.fft.fft(v[..., 0] + 1j * v[..., 1], axis=1)
    Uh = jnp.einsum("kij,jk->ik", S, jnp.real(Vh)) + 1j * jnp.einsum("kij,jk->ik", S, jnp.imag(Vh))
    U = jnp.fft.ifft(Uh, axis=1)
    return jnp.stack([jnp.real(U), jnp.imag(U)], -1)


def _solve_modes(blocks, rhs_hat):
    """``x̂_k = M_k⁻¹ b̂_k`` for every mode, `rhs_hat` ``(rows, K)`` complex; `blocks` is
    ``(M, M⁻¹)``. One step of iterative refinement with ``M`` makes the explicit inverse
    as accurate as a backward-stable solve (the dense LU it replaces)."""
    dt = jnp.real(rhs_hat).dtype
    M, Minv = (jnp.asarray(b, dtype=dt) for b in blocks)
    x = jnp.einsum("kij,jk->ik", Minv, rhs_hat)
    return x + jnp.einsum("kij,jk->ik", Minv, rhs_hat - jnp.einsum("kij,jk->ik", M, x))


def dirichlet_solve(grid: DiskGrid, rhs: Float[Array, "n_r n_theta"]) -> Float[Array, "n_r n_theta"]:
    """Inverse of the flat Dirichlet collocation operator of ``_disk_beltrami`` (``A = I``):
    ring 0 holds the boundary values, the other rings ``Δu``, the θ-Nyquist mode is pinned.

    Per Fourier mode, by the diagonalisation of :func:`_laplacian_diagonalisation` (the two
    modes at the Nyquist densely): ``O(n_θ n_r²)`` work in matrix products and ``O(n_r²)``
    compiled constants."""
    n = grid.n_theta
    bh = jnp.fft.rfft(rhs, axis=1)
    dt = jnp.real(bh).dtype
    ks, blocks = _dirichlet_special(grid.n_r, n)
    gen = np.concatenate(_generic_modes(n))
    xh = jnp.concatenate([_dirichlet_generic(grid, bh[:, gen], dt), _solve_modes(blocks, bh[:, ks])], axis=1)
    return jnp.fft.irfft(xh[:, _in_fft_order(n, ks)], n=n, axis=1)


def airy_solve(grid: DiskGrid, b1, b2) -> tuple[Array, Array]:
    """Inverse of the coupled flat biharmonic operator of ``_airy_core``: returns ``(θ, ψ)``.

    Generic modes: ``ψ = ψ_p + c h`` and ``θ = θ_p + c θ_h`` by Dirichlet solves (``ψ_p`` with
    zero rim value, ``θ_h`` the Dirichlet solve of ``h``), with ``c`` from the ``∂_rθ`` row."""
    n_r, n = grid.n_r, grid.n_theta
    h1, h2 = jnp.fft.rfft(b1, axis=1), jnp.fft.rfft(b2, axis=1)
    dt = jnp.real(h1).dtype
    gen = np.concatenate(_generic_modes(n))
    psi = _dirichlet_generic(grid, h2[:, gen].at[0].set(0.0), dt)
    h = jnp.asarray(_harmonic_modes(n_r, n), dt)
    # θ_p: Δθ = b1 + ψ_p inside, θ = b1 on the rim; θ_h: Δθ = h inside, θ = 0 on the rim
    theta_p = _dirichlet_generic(grid, h1[:, gen].at[1:].add(psi[1:]), dt)
    theta_h = _dirichlet_generic(grid, h.at[0].set(0.0), dt)
    Dp = _radial(n_r, n)[0]
    sizes = [k.size for k in _generic_modes(n)]

    def rim_derivative(x):
        parts = jnp.split(x, [sizes[0]], axis=1)
        return jnp.concatenate([_rmat(jnp.asarray(Dp[p][:1], dt), parts[p]) for p in (0, 1)], axis=1)[0]

    c = (h2[0, gen] - rim_derivative(theta_p)) / rim_derivative(theta_h)
    theta, psi = theta_p + c[None, :] * theta_h, psi + c[None, :] * h
    ks, blocks = _airy_special(n_r, n)
    xs = _solve_modes(blocks, jnp.concatenate([h1[:, ks], h2[:, ks]], axis=0))
    order = _in_fft_order(n, ks)
    th = jnp.concatenate([theta, xs[:n_r]], axis=1)[:, order]
    ps = jnp.concatenate([psi, xs[n_r:]], axis=1)[:, order]
    return jnp.fft.irfft(th, n=n, axis=1), jnp.fft.irfft(ps, n=n, axis=1)


# ---------------------------------------------------------------- solver objects
class AbstractDiskSolver(eqx.Module):
    """How the disk's collocation systems are solved (:class:`KrylovCollocation` or
    :class:`DenseCollocation`). Pass as ``solver=`` to the disk statics."""

    def is_dense(self) -> bool:
        return False


class KrylovCollocation(AbstractDiskSolver):
    """The scalable disk backend (the default).

    - flat (constant-coefficient) problems: exact per-Fourier-mode block solves
      (gradient integration, the conformal–isogonal decomposition, Airy);
    - variable-coefficient problems (``Δ_g`` of the natural-BC map): GMRES
      left-preconditioned by the flat per-mode Dirichlet solver;
    - nonlinear force balance: Newton–Krylov, the residual preconditioned by the
      per-mode blocks of the flat linearised (Navier) operator, so that every Newton
      step and every implicit adjoint is a matrix-free GMRES solve.

    **Arguments:** `rtol` (relative tolerance of the GMRES solves; default ``1e-11`` in
    float64, ``1e-5`` in float32), `restart` (Krylov subspace size), `max_restarts`.
    """

    rtol: float | None = None
    restart: int = 10
    max_restarts: int = 50

    def resolved_rtol(self, dtype) -> float:
        if self.rtol is not None:
            return float(self.rtol)
        return tolerance("disk_krylov_rtol", dtype)


class DenseCollocation(AbstractDiskSolver):
    """Dense spectral collocation: every system assembled and LU-factored (lineax ``LU``).

    Cost ``O((n_r n_θ)³)`` and memory ``O((n_r n_θ)²)``: for small grids (``n_r n_θ ≲ 2000``)
    and as the reference the Krylov backend is tested and benchmarked against.
    """

    def is_dense(self) -> bool:
        return True


def check_disk_solver(solver) -> AbstractDiskSolver:
    if solver is None:
        return KrylovCollocation()
    if not isinstance(solver, AbstractDiskSolver):
        raise TypeError("`solver`: on a DiskGrid give KrylovCollocation() or DenseCollocation(), got "
                        f"{type(solver).__name__} (Neumann() and GMRES() are the torus Beltrami solvers)")
    return solver


# ------------------------------------------------------------- Navier pair blocks
def _pairs(n_theta: int):
    """Representatives ``m = 1 … n/2 + 1`` of the pairs ``{m, 2 - m}`` (mod n) and their partners."""
    reps = np.arange(1, n_theta // 2 + 2)
    return reps, (2 - reps) % n_theta


@functools.lru_cache(maxsize=16)
def _navier_pieces(n_r: int, n_theta: int):
    """Constant pieces of the Navier pair blocks, as per-parity matrices and per-mode
    coefficients (``O(n_r²)`` constants; the ``(K, n_r, n_r)`` blocks are assembled at run time).

    With ``D̄_k = ½(D_p - k̃ R⁻¹)`` and ``D_k = ½(D_p + k̃ R⁻¹)`` (``p = k mod 2``), every block
    of the interior rows is ``Σ_j c_j(k) M_j^{(p)}`` over the four matrices
    ``M = (D_{1-p} D_p, D_{1-p} R⁻¹, R⁻¹ D_p, R⁻²)``:

    - ``2∂∂̄U``: ``2 D_{k+1} D̄_k = ½[M1 - k̃ M2 + k̃₊ M3 - k̃₊ k̃ M4]``;
    - ``(2B-1)∂̄∂U``: ``D̄_{k-1} D_k = ¼[M1 + k̃ M2 - k̃₋ M3 - k̃₋ k̃ M4]``;
    - ``(2B-1)∂̄∂̄Ū``: ``D̄_{k-1} D̄_{k-2} = ¼[M1 - k̃₋₋ M2 - k̃₋ M3 + k̃₋ k̃₋₋ M4]``

    (``k̃₊, k̃₋, k̃₋₋`` the signed wavenumbers of ``k+1, k-1, k-2``, zero at the Nyquist). The
    traction rows are ``½(D_p[0] ∓ k̃ e_0 / r_0)``. Interior Nyquist rows pin the
    checkerboard of ``w`` (identity, no bulk part).

    Returns ``reps, parts`` and, for the representatives ``"m"`` and the partners ``"p"``, a
    dict of numpy arrays: ``M`` ``(2, 4, n_r, n_r)``, the coefficients ``(K, 4)`` of the three
    interior blocks, the parities ``(K,)``, the traction-row coefficients ``(K,)`` and the
    Nyquist flags."""
    reps, parts = _pairs(n_theta)
    Dp, rinv, kd, _ = _radial(n_r, n_theta)
    M = np.stack([np.stack([Dp[1 - p] @ Dp[p], Dp[1 - p] * rinv[None, :], rinv[:, None] * Dp[p], np.diag(rinv**2)])
                  for p in (0, 1)])
    out = {}
    for name, ks in (("m", reps), ("p", parts)):
        k0, kp, km, kmm = (kd[(ks + s) % n_theta] for s in (0, 1, -1, -2))
        one = np.ones_like(k0)
        out[name] = dict(
            shear=0.5 * np.stack([one, -k0, kp, -kp * k0], 1),
            bulk=0.25 * np.stack([one, k0, -km, -km * k0], 1),
            bbulk=0.25 * np.stack([one, -kmm, -km, km * kmm], 1),
            parity=ks % 2, k0=k0, kmm=kmm, nyq=(ks % n_theta) == n_theta // 2)
    return reps, parts, M, Dp, rinv[0], out


def _assemble(M, coef, parity, dtype):
    """``Σ_j coef[k, j] M[parity[k], j]`` for every mode ``k`` (one product per parity, then a
    static gather back to mode order)."""
    parts, idx = [], []
    for p in (0, 1):
        ks = np.flatnonzero(parity == p)
        parts.append(jnp.einsum("kj,jab->kab", jnp.asarray(coef[ks], dtype), jnp.asarray(M[p], dtype)))
        idx.append(ks)
    return jnp.concatenate(parts)[np.argsort(np.concatenate(idx))]


def navier_blocks(grid: DiskGrid, B, p0, clamp_weight: float, free: bool, dtype, cable=0.0, rim_response=None):
    """The real ``(K, 2 n_r + 1, 2 n_r + 1)`` pair blocks of the linear Navier collocation
    operator of ``linear_disk_equilibrium`` (interior ``div σ`` with the checkerboard rows,
    boundary rows ``c·p0·(w - w_b) + (1 - c)·σ·N`` with a uniform weight ``c``, and for a free
    rim the rigid-motion multipliers and gauge rows), in the unknowns
    ``[Û_m, conj Û_{2-m}, multiplier]``.

    `cable`: a uniform rim line tension ``Γ`` (docs/theory.md "The free rim"). Its force
    ``∂_θ(Γ t̂)`` linearised at ``w = ξ`` is ``½Γ(-m² Û_m e^{imθ} + m(2-m) conj(Û_m)
    e^{i(2-m)θ})`` (signed wavenumbers ``m``), which the traction rows subtract: a stiffness
    ``Γ m²/2`` on each mode that grows with ``m`` and that the flat blocks otherwise lack.

    `rim_response`: ``(α, β)``, arrays over the ``n_θ`` Fourier modes, of any other linear
    rim force that commutes with rotations, ``Û_m e^{imθ} ↦ α_m Û_m e^{imθ} + β_m conj(Û_m)
    e^{i(2-m)θ}`` (the traction rows subtract it): the bending cable's, linearised at the unit
    circle (docs/theory.md "The bending cable"; away from the grid's shortest waves it is the
    line tension ``-K/2`` plus ``-½K m² (2-m)²`` on both coefficients, a stiffness ``K m⁴/2``)."""
    n_r, n = grid.n_r, grid.n_theta
    reps, parts, Mb, Dp, rinv0, pc = _navier_pieces(n_r, n)
    K = reps.size
    Bm = B - 0.5

    def side(d):
        nyq = jnp.asarray(d["nyq"])[:, None, None]
        eye = jnp.eye(n_r, dtype=dtype)
        shear = jnp.where(nyq, eye, _assemble(Mb, d["shear"], d["parity"], dtype))
        bulk = jnp.where(nyq, 0.0, _assemble(Mb, d["bulk"], d["parity"], dtype))
        bbulk = jnp.where(nyq, 0.0, _assemble(Mb, d["bbulk"], d["parity"], dtype))
        A = p0 * (shear + (2 * B - 1) * bulk)
        Bb = p0 * (2 * B - 1) * bbulk
        # traction rows: ½(D_p[0] - k̃ e0/r0) (shear), ½(D_p[0] + k̃ e0/r0) (bulk), ½(D_p[0] - k̃₋₋ e0/r0)
        d0 = jnp.asarray(Dp[d["parity"]][:, 0, :], dtype)
        e0 = jnp.zeros((n_r,), dtype).at[0].set(1.0)
        k0 = jnp.asarray(0.5 * d["k0"] * rinv0, dtype)[:, None]
        kmm = jnp.asarray(0.5 * d["kmm"] * rinv0, dtype)[:, None]
        ta = p0 * ((0.5 * d0 - k0 * e0) + Bm * (0.5 * d0 + k0 * e0))
        tb = p0 * Bm * (0.5 * d0 - kmm * e0)
        A = A.at[:, 0, :].set(clamp_weight * p0 * e0 + (1 - clamp_weight) * ta)
        Bb = Bb.at[:, 0, :].set((1 - clamp_weight) * tb)
        return A, Bb

    Am, Bmm = side(pc["m"])
    Ap, Bp = side(pc["p"])
    M = jnp.zeros((K, 2 * n_r + 1, 2 * n_r + 1), dtype)
    M = M.at[:, :n_r, :n_r].set(Am).at[:, :n_r, n_r:2 * n_r].set(Bmm)
    M = M.at[:, n_r:2 * n_r, :n_r].set(Bp).at[:, n_r:2 * n_r, n_r:2 * n_r].set(Ap)
    M = M.at[:, 2 * n_r, 2 * n_r].set(1.0)
    if not (isinstance(cable, (int, float)) and cable == 0):
        half = 0.5 * (1 - clamp_weight) * jnp.asarray(cable, dtype)

        def signed(k):
            k = np.asarray(k) % n
            return np.where(2 * k == n, 0, np.where(2 * k > n, k - n, k)).astype(float)  # Nyquist: ∂_θ = 0

        m, mp = signed(reps), signed(parts)
        M = M.at[:, 0, 0].add(half * jnp.asarray(m * m, dtype))
        M = M.at[:, 0, n_r].add(-half * jnp.asarray(m * mp, dtype))
        M = M.at[:, n_r, n_r].add(half * jnp.asarray(mp * mp, dtype))
        M = M.at[:, n_r, 0].add(-half * jnp.asarray(m * mp, dtype))
    if rim_response is not None:  # a linearised rim force α_m Û_m e^{imθ} + β_m conj(Û_m) e^{i(2-m)θ}
        alpha, beta = (jnp.asarray(x, dtype) * (1 - clamp_weight) for x in rim_response)
        M = M.at[:, 0, 0].add(-alpha[reps]).at[:, 0, n_r].add(-beta[parts])
        M = M.at[:, n_r, n_r].add(-alpha[parts]).at[:, n_r, 0].add(-beta[reps])
    if free:
        _, _, _, W = _radial(n_r, n)
        r = grid._t["r"]
        col = np.full(n_r, float(n))
        col[0] = 0.0  # the multipliers act on the interior rows only
        # pair {2, 0} (index 1): conj(R̂_0) += n Λ', gauge Σ W conj(Û_0) = conj(g1 + i g2)
        M = M.at[1, n_r:2 * n_r, 2 * n_r].set(jnp.asarray(col, dtype))
        M = M.at[1, 2 * n_r, 2 * n_r].set(0.0).at[1, 2 * n_r, n_r:2 * n_r].set(jnp.asarray(W, dtype))
        # pair {1} (index 0): R̂_1 += n r λ', conj(R̂_1) -= n r λ' (λ' = i λ3); gauge (Wr·Û - Wr·V)/2 = i g3
        M = M.at[0, :n_r, 2 * n_r].set(jnp.asarray(col * r, dtype))
        M = M.at[0, n_r:2 * n_r, 2 * n_r].set(jnp.asarray(-col * r, dtype))
        M = M.at[0, 2 * n_r, 2 * n_r].set(0.0)
        M = M.at[0, 2 * n_r, :n_r].set(jnp.asarray(0.5 * W * r, dtype))
        M = M.at[0, 2 * n_r, n_r:2 * n_r].set(jnp.asarray(-0.5 * W * r, dtype))
    return M


class NavierPreconditioner(eqx.Module):
    """Inverses of the Navier pair blocks; ``apply(res, gauge)`` solves the flat linear
    collocation system for ``(w, λ)`` (the inverse of the operator at a flat, uniform state).

    The blocks are inverted once, outside every loop, and applied as batched matrix
    products: a triangular solve inside the Newton–GMRES loops deadlocked XLA:CPU's
    thread pool at 96×192 and larger (the solve is only a preconditioner, so an explicit
    inverse costs no accuracy in the answer).
    """

    inv: Array
    free: bool = eqx.field(static=True)
    n_r: int = eqx.field(static=True)
    n_theta: int = eqx.field(static=True)

    @classmethod
    def build(cls, grid: DiskGrid, B, p0, clamp_weight: float, free: bool, dtype, cable=0.0, rim_response=None):
        M = navier_blocks(grid, B, p0, clamp_weight, free, dtype, cable, rim_response)
        return cls(jnp.linalg.inv(M), free, grid.n_r, grid.n_theta)

    def apply(self, res: Float[Array, "n_r n_theta 2"], gauge: Float[Array, " 3"]):
        n_r, n = self.n_r, self.n_theta
        reps, parts = _pairs(n)
        R = jnp.fft.fft(res[..., 0] + 1j * res[..., 1], axis=1)  # (n_r, n)
        top = R[:, reps].T  # (K, n_r)
        bot = jnp.conj(R[:, parts]).T
        extra = jnp.zeros((reps.size, 1), R.dtype)
        if self.free:
            extra = extra.at[1, 0].set(jnp.conj(gauge[0] + 1j * gauge[1])).at[0, 0].set(1j * gauge[2])
        rhs = jnp.concatenate([top, bot, extra], axis=1)  # (K, 2n_r+1) complex
        x = jnp.einsum("kij,kj->ki", self.inv, jnp.real(rhs)) + 1j * jnp.einsum("kij,kj->ki", self.inv, jnp.imag(rhs))
        # columns: the representatives' modes, then the partners of the non-self pairs; a static
        # gather puts them in FFT order (gathers transpose cleanly, scatters do not)
        cols = jnp.concatenate([x[:, :n_r], jnp.conj(x[1:-1, n_r:2 * n_r])], axis=0)  # (n, n_r)
        order = np.argsort(np.concatenate([reps, parts[1:-1]]))
        U = cols[order].T
        u = jnp.fft.ifft(U, axis=1)
        w = jnp.stack([jnp.real(u), jnp.imag(u)], -1)
        if self.free:
            lam12 = jnp.conj(x[1, 2 * n_r])
            lam = jnp.stack([jnp.real(lam12), jnp.imag(lam12), jnp.real(-1j * x[0, 2 * n_r])])
        else:
            lam = gauge
        return w, lam.astype(gauge.dtype)


def _vec(c):
    """A complex field as its real Cartesian components ``(..., 2)``."""
    return jnp.stack([jnp.real(c), jnp.imag(c)], -1)
