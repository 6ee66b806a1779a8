"""Fractional reachability: transition matrices, ``C_T``, the Gramian and Theorem 4.

For a loop ``x[k+1] = Σ_{j=0}^{k} Ã_j x[k−j] + B ũ[k]`` (Proposition 2, with
the matrix kernels of :class:`~ecogsteer.model.MemoryLoop`) the state is

    x[T] = G_T x0 + Σ_{j=0}^{T−1} G_{T−1−j} B ũ[j],
    G_0 = I,  G_k = Σ_{j=0}^{k−1} Ã_j G_{k−1−j}.

Column order (errata 2): the block of ``C_T`` that multiplies ``ũ[j]`` is
``G_{T−1−j} B``.  :func:`reachability_matrix` returns that *time order* by
default, so ``x[T] − G_T x0 = C_T · vec(ũ)`` with ``vec(ũ) = ũ.reshape(-1)``
(``ũ`` of shape ``(T, p)``); ``order="paper"`` gives the printed
``[G_0 B … G_{T−1} B]``, which multiplies the inputs in reverse time order.

The minimum-energy input uses the **right** pseudo-inverse (errata 1),
``ũ = C_Tᵀ (C_T C_Tᵀ)⁻¹ (x_d − G_T x0)``, with the ``n × n`` Gramian
``W_T = C_T C_Tᵀ = Σ_k H_k H_kᵀ`` (``H_k = G_k B``) factored as ``RᵀR`` with
``R`` as accurate as the factor of a thin QR of ``C_Tᵀ``; no ``Tp × Tp``
matrix is ever formed.  For α = 0 everything reduces to the classical
controllability matrix ``[B, AB, …, A^{T−1}B]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg
from scipy.linalg import blas

from .model import MemoryLoop, propagate

__all__ = [
    "transition_matrices",
    "impulse_blocks",
    "reachability_matrix",
    "gramian",
    "GramianInfo",
    "gramian_info",
    "MinEnergyResult",
    "min_energy_input",
]


def transition_matrices(loop: MemoryLoop, horizon: int, memory=None, method: str = "auto") -> np.ndarray:
    """The fractional state-transition matrices ``G_0 … G_T`` (Theorem 4).

    Returns
    -------
    ndarray, shape (T+1, n, n)
    """
    return propagate(loop, np.eye(loop.n), horizon=horizon, memory=memory, method=method)


def impulse_blocks(loop: MemoryLoop, horizon: int, memory=None, method: str = "auto") -> np.ndarray:
    """``H_k = G_k B`` for ``k = 0 … T−1``, shape (T, n, p)."""
    return propagate(loop, loop.B, horizon=horizon - 1, memory=memory, method=method)


def reachability_matrix(loop: MemoryLoop, horizon: int, memory=None, order: str = "time",
                        H: np.ndarray | None = None) -> np.ndarray:
    """The fractional reachability matrix ``C_T`` (Theorem 4, errata 2).

    Parameters
    ----------
    order : {"time", "paper"}
        ``"time"``: block ``j`` is ``G_{T−1−j} B`` and multiplies ``ũ[j]``.
        ``"paper"``: block ``j`` is ``G_j B`` as printed (reverse time order).

    Returns
    -------
    ndarray, shape (n, T p)
    """
    if H is None:
        H = impulse_blocks(loop, horizon, memory)
    if order == "time":
        H = H[::-1]
    elif order != "paper":
        raise ValueError(f"order must be 'time' or 'paper', got {order!r}")
    return np.concatenate(list(H), axis=1) if len(H) else np.zeros((loop.n, 0))


def gramian(H: np.ndarray) -> np.ndarray:
    """Reachability Gramian ``W_T = Σ_k H_k H_kᵀ = C_T C_Tᵀ`` from blocks ``H`` (T, n, p)."""
    T, n, p = H.shape
    Hm = np.ascontiguousarray(H.transpose(1, 0, 2)).reshape(n, T * p)
    return Hm @ Hm.T


@dataclass(frozen=True)
class GramianInfo:
    """Rank and conditioning of a Gramian, from its eigenvalues."""

    rank: int
    condition: float
    eigenvalues: np.ndarray
    tol: float


def gramian_info(W: np.ndarray, rtol: float | None = None) -> GramianInfo:
    """Numerical rank (eigenvalues above ``rtol·λ_max``) and 2-norm condition number of ``W``."""
    ev = np.linalg.eigvalsh((W + W.T) / 2)[::-1]
    n = W.shape[0]
    lam_max = float(ev[0]) if n else 0.0
    if rtol is None:
        rtol = n * np.finfo(float).eps * 10
    tol = rtol * lam_max
    rank = int(np.sum(ev > tol)) if lam_max > 0 else 0
    cond = float(lam_max / ev[-1]) if n and ev[-1] > 0 else float("inf")
    ev = ev.copy()
    ev.setflags(write=False)
    return GramianInfo(rank=rank, condition=cond, eigenvalues=ev, tol=tol)


@dataclass(frozen=True)
class MinEnergyResult:
    """Minimum-energy input of Theorem 4 (corrected) and its diagnostics."""

    u_tilde: np.ndarray      # (T, p)
    free_response: np.ndarray  # G_T x0, (n,)
    gramian: np.ndarray      # W_T, (n, n)
    rank: int
    condition: float
    reachable: bool
    residual: float          # ‖x_d − G_T x0 − C_T ũ‖₂ on the design loop


def _apply_C(H, v):
    # C_T ũ with time order: Σ_j G_{T−1−j} B ũ[j] = Σ_k H_k ũ[T−1−k] (one BLAS product per block)
    return np.matmul(H, v[::-1, :, None]).sum(axis=0)[:, 0]


def _apply_Ct(H, y):
    # C_Tᵀ y in time order: block j is (G_{T−1−j} B)ᵀ y = H_{T−1−j}ᵀ y
    return np.matmul(y, H)[::-1]


_CHUNK = 2 ** 20  # entries of H copied at a time when stacking blocks


def _gramian_chunked(H):
    # W_T = Σ_k H_k H_kᵀ by BLAS on chunks of blocks (no full copy of C_T)
    T, n, p = H.shape
    W = np.zeros((n, n), order="F")
    K = max(1, _CHUNK // (n * p))
    for k0 in range(0, T, K):
        Hc = H[k0 : k0 + K].transpose(1, 0, 2).reshape(n, -1)
        W = blas.dsyrk(1.0, Hc.T, beta=1.0, c=W, trans=1, lower=0, overwrite_c=1)  # W += Hc Hcᵀ
    W = np.triu(W)
    return W + np.triu(W, 1).T


#: Largest Gramian condition number for which the Cholesky factor of ``W_T`` is used.
_CHOL_MAX_COND = 1e8


def _well_conditioned_factor(H):
    """``(R, W)`` with ``W = W_T`` formed blockwise and ``R`` its Cholesky factor.

    Returned only when ``κ(W_T) <= 1e8`` (so ``κ(C_T) <= 1e4``); then ``R``
    differs from the factor of a thin QR of ``C_Tᵀ`` by ``O(ε κ(W_T))`` relative,
    which the refinement of :func:`min_energy_input` removes.  ``None`` otherwise.
    """
    W = _gramian_chunked(H)
    if not (W.size and np.all(np.isfinite(W))):
        return None
    try:
        R = linalg.cholesky(W, lower=False, check_finite=False)
    except linalg.LinAlgError:
        return None
    s = linalg.svd(R, compute_uv=False, check_finite=False)
    if s[-1] > 0 and (s[0] / s[-1]) ** 2 <= _CHOL_MAX_COND:
        return R, W, (s[0] / s[-1]) ** 2
    return None


def min_energy_input(loop: MemoryLoop, x0, xd, horizon: int, memory=None,
                     H: np.ndarray | None = None, refine: int = 1) -> MinEnergyResult:
    """Least-energy ``ũ`` with ``x[T] = x_d`` on a loop (Theorem 4, errata 1–2).

    The corrected Theorem 4 is ``ũ = C_Tᵀ W_T⁻¹ (x_d − G_T x0)`` with the
    Gramian ``W_T = C_T C_Tᵀ``.  Solving with the explicitly formed ``W_T``
    squares the condition number and loses the terminal accuracy on loops that
    grow fast.  The minimum-norm solution is computed from a thin QR
    factorisation ``C_Tᵀ = Q R`` (``Tp × n`` and ``n × n``; no ``Tp × Tp``
    matrix): ``W_T = RᵀR``, and with ``R = U S Vᵀ``, ``ũ = Q U S⁻¹ Vᵀ b``.
    When ``W_T`` is well conditioned (``κ(W_T) <= 1e8``) the same solution is
    obtained faster without ``Q``: ``R`` is the Cholesky factor of ``W_T``
    (formed blockwise) and ``ũ = C_Tᵀ V S⁻² Vᵀ b`` (semi-normal equations),
    with ``C_T`` applied blockwise.  The Gramian's rank and
    condition number are those of ``S²``.  When ``rank W_T < n`` the target is
    not reachable and the result is the least-squares compromise of minimum
    norm (``reachable`` is False).  Steps of iterative refinement with ``C_T``
    applied blockwise (``refine``; at least two on the Cholesky route when
    ``κ(W_T) > 1e4``) polish the terminal residual to rounding level; they
    stop early once the residual is at the rounding level of ``C_T ũ`` itself
    (``ε ‖C_T‖ ‖ũ‖``), where another step cannot improve it.

    Parameters
    ----------
    loop : MemoryLoop
        The loop the input is designed on (e.g. the achieved loop).
    x0, xd : array_like, shape (n,)
    horizon : int
        ``T``: inputs ``ũ[0] … ũ[T−1]``.
    memory : None or int
        Memory of the design loop.
    H : ndarray, optional
        Precomputed blocks ``G_k B`` (T, n, p).
    """
    n = loop.n
    x0 = np.asarray(x0, float)
    xd = np.asarray(xd, float)
    if H is None:
        # one pass for both: the columns [B | x0] give G_k B (k < T) and G_T x0
        X = propagate(loop, np.column_stack([loop.B, x0]), horizon=horizon, memory=memory)
        H, free = X[:-1, :, :-1], X[-1, :, -1].copy()
    else:
        free = propagate(loop, x0, horizon=horizon, memory=memory)[-1]
    T, _, p = H.shape
    b = xd - free
    factor = _well_conditioned_factor(H)
    if factor is not None:
        # semi-normal equations: ũ = C_Tᵀ V S⁻² Vᵀ b, C_T applied blockwise
        R, W, kappa = factor
        # the first solve is accurate to O(ε κ(W_T)); one more step when that is not tiny
        Ct, steps = None, refine if kappa <= 1e4 else max(refine, 2)
    else:
        # fast-growing loops: thin Householder QR of C_Tᵀ, ũ = Q U S⁻¹ Vᵀ b
        Ct = np.ascontiguousarray(H[::-1].transpose(0, 2, 1)).reshape(T * p, n)  # C_Tᵀ, time order
        Q, R = linalg.qr(Ct, mode="economic", check_finite=False)
        W, steps = R.T @ R, refine
    U, S, Vt = linalg.svd(R, check_finite=False)
    tol = (S[0] if S.size else 0.0) * max(n, T * p) * np.finfo(float).eps
    r = int(np.sum(S > tol)) if S.size and S[0] > 0 else 0

    if Ct is None:
        def solve(rhs):
            return _apply_Ct(H, Vt[:r].T @ ((Vt[:r] @ rhs) / S[:r] ** 2))

        def apply_C(v):
            return _apply_C(H, v)
    else:
        def solve(rhs):
            return (Q @ (U[:, :r] @ ((Vt[:r] @ rhs) / S[:r]))).reshape(T, p)

        def apply_C(v):
            return Ct.T @ v.ravel()

    v = solve(b)
    res = b - apply_C(v)
    # below this the computed residual is rounding in C_T ũ itself: refining cannot improve it
    floor = np.finfo(float).eps * (S[0] if S.size else 0.0)
    for _ in range(steps):
        if np.linalg.norm(res) <= floor * np.linalg.norm(v):
            break
        v = v + solve(res)
        res = b - apply_C(v)
    u_tilde = np.ascontiguousarray(v)
    residual = float(np.linalg.norm(res))
    W.setflags(write=False)
    cond = float((S[0] / S[-1]) ** 2) if S.size and S[-1] > 0 else float("inf")
    return MinEnergyResult(u_tilde=u_tilde, free_response=free, gramian=W, rank=r,
                           condition=cond, reachable=r == n, residual=residual)
