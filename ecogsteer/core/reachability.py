"""Fractional reachability: transition matrices, ``C_T``, the Gramian and Theorem 4.

For a loop ``x[k+1] = Σ_{j=0}^{k} Ã_j x[k−j] + B ũ[k]`` (Proposition 2, with
the matrix kernels of :class:`~ecogsteer.core.model.MemoryLoop`) the state is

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

On unstable loops (issue 9; ``docs/steering-design.md``) the blocks grow like
``ρ^k`` and a float64 ``W_T`` keeps only the growing directions.  Then
:func:`reachability_rank` decides the rank on growth-deflated blocks (or on a
pre-stabilised loop, which has the same reachable set), and
:func:`min_energy_prestabilised` computes the same minimum-energy input through
stable maps only (``u = w − L x`` with ``N(α, A − BL)`` stable, projected PCG);
:func:`min_energy_steering` chooses between the two by a cheap test
(``κ(W_T) <= 1e8``, and the design loop's amplification times ``2⁻⁵³`` well below the tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import fft as sp_fft
from scipy import linalg
from scipy.linalg import blas

from ..errors import DivergenceError
from ._threads import blas_limit, one_blas_thread
from .model import MemoryLoop, _network_of_loop, as_loop, as_network, propagate

__all__ = [
    "transition_matrices",
    "impulse_blocks",
    "reachability_matrix",
    "gramian",
    "GramianInfo",
    "gramian_info",
    "MinEnergyResult",
    "min_energy_input",
    "RankInfo",
    "reachability_rank",
    "min_energy_prestabilised",
    "min_energy_steering",
    "recursion_floor",
]


def transition_matrices(loop: MemoryLoop, horizon: int, memory=None, method: str = "auto") -> np.ndarray:
    """The fractional state-transition matrices ``G_0 … G_T`` (Theorem 4).

    Returns
    -------
    ndarray, shape (T+1, n, n)

    Examples
    --------
    For α = 0 these are the powers of ``A``:

    >>> from ecogsteer.core.model import DTLFON
    >>> transition_matrices(DTLFON([0.0], [[0.5]]), 3).ravel().tolist()
    [1.0, 0.5, 0.25, 0.125]
    """
    loop = as_loop(loop)
    return propagate(loop, np.eye(loop.n), horizon=horizon, memory=memory, method=method)


def impulse_blocks(loop: MemoryLoop, horizon: int, memory=None, method: str = "auto") -> np.ndarray:
    """``H_k = G_k B`` for ``k = 0 … T−1``, shape (T, n, p); ``loop`` as :func:`~ecogsteer.core.model.as_loop` accepts."""
    loop = as_loop(loop)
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

    Examples
    --------
    For α = 0 this is the controllability matrix ``[A^{T−1}B … AB, B]`` (time order):

    >>> from ecogsteer.core.model import DTLFON
    >>> reachability_matrix(DTLFON([0.0], [[2.0]]), 3).tolist()
    [[4.0, 2.0, 1.0]]
    """
    loop = as_loop(loop)
    if H is None:
        H = impulse_blocks(loop, horizon, memory)
    if order == "time":
        H = H[::-1]
    elif order != "paper":
        raise ValueError(f"order must be 'time' or 'paper', got {order!r}")
    return np.concatenate(list(H), axis=1) if len(H) else np.zeros((loop.n, 0))


def gramian(H, horizon: int | None = None, memory=None) -> np.ndarray:
    """Reachability Gramian ``W_T = Σ_k H_k H_kᵀ = C_T C_Tᵀ`` (Theorem 4).

    Parameters
    ----------
    H : ndarray (T, n, p), or a model
        The blocks ``H_k = G_k B`` (:func:`impulse_blocks`); or a model (any
        form :func:`~ecogsteer.core.model.as_loop` accepts) with ``horizon``.
    horizon : int, optional
        ``T``, with a model.
    memory : None or int
        Memory of the model's loop.

    Examples
    --------
    For α = 0, ``W_T = Σ_{k<T} A^k B Bᵀ (A^k)ᵀ``:

    >>> from ecogsteer.core.model import DTLFON
    >>> gramian(DTLFON([0.0], [[0.5]]), 3).tolist()
    [[1.3125]]
    """
    if horizon is not None or not isinstance(H, np.ndarray):
        if horizon is None:
            raise TypeError("gramian: give the blocks H (T, n, p), or a model with horizon=")
        H = impulse_blocks(as_loop(H), horizon, memory)
    elif H.ndim != 3:
        raise ValueError(f"gramian: the blocks H must have shape (T, n, p), got {H.shape}")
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
    """Minimum-energy input of Theorem 4 (corrected) and its diagnostics.

    ``algorithm`` names the route: ``"gramian-cholesky"`` / ``"gramian-qr"``
    (:func:`min_energy_input` on the design loop itself) or ``"prestabilised"``
    (:func:`min_energy_prestabilised`; then ``gramian``, ``rank``, ``condition``
    and ``margin`` are those of ``C_T`` of the pre-stabilised loop, which has the
    same reachable set, and ``x``, ``u``, ``L`` are set).
    """

    u_tilde: np.ndarray      # (T, p)
    free_response: np.ndarray  # G_T x0, (n,)
    gramian: np.ndarray      # W_T, (n, n)
    rank: int
    condition: float
    reachable: bool
    residual: float          # ‖x_d − G_T x0 − C_T ũ‖₂ on the design loop
    algorithm: str = "gramian-cholesky"
    margin: float | None = None      # σ_min/σ_max of C_T (scale-aware, see reachability_rank)
    x: np.ndarray | None = None      # (T+1, n) design trajectory, computed through stable maps
    u: np.ndarray | None = None      # (T, p) applied input of the original network (prestabilised)
    L: np.ndarray | None = None      # (p, n) pre-stabilising gain, or (J+1, p, n) memory gain (prestabilised)
    iterations: int = 0              # PCG iterations (prestabilised)
    optimality: float | None = None  # relative projected gradient of the energy at the solution
    choice: str = ""                 # why this algorithm (min_energy_steering's cheap test)
    gain: object = None              # StabilisingGain of the pre-stabilisation (prestabilised)


def _transposed_C(H):
    """``C_Tᵀ`` (T p × n, time order: rows of block j are ``(G_{T−1−j} B)ᵀ``) as one contiguous array."""
    T, n, p = H.shape
    return np.ascontiguousarray(H[::-1].transpose(0, 2, 1)).reshape(T * p, n)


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


@one_blas_thread
def min_energy_input(loop: MemoryLoop, x0, xd, horizon: int, memory=None,
                     H: np.ndarray | None = None, refine: int = 1, method: str = "auto") -> MinEnergyResult:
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
    method : {"auto", "gramian", "prestabilised"}
        ``"gramian"``: the construction above.  ``"prestabilised"``:
        :func:`min_energy_prestabilised` with a gain from
        :func:`~ecogsteer.core.feedback.stabilising_gain` (loops of a single network,
        ``N(α, A, B)``, only).  ``"auto"`` (default) takes the Gramian when the
        cheap test passes — the Cholesky factor of ``W_T`` exists with
        ``κ(W_T) <= 1e8`` — and otherwise the pre-stabilised design when the loop
        is a network's and a stabilising gain is found, else the thin-QR route.

    Examples
    --------
    >>> import numpy as np
    >>> from ecogsteer.core.model import DTLFON
    >>> net = DTLFON([0.5, 0.5], [[-0.5, 0.1], [0.0, -0.4]])
    >>> me = min_energy_input(net.loop(), [0.0, 0.0], [1.0, 1.0], 20)
    >>> me.algorithm, me.rank, bool(me.residual < 1e-12)
    ('gramian-cholesky', 2, True)
    """
    if method not in ("auto", "gramian", "prestabilised"):
        raise ValueError(f"method must be 'auto', 'gramian' or 'prestabilised', got {method!r}")
    loop = as_loop(loop)
    x0 = np.asarray(x0, float)
    xd = np.asarray(xd, float)
    network = _network_of_loop(loop)
    if method == "prestabilised":
        if network is None:
            raise ValueError("the pre-stabilised design needs the loop of a network N(alpha, A, B)")
        return min_energy_steering(network, loop, x0, xd, horizon, memory=memory, method="prestabilised")
    H, free = _blocks_and_free(loop, x0, horizon, memory, H)
    factor = _well_conditioned_factor(H)
    if factor is None and method == "auto" and network is not None:
        return min_energy_steering(network, loop, x0, xd, horizon, memory=memory, H=H, free=free)
    return _gramian_design(H, free, xd, factor, refine)


def _blocks_and_free(loop, x0, horizon, memory, H=None):
    """``(H, G_T x0)``: blocks ``G_k B`` (k < T) and the free response, in one pass when ``H`` is not given."""
    if H is None:
        # one pass for both: the columns [B | x0] give G_k B (k < T) and G_T x0
        X = propagate(loop, np.column_stack([loop.B, x0]), horizon=horizon, memory=memory)
        return X[:-1, :, :-1], X[-1, :, -1].copy()
    return H, propagate(loop, x0, horizon=horizon, memory=memory)[-1]


def _gramian_design(H, free, xd, factor, refine=1):
    """The Gramian construction of :func:`min_energy_input` (Cholesky route when ``factor`` is given)."""
    T, n, p = H.shape
    b = xd - free
    if factor is not None:
        # semi-normal equations: ũ = C_Tᵀ V S⁻² Vᵀ b, C_T applied blockwise
        R, W, kappa = factor
        # the first solve is accurate to O(ε κ(W_T)); one more step when that is not tiny
        Ct, steps = None, refine if kappa <= 1e4 else max(refine, 2)
    else:
        # fast-growing loops: thin Householder QR of C_Tᵀ, ũ = Q U S⁻¹ Vᵀ b
        Ct = _transposed_C(H)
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
    margin = float(S[-1] / S[0]) if S.size and S[0] > 0 else 0.0
    return MinEnergyResult(u_tilde=u_tilde, free_response=free, gramian=W, rank=r,
                           condition=cond, reachable=r == n, residual=residual,
                           algorithm="gramian-cholesky" if Ct is None else "gramian-qr", margin=margin)


# --------------------------------------------------------------------------- scale-aware rank


@dataclass(frozen=True)
class RankInfo:
    """Numerical rank of ``C_T`` decided on a well-scaled basis, and its margin.

    ``margin = σ_n / σ_1`` of the (growth-deflated) ``C_T``; the rank counts the
    singular values above ``tol · σ_1``.  ``method`` says how it was decided.
    """

    rank: int
    margin: float
    tol: float
    method: str
    singular_values: np.ndarray

    def as_dict(self) -> dict:
        return {"rank": int(self.rank), "margin": float(self.margin), "tol": float(self.tol),
                "method": self.method}


def _rank_tol(n, T, p):
    return max(n, T * p) * np.finfo(float).eps


def reachability_rank(H: np.ndarray, rank_B: int | None = None) -> RankInfo:
    """Rank of ``C_T = [G_{T−1}B … G_0 B]`` that growth cannot fool (issue 9).

    The blocks are given as ``H`` (T, n, p), ``H_k = G_k B``, preferably of a
    *pre-stabilised* loop ``u = w − L x``: feedback does not change the set of
    states reachable from 0 in ``T`` steps (every input sequence of one loop is
    an input sequence of the other), so the rank is that of the original
    network and of the achieved loop.  Blocks that grow are deflated,
    ``H_k ← H_k · min(1, ‖H_0‖/‖H_k‖)``: a column scaling, which leaves the
    rank unchanged, and keeps the early blocks — the only ones that carry the
    directions that growth swamps in a float64 ``W_T`` — at full weight;
    decaying blocks are not inflated (their rounding would be).  With
    ``rank B = n`` the rank is ``n`` for every ``T >= 1`` (``G_0 B = B``).

    The singular values come from the eigenvalues of the deflated Gramian when
    the margin is at least 1e-6 (well above the ``√ε`` that squaring
    resolves), and from a thin QR of the deflated ``C_Tᵀ`` otherwise.

    Examples
    --------
    >>> import numpy as np
    >>> H = np.stack([np.eye(2) * 10.0 ** k for k in range(40)])  # growth 1e39
    >>> reachability_rank(H).rank
    2
    """
    H = np.asarray(H, float)
    T, n, p = H.shape
    if T == 0 or n == 0:
        return RankInfo(0, 0.0, 0.0, "empty", np.zeros(0))
    norms = np.linalg.norm(H.reshape(T, -1), axis=1)
    h0 = norms[0] if norms[0] > 0 else max(float(norms.max()), 1e-300)
    scale = np.minimum(1.0, h0 / np.where(norms > 0, norms, h0))
    deflated = bool(np.any(scale < 1.0))
    Hs = H * scale[:, None, None] if deflated else H
    tol = _rank_tol(n, T, p)
    W = _gramian_chunked(Hs)
    ev = np.clip(np.linalg.eigvalsh(W)[::-1], 0.0, None)
    sv = np.sqrt(ev)
    method = "Gramian of the growth-deflated blocks" if deflated else "Gramian of the blocks"
    if not (sv[0] > 0 and sv[-1] / sv[0] >= 1e-6):
        Ct = _transposed_C(Hs)
        sv = linalg.svd(linalg.qr(Ct, mode="r", check_finite=False)[0][:n], compute_uv=False,
                        check_finite=False)
        method = "thin QR of the " + ("growth-deflated " if deflated else "") + "C_T^T"
    rank = int(np.sum(sv > tol * sv[0])) if sv[0] > 0 else 0
    margin = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    if rank_B is not None and rank_B == n and rank < n:
        rank, method = n, method + "; rank B = n"
    sv.setflags(write=False)
    return RankInfo(rank, margin, tol, method, sv)


# --------------------------------------------------------------------------- pre-stabilised design


class _BlockToeplitz:
    """A causal block-Toeplitz operator ``y[k] = Σ_{t<=k} m_t v[k−t]`` on ``k < T`` by FFT."""

    def __init__(self, m):
        T = m.shape[0]
        self.T = T
        self.N = sp_fft.next_fast_len(2 * T, real=True)
        self.mh = sp_fft.rfft(m, self.N, axis=0)                      # (F, p, q)

    def __call__(self, v):
        # v: (T, p, k)
        vh = sp_fft.rfft(v, self.N, axis=0)
        return sp_fft.irfft(np.matmul(self.mh, vh), self.N, axis=0)[: self.T]

    def T_(self, y):
        # adjoint: v[j] = Σ_{k>=j} m_{k−j}ᵀ y[k] (the padding N >= 2T keeps the correlation exact)
        yh = sp_fft.rfft(y, self.N, axis=0)
        out = np.conj(np.matmul(np.conj(yh).transpose(0, 2, 1), self.mh)).transpose(0, 2, 1)
        return sp_fft.irfft(out, self.N, axis=0)[: self.T]


class _CirculantInverse:
    """``(CᵀC)⁻¹`` for the T. Chan circulant ``C`` of a lower block-Toeplitz ``M`` (PCG preconditioner).

    ``c_t = (1 − t/T) m_t``: the circulant closest to ``M`` in the Frobenius
    norm.  Applied by FFT with one Hermitian ``p × p`` matrix per frequency.
    """

    def __init__(self, m):
        T, p, _ = m.shape
        self.T = T
        c = (1.0 - np.arange(T) / T)[:, None, None] * m
        ch = sp_fft.rfft(c, T, axis=0)                                # (F, p, p)
        G = np.matmul(np.conj(ch).transpose(0, 2, 1), ch)
        G += (1e-13 * np.abs(G).max()) * np.eye(p)
        self.Ginv = np.linalg.inv(G)

    def __call__(self, r):
        rh = sp_fft.rfft(r, self.T, axis=0)                           # r: (T, p, k)
        return sp_fft.irfft(np.matmul(self.Ginv, rh), self.T, axis=0)


def _range_basis(H, Ct):
    """Orthonormal basis of ``range(C_Tᵀ)`` and ``C_T = Rᵀ Qᵀ``: CholeskyQR2 if ``κ(W_T) <= 1e8``, else Householder."""
    W = _gramian_chunked(H)
    try:
        R = linalg.cholesky(W, lower=False, check_finite=False)
        s = linalg.svd(R, compute_uv=False, check_finite=False)
        ok = s[-1] > 0 and (s[0] / s[-1]) ** 2 <= _CHOL_MAX_COND
    except linalg.LinAlgError:
        ok = False
    if ok:
        Q = linalg.solve_triangular(R, Ct.T, trans=1, lower=False, check_finite=False).T  # Ct R⁻¹
        R2 = linalg.cholesky(Q.T @ Q, lower=False, check_finite=False)
        Q = linalg.solve_triangular(R2, Q.T, trans=1, lower=False, check_finite=False).T
        return Q, R2 @ R, W
    Q, R = linalg.qr(Ct, mode="economic", check_finite=False)
    return Q, R, W


def min_energy_prestabilised(network, x0, xd, horizon: int, L, K=None, alpha_d=None, memory=None,
                             tol: float = 1e-13, maxiter: int | None = None) -> MinEnergyResult:
    """Minimum-energy steering computed through stable maps only (issue 9).

    Minimises ``Σ_k ‖ũ[k]‖²`` over the inputs of the network ``N(α, A, B)``
    such that its state reaches ``x[T] = x_d``, where

        ũ[k] = u[k] + K x[k] + B⁺ Σ_{j=0}^{min(k,J)} D̃_{j+1} x[k−j]     (Theorem 3)

    (``K = 0`` and ``α_d = α`` by default, i.e. ``ũ = u``: the network's own
    minimum-energy input).  With full memory this is exactly the corrected
    Theorem 4 on the achieved loop: the achieved loop *is* the network under
    the Theorem-3 law, so ``(x, ũ)`` is a trajectory of the one iff ``(x, u)``
    is one of the other, with the same ``x``.

    **Why it stays accurate.**  On an unstable achieved loop the blocks of
    ``C_T`` grow like ``ρ^k`` and ``W_T`` has condition ``~ρ^{2T}``.  Here the
    input is written ``u = w − L x`` with ``L`` such that ``N(α, A − BL)`` is
    stable (e.g. :func:`~ecogsteer.core.feedback.stabilising_gain`; ``L = 0`` when
    the network itself is stable).  Then

    * ``x = F x0 + Φ w``, with ``Φ`` the impulse blocks ``H_k = G^L_k B`` of the
      stable loop: the terminal constraint ``C^L w = x_d − G^L_T x0`` is well
      conditioned and its rank is that of ``C_T`` (feedback keeps the
      reachable set); the rank and its margin are reported from it;
    * ``ũ = M w + c`` with ``M = I + S Φ`` causal block-Toeplitz with blocks
      ``m_0 = I``, ``m_t = (K − L) H_{t−1} + B⁺ Σ_i D̃_{i+1} H_{t−1−i}`` — a
      stable map too.  ``M`` itself is as ill conditioned as the achieved loop
      is unstable (``M⁻¹`` is the achieved loop), but only in the few
      directions that change ``x[T]``: on the null space of ``C^L`` its
      condition is moderate (measured 20–700 on the issue's examples, against
      ``κ(M) ~ 1e15``), because a trajectory that starts and ends at 0 with a
      small ``ũ`` cannot grow.

    The equality-constrained least squares ``min ‖M w + c‖ s.t. C^L w = b`` is
    solved by the null-space method: ``w = w_0 + z``, ``w_0`` the minimum-norm
    solution of the constraint (orthonormal basis of ``range(C^{Lᵀ})`` by
    CholeskyQR2, or Householder QR when ``κ(W^L) > 1e8``), and ``z`` by
    preconditioned conjugate gradients on the projected normal equations, with
    ``M`` and ``Mᵀ`` applied by FFT and the projected inverse of the T. Chan
    block-circulant approximation of ``MᵀM`` as the preconditioner (clustered
    spectrum plus at most ``n`` outliers from the projection).  A last step
    puts ``x[T]`` on ``x_d`` with the stable ``C^L``; ``x`` is then obtained by
    propagating the stable loop, and ``ũ``, ``u`` from it.  No transition power
    of the unstable loop is ever formed.

    Parameters
    ----------
    network : DTLFON
    x0, xd : array_like, shape (n,)
    horizon : int
    L : array_like, shape (p, n) or (J+1, p, n)
        Pre-stabilising gain; or, with full memory and ``B`` of full row rank,
        the deadbeat memory gain of :func:`~ecogsteer.core.feedback.memory_gain`
        (``u = w − Σ_j L_j x[k−j]``, closed loop
        :func:`~ecogsteer.core.feedback.deadbeat_loop`), for networks that no
        static gain stabilises (orders above 2).
    K : array_like, shape (p, n), optional
        Theorem-1 gain of the law (default 0).
    alpha_d : array_like, optional
        Target orders for the memory compensation ``D̃ = D^{α_d} − D^α`` (default ``α``).
    memory : None or int
        ``J``: the network's memory and the compensation keep lags ``0 … J``.
    tol : float
        PCG stops when the preconditioned residual norm drops by this factor.

    Returns
    -------
    MinEnergyResult
        ``algorithm = "prestabilised"``; ``x`` (design trajectory), ``u``
        (applied input ``w − L x``), ``L``, ``iterations`` and ``optimality``
        (relative projected gradient) are set; ``gramian``/``condition``/``rank``/
        ``margin`` describe ``C^L``.

    Examples
    --------
    >>> import numpy as np
    >>> from ecogsteer.core.model import DTLFON
    >>> net = DTLFON([0.5, 0.5], [[0.3, 0.1], [0.0, 0.2]])          # unstable
    >>> L = net.A + 0.25 * np.diag(2 ** net.alpha)                  # A − L stable
    >>> me = min_energy_prestabilised(net, [1.0, 0.0], [0.0, 1.0], 200, L)
    >>> me.rank, bool(np.linalg.norm(me.x[-1] - [0.0, 1.0]) < 1e-12)
    (2, True)
    """
    network = as_network(network, name="network")
    x0 = np.asarray(x0, float)
    xd = np.asarray(xd, float)
    design = _Prestabilised(network, horizon, L, K=K, alpha_d=alpha_d, memory=memory, x0=x0)
    _, x, u_tilde, u, it, optimality = design.solve(xd[:, None], x0[:, None], design.free0, tol, maxiter)
    S, r, n = design.S, design.r, network.n
    cond = float((S[0] / S[-1]) ** 2) if S.size and S[-1] > 0 else float("inf")
    return MinEnergyResult(
        u_tilde=u_tilde[..., 0], free_response=design.free0[-1, :, 0].copy(), gramian=design.W, rank=r,
        condition=cond, reachable=r == n, residual=float(np.linalg.norm(xd - x[-1, :, 0])),
        algorithm="prestabilised", margin=float(S[-1] / S[0]) if S.size and S[0] > 0 else 0.0,
        x=x[..., 0], u=u[..., 0], L=design.L, iterations=it, optimality=optimality)


class _Prestabilised:
    """The stable maps of :func:`min_energy_prestabilised`, set up once for any number of targets.

    ``solve(targets, x0s)`` returns, per column, the input ``w`` of the
    pre-stabilised loop that minimises ``Σ‖ũ‖²`` from ``x0`` to the target.
    """

    def __init__(self, network, horizon, L, K=None, alpha_d=None, memory=None, x0=None):
        from .fractional import causal_convolve, gl_weights
        from .model import DTLFON, as_memory

        J = self.J = as_memory(memory)
        n, p = network.n, network.p
        T = self.T = int(horizon)
        self.n, self.p, self.B = n, p, network.B
        L = np.asarray(L, float)
        K = np.zeros((p, n)) if K is None else np.asarray(K, float).reshape(p, n)
        if L.ndim == 3:
            # a memory gain u = w − Σ_j L_j x[k−j] (feedback.memory_gain): its closed loop must be a MemoryLoop
            if J is not None:
                raise ValueError("a memory pre-stabilising gain needs the full-memory network")
            from .feedback import deadbeat_loop

            self.L = L
            self.loop = deadbeat_loop(network, L)
        else:
            self.L = L = L.reshape(p, n)
            self.loop = DTLFON(network.alpha, network.A - network.B @ L, network.B).loop()
        lags = self.L if self.L.ndim == 3 else self.L[None]
        cols = network.B if x0 is None else np.column_stack([network.B, x0])
        X = propagate(self.loop, cols, horizon=T, memory=J)
        H = np.ascontiguousarray(X[:T, :, :p])
        self.free0 = X[:, :, p:] if x0 is not None else None        # (T+1, n, 1)
        del X
        n_terms = T if J is None else min(T, J + 1)
        Dt = None
        if alpha_d is not None:
            Dt = gl_weights(alpha_d, n_terms + 1)[1:] - gl_weights(network.alpha, n_terms + 1)[1:]
            if not np.any(Dt):
                Dt = None
        Bp = np.linalg.pinv(network.B) if Dt is not None else None

        def offset(y):
            # K y[k] − Σ_j L_j y[k−j] + B⁺ Σ_j D̃_{j+1} y[k−j] for a sequence y (T', n, m) -> (T', p, m)
            out = np.matmul(K, y) - _lag_product(lags, y)
            if Dt is not None:
                out += np.matmul(Bp, causal_convolve(y, Dt))
            return out

        self.offset = offset
        m = np.empty((T, p, p))
        m[0] = np.eye(p)
        if T > 1:
            m[1:] = offset(H[: T - 1])
        self.Mop = _BlockToeplitz(m)
        self.prec = _CirculantInverse(m)
        Ct = _transposed_C(H)                                    # C^Lᵀ, time order
        Q, R, W = _range_basis(H, Ct)
        del Ct
        W.setflags(write=False)
        self.W = W
        U, S, Vt = linalg.svd(R, check_finite=False)
        self.S, self.Vt = S, Vt
        self.r = int(np.sum(S > _rank_tol(n, T, p) * S[0])) if S.size and S[0] > 0 else 0
        self.Qr = Q @ U[:, : self.r]

    def particular(self, rhs):
        # minimum-norm w with C^L w = rhs (least squares when rank < n):  C^L = V S Uᵀ Qᵀ; rhs (n, k)
        r = self.r
        return (self.Qr @ ((self.Vt[:r] @ rhs) / self.S[:r, None])).reshape(self.T, self.p, -1)

    def project(self, v):
        flat = v.reshape(self.T * self.p, -1)
        return (flat - self.Qr @ (self.Qr.T @ flat)).reshape(v.shape)

    def solve(self, targets, x0s=None, free=None, tol=1e-13, maxiter=None):
        """``(w, x, ũ, u, iterations, optimality)`` for targets (n, k) from starts x0s (n, k) (None: 0)."""
        T, n, B = self.T, self.n, self.B
        k = targets.shape[1]
        if free is None:
            free = (np.zeros((T + 1, n, k)) if x0s is None
                    else propagate(self.loop, x0s, horizon=T, memory=self.J))
        c = self.offset(free[:T])
        b = targets - free[T]
        # the PCG loop is made of small products: extra BLAS threads only add hand-offs (and under
        # load on a shared 2-core machine they made the n = 32, T = 600 solve 10x slower)
        with blas_limit(1):
            w, it, optimality = _pcg(self.Mop, c, self.particular(b), self.project, self.prec, tol,
                                     200 + 10 * n if maxiter is None else maxiter)
        start = np.zeros((n, k)) if x0s is None else x0s
        x = propagate(self.loop, start, np.matmul(B, w), memory=self.J)
        for _ in range(2):                        # put x[T] on the target through the stable C^L
            miss = targets - x[-1]
            if np.linalg.norm(miss) <= 4 * np.finfo(float).eps * max(np.linalg.norm(targets), np.abs(x).max()):
                break
            dw = self.particular(miss)
            w = w + dw
            x = x + propagate(self.loop, np.zeros((n, k)), np.matmul(B, dw), memory=self.J)
        u_tilde = w + self.offset(x[:T])
        u = w - _lag_product(self.L if self.L.ndim == 3 else self.L[None], x[:T])
        return w, x, u_tilde, u, it, optimality


def _lag_product(L, y):
    """``Σ_{j=0}^{min(k,J)} L_j y[k−j]`` for lags ``L`` (J+1, p, n) and a sequence ``y`` (T', n, m) -> (T', p, m)."""
    out = np.matmul(L[0], y)
    for j in range(1, min(L.shape[0], y.shape[0])):
        out[j:] += np.matmul(L[j], y[:-j])
    return out


def _pcg(Mop, c, w0, project, prec, tol, maxiter):
    """Projected PCG for ``min ½‖M w + c‖²`` over ``w ∈ w0 + null(C)`` (``project``: onto null(C)).

    Arrays are (T, p, k): ``k`` independent problems run together (one step
    length per column).  The preconditioner is ``P G⁻¹ P`` with the Euclidean
    projector ``P``: symmetric and positive definite on ``null(C)``, and it
    differs from the constraint preconditioner by a term of rank ``<= n``.
    Returns ``(w, iterations, largest relative projected gradient)``.
    """
    z = np.zeros_like(w0)
    res = Mop.T_(Mop(w0) + c)                  # gradient of ½‖M w + c‖² at w0
    g0 = np.sqrt(np.sum(res ** 2, axis=(0, 1)))
    g = project(prec(project(res)))
    d = -g
    rg = np.sum(res * g, axis=(0, 1))
    rg0 = rg.copy()
    active = (rg > 0) & (rg > tol ** 2 * rg0)
    it = 0
    while it < maxiter and np.any(active):
        q = Mop.T_(Mop(d))
        dq = np.sum(d * q, axis=(0, 1))
        active &= dq > 0
        a = np.where(active, rg / np.where(dq > 0, dq, 1.0), 0.0)
        z += a * d
        res += a * q
        g = project(prec(project(res)))
        rg_new = np.sum(res * g, axis=(0, 1))
        beta = np.where(active, rg_new / np.where(rg > 0, rg, 1.0), 0.0)
        d = -g + beta * d
        rg = np.where(active, rg_new, rg)
        active &= (rg > 0) & (rg > tol ** 2 * rg0)
        it += 1
    w = w0 + project(z)
    grad = Mop.T_(Mop(w) + c)
    pg = np.sqrt(np.sum(project(grad) ** 2, axis=(0, 1)))
    gn = np.sqrt(np.sum(grad ** 2, axis=(0, 1)))
    return w, it, float(np.max(pg / np.maximum(np.maximum(g0, gn), 1e-300)))


#: The Gramian route forms ``x`` and ``u`` by a float64 recursion through the design loop: it is kept
#: only when that loop's amplification times ``2⁻⁵³`` stays below this fraction of the tolerance.
_RECURSION_MARGIN = 1e-2


def recursion_floor(design_loop: MemoryLoop, horizon: int) -> tuple[float, float]:
    """``(a, 2⁻⁵³ a)``: the design loop's amplification over the horizon and the rounding floor of a recursion.

    A float64 forward recursion through a loop carries the rounding of each
    step to ``x[T]`` multiplied by the loop's transition matrices, so its
    relative accuracy is no better than ``2⁻⁵³ · max_t a(t)``, ``a`` the
    amplification of :func:`ecogsteer.core.verify.amplification` (``inf`` when
    it leaves the float64 range).
    """
    from .verify import amplification

    a = float(np.max(amplification(as_loop(design_loop, name="design_loop"), horizon)[0]))
    return a, 2.0 ** -53 * a


@one_blas_thread
def min_energy_steering(network, design_loop: MemoryLoop, x0, xd, horizon: int, K=None, alpha_d=None,
                        memory=None, H: np.ndarray | None = None, free: np.ndarray | None = None,
                        method: str = "auto", tolerance: float = 1e-8) -> MinEnergyResult:
    """The minimum-energy input of a steering problem, by the algorithm a cheap test chooses.

    ``design_loop`` is the loop the input ``ũ`` is designed on (the achieved
    loop of ``network`` under the Theorem-3 law with gain ``K`` and target
    orders ``alpha_d``, truncated at ``memory``; see
    :func:`~ecogsteer.core.steering.achieved_loop`).

    The test (``method = "auto"``) asks what limits the accuracy.  The Gramian
    route forms the trajectory and ``u = ũ − K x − …`` by a float64 recursion
    through the design loop (the target network with full memory), whose
    rounding grows with that loop's amplification ``a_d`` over the horizon
    (:func:`recursion_floor`); so it is used only when ``2⁻⁵³ a_d <=
    10⁻² · tolerance`` *and* the Cholesky factor of ``W_T`` exists with
    ``κ(W_T) <= 1e8`` (fast, and accurate to ``O(ε κ(W_T))`` before
    refinement).  Otherwise — the design loop amplifies the recursion's
    rounding beyond the tolerance, ``W_T`` is too ill conditioned, or the
    blocks leave the float64 range — the design is computed by
    :func:`min_energy_prestabilised` (trajectory and ``u`` through stable maps
    only) with a
    gain from :func:`~ecogsteer.core.feedback.stabilising_gain` (``L = 0`` when the
    network is stable), or, when none exists and ``B`` has full row rank, with
    the deadbeat memory gain of :func:`~ecogsteer.core.feedback.memory_gain`.
    When no stabilising gain is found, the thin-QR
    Gramian route is the fallback and the rank is decided by
    :func:`reachability_rank` on the growth-deflated blocks.

    Returns
    -------
    MinEnergyResult
        With ``choice`` saying which branch was taken and why, and ``gain``.
    """
    from .feedback import stabilising_gain

    network = as_network(network, name="network")
    design_loop = as_loop(design_loop, name="design_loop")
    x0 = np.asarray(x0, float)
    xd = np.asarray(xd, float)
    if method not in ("auto", "gramian", "prestabilised"):
        raise ValueError(f"method must be 'auto', 'gramian' or 'prestabilised', got {method!r}")
    why = "forced (method='prestabilised')"
    if method != "prestabilised":
        try:
            H, free = (H, free) if (H is not None and free is not None) else _blocks_and_free(
                design_loop, x0, horizon, memory, H)
        except DivergenceError:
            H = free = None
            why = "the design loop's blocks G_k B leave the float64 range"
        if H is not None:
            factor = _well_conditioned_factor(H)
            amp_d, floor_d = (None, 0.0) if (factor is None or method == "gramian") else recursion_floor(
                design_loop, horizon)
            if factor is not None and floor_d <= _RECURSION_MARGIN * tolerance:
                return replace(_gramian_design(H, free, xd, factor),
                               choice=f"kappa(W_T) = {factor[2]:.3g} <= {_CHOL_MAX_COND:.0e}"
                               + ("" if amp_d is None else
                                  f" and the design loop amplifies by {amp_d:.3g} (recursion floor "
                                  f"{floor_d:.2g} <= {_RECURSION_MARGIN:g} x tolerance)") + ": Gramian (Cholesky)")
            if factor is not None and method != "gramian":
                amp_txt = "beyond 1e308" if not np.isfinite(amp_d) else f"{amp_d:.3g}"
                why = (f"kappa(W_T) = {factor[2]:.3g} is small, but the design loop amplifies by {amp_txt} over "
                       f"the horizon, so a float64 recursion through it is accurate only to about {floor_d:.2g} "
                       f"(> {_RECURSION_MARGIN:g} x tolerance {tolerance:g})")
            else:
                why = "W_T has no Cholesky factor with kappa(W_T) <= 1e8"
            if method == "gramian":
                return replace(_gramian_design(H, free, xd, None), choice="forced (method='gramian'): thin QR")
    gain = stabilising_gain(network.alpha, network.A, network.B)
    if gain.found:
        me = min_energy_prestabilised(network, x0, xd, horizon, gain.L, K=K, alpha_d=alpha_d, memory=memory)
        return replace(me, gain=gain, choice=f"{why}: pre-stabilised design (gain: {gain.method})")
    if memory is None and network.p and np.linalg.matrix_rank(network.B) == network.n:
        # no static gain (an order above 2): pre-stabilise with the deadbeat memory gain
        from .feedback import memory_gain

        mg = memory_gain(network.alpha, network.A, network.B, horizon)
        if mg.found and mg.method.startswith("deadbeat"):
            me = min_energy_prestabilised(network, x0, xd, horizon, mg.L, K=K, alpha_d=alpha_d)
            return replace(me, gain=gain, choice=f"{why}; no static stabilising gain: pre-stabilised design "
                                                 f"with the memory gain ({mg.method})")
    if H is None:
        raise DivergenceError("the design loop leaves the float64 range over the horizon and no "
                              "stabilising gain of the original network was found")
    me = _gramian_design(H, free, xd, None)
    info = reachability_rank(H, rank_B=int(np.linalg.matrix_rank(network.B)))
    return replace(me, rank=info.rank, reachable=info.rank == network.n, margin=info.margin, gain=gain,
                   choice=f"{why}; no stabilising gain found: thin QR of C_T^T, rank by {info.method}")
