"""The profile-likelihood estimator of the orders ``α`` (the default of :func:`~ecogsteer.estimation.window.fit_window`).

``"profile"`` (default)
    Per channel, ``α_i ∈ [0, α_max]`` minimises the residual sum of squares of
    regressing ``Δ^{α_i} x_i[k]`` on ``x[k−1]`` (all channels as regressors),
    ``k = 1 … K−1``: the conditional Gaussian likelihood of the model,
    profiled over ``A``, which is consistent.  Given ``α`` the rows of ``A``
    decouple and share one regressor matrix (one SVD per window), so the search
    is 1-D per channel.  The GL kernels ``ψ(α, ·)``, ``0 ≤ α ≤ α_max``, span a
    space of dimension ≈ 20 to rounding; convolving every channel with a basis
    of it (one batched FFT) and projecting once makes ``RSS_i(α)`` a
    ``20 × 20`` quadratic form (:class:`_Reduced`), cheap enough for a grid of
    step 0.01, a vectorised bounded Brent search from every local minimum of
    it, and the profile-likelihood interval
    ``{α : N log(RSS(α)/RSS(α̂)) ≤ χ²₁(0.95)}``, ``N = K−1``.  ``Δ^α̂ x``, ``A``
    and the reported RSS are then computed exactly.  As ``x[k−1]`` is among
    the regressors, ``RSS(0) = RSS(1)`` (``Δ¹x[k] = x[k] − x[k−1]``), so the profile has a minimum inside ``(0, 1)`` or beyond 1, and
    on short windows it can have two basins; the interval then spans both.
    ``α_max = 2.5`` by default: on the shared real ECoG (400–1000 Hz) the
    estimates lie between 0.7 and 2.1.

Arrays are time-first: ``x`` has shape ``(K, n)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import fft as sp_fft
from scipy import linalg as sla

from ..core._interp import barycentric_matrix
from ..core._threads import one_blas_thread
from ..errors import EstimationError
from ._basis import _check_alpha_max, _check_data, _check_history, _check_memory, _check_rows, _Design, _gl_kernels

__all__ = ["profile_alpha", "ProfileAlpha", "DEFAULT_ALPHA_MAX"]

#: Default upper bound of the profile search (real ECoG at 400–1000 Hz gives 0.7–2.1, see the docs).
DEFAULT_ALPHA_MAX = 2.5
_GOLDEN = 0.5 * (3.0 - np.sqrt(5.0))
_SQRT_EPS = np.sqrt(np.finfo(float).eps)
#: Largest batch (channels × basis kernels × FFT length) convolved at once (4 MB of output).
_CHUNK = 1 << 19
#: Relative singular value below which a GL kernel direction is dropped (rounding level).
_BASIS_TOL = 1e-15
#: Profile search defaults: grid step, tolerance on α̂ and on the interval ends.
_GRID_STEP, _XTOL, _CI_XTOL = 0.01, 1e-7, 1e-5


class _Reduced:
    """``RSS_i(α) = c(α)ᵀ M_i c(α)`` for ``α ∈ [0, α_max]``, exact to rounding.

    The GL kernels ``{ψ(α, ·) : 0 ≤ α ≤ α_max}`` span, to rounding, a space
    of small dimension ``q`` (about 20 for ``α_max = 2.5``): an orthonormal
    basis ``b_1 … b_q`` of it is taken from a rank-revealing (pivoted) QR
    factorisation of the kernels at Chebyshev points.  Then ``Δ^α x_i = Σ_m c_m(α) (x_i ∗ b_m)`` with
    ``c(α) = [b_m·ψ(α)]``, the regression residual is ``R_i c(α)`` with
    ``R_i = P⊥[x_i ∗ b_1, …, x_i ∗ b_q]``, and ``RSS_i(α) = ‖R_i c(α)‖²``.
    The fast path (:func:`_residual_grams`) keeps the Gram matrices
    ``M_i = R_iᵀ R_i`` of the explicitly formed residuals (one batched
    product); the reference path (:func:`_residual_triangles`) keeps the
    triangles ``S_i`` of ``R_i = Q_i S_i`` (Householder QR per channel) and
    evaluates ``‖S_i c(α)‖²``.  Building either costs ``q`` FFT convolutions
    per channel; every evaluation then costs ``O(q²)``.
    """

    def __init__(self, design: _Design, S: np.ndarray | None, nodes: np.ndarray, coeffs_at_nodes: np.ndarray,
                 M: np.ndarray | None = None, P: np.ndarray | None = None, lam=0.0):
        # design: the regression (for exact differences); c(α) by barycentric interpolation
        # between Chebyshev points, exact to rounding (c is entire in α and varies slowly)
        if (S is None) == (M is None):
            raise ValueError("_Reduced: give exactly one of the triangles S and the Grams M")
        self.design, self.S, self.M, self._nodes, self._cn = design, S, M, nodes, coeffs_at_nodes
        self.P = P  # (n, q, r): projections of the basis convolutions on the regressors (Ur coordinates)
        self._Y = None  # P W, made at the first finite penalty
        self._pen = {}  # penalised models made, by penalty
        self.lam = np.broadcast_to(np.asarray(lam, float), (design.n,))  # the penalty of each channel's RSS
        w = (-1.0) ** np.arange(nodes.size)
        w[[0, -1]] *= 0.5
        self._w = w

    def penalised(self, lam) -> "_Reduced":
        """The reduced model of the ridge-penalised profile ``min_a ‖Δ^α x_i − X a‖² + λ_i Σ_{j≠i} a_j²``.

        With ``X = Urᵀ T``, ``T = W diag(s) Vᵀ`` and ``Y_i = P_i W`` (``P_i``
        the projections of channel ``i``'s basis convolutions on ``Ur``), the
        penalised RSS is ``c(α)ᵀ M_i(λ) c(α)`` with
        ``M_i(λ) = M_i + Y_i diag(λ/(s²+λ)) Y_iᵀ − λ h_i h_iᵀ / δ_i``,
        ``h_i = Y_i (s/(s²+λ) ⊙ V_i)``, ``δ_i = Σ_m V_im² s_m²/(s_m²+λ)``
        (the diagonal unpenalised, by Sherman–Morrison); the terms added to
        the least-squares Gram ``M_i`` are positive semidefinite, so no
        cancellation enters.  ``λ = ∞`` is the uncoupled model
        (``M_i + Y_i Y_iᵀ − g gᵀ/‖x_i‖²``, ``g = Y_i (s ⊙ V_i)``); ``λ = 0`` is ``M_i``.
        """
        lam = np.broadcast_to(np.asarray(lam, float), (self.design.n,))
        key = lam.tobytes()
        if key in self._pen:  # the same penalty again (the uncoupled profile, then the model at λ = ∞)
            return self._pen[key]
        out = self._penalised(lam)
        self._pen[key] = out
        return out

    def _penalised(self, lam) -> "_Reduced":
        if self.P is None:
            raise ValueError("_Reduced.penalised: the projections were not kept")
        M = self.M if self.M is not None else np.einsum("iab,iac->ibc", self.S, self.S)
        if not np.any(lam):
            return _Reduced(self.design, None, self._nodes, self._cn, M=M, P=self.P, lam=lam)
        M2 = M.copy()
        n = self.design.n

        def rows(a, idx):  # a[idx] without a copy when idx is every channel
            return a if idx.size == n else a[idx]

        def add_rows(idx, add):  # M2[idx] += add, without the gather and scatter when idx is every channel
            if idx.size == n:
                M2[...] += add
            else:
                M2[idx] += add

        inf = np.flatnonzero(~np.isfinite(lam))
        if inf.size:  # Y Yᵀ = P Pᵀ and g = Y (s ⊙ V_i) = P T e_i: no SVD needed
            P = rows(self.P, inf)
            T = self.design.Ur @ self.design.X[:, inf]  # (r, m): T e_i (not design.T: rounds alike only for C-ordered X)
            g = np.einsum("iqr,ri->iq", P, T)
            add_rows(inf, P @ P.transpose(0, 2, 1) - g[:, :, None] * g[:, None, :] / self.design.xx[inf, None, None])
        idx = np.flatnonzero(np.isfinite(lam) & (lam > 0))
        if idx.size:
            Wt, s, Vt = self.design.regressor_svd
            s2 = s * s
            if self._Y is None:  # (n, q, r), one product
                self._Y = (self.P.reshape(-1, Wt.shape[0]) @ Wt).reshape(self.P.shape[:2] + Wt.shape[1:])
            Y = rows(self._Y, idx)
            Vi = Vt[:, idx].T  # (m, r): V[i, :]
            L = lam[idx][:, None]
            h = np.einsum("iqm,im->iq", Y, Vi * (s / (s2 + L)))
            wgt = lam[idx] / np.einsum("im,im->i", Vi * Vi, s2 / (s2 + L))
            add_rows(idx, (Y * (L / (s2 + L))[:, None, :]) @ Y.transpose(0, 2, 1)
                     - wgt[:, None, None] * h[:, :, None] * h[:, None, :])
        return _Reduced(self.design, None, self._nodes, self._cn, M=M2, P=self.P, lam=lam)

    def exact_rss(self, D: np.ndarray) -> np.ndarray:
        """The exact (penalised) RSS of the differences ``D`` (n, K−1) of every channel."""
        return self.design.penalised_rss(D, self.lam)

    def coeffs(self, alpha) -> np.ndarray:
        return barycentric_matrix(alpha, self._nodes, self._w) @ self._cn  # (m, q)

    def rss(self, alpha, channels) -> np.ndarray:
        c = self.coeffs(alpha)
        if self.M is None:
            y = np.einsum("mab,mb->ma", self.S[channels], c)
            return np.einsum("ma,ma->m", y, y)
        y = np.einsum("mab,mb->ma", self.M[channels], c)
        return np.einsum("ma,ma->m", y, c)

    def rss_grid(self, grid) -> np.ndarray:
        C = self.coeffs(grid)  # (G, q)
        if self.M is None:
            n, q = self.S.shape[:2]
            y = (self.S.reshape(n * q, q) @ C.T).reshape(n, q, -1)  # one product
            return np.einsum("iag,iag->gi", y, y)  # (G, n)
        n, q = self.M.shape[:2]
        y = (self.M.reshape(n * q, q) @ C.T).reshape(n, q, -1)
        return np.einsum("iag,ga->gi", y, C)


@lru_cache(maxsize=16)
def _kernel_basis(n_terms: int, alpha_max: float):
    """Orthonormal basis of the GL kernels ``ψ(α, ·)``, ``0 ≤ α ≤ α_max``, ``n_terms`` lags.

    Returns ``(nodes, basis, coeffs)``: Chebyshev points on ``[0, α_max]``,
    the ``(q, n_terms)`` basis from a rank-revealing (pivoted) QR of the kernels
    at the points, and the kernels' coefficients ``(M, q)`` in it.  A pure
    function of its arguments, cached (read-only arrays): every window of a
    recording has the same ``n_terms``.
    """
    # enough points that ψ(α, j) (entire in α, varying like j^{-α}) is interpolated far below
    # rounding, and that the rank q stays well below their number
    M = max(48, int(alpha_max * np.log(n_terms + 1)) + 32)
    j = np.arange(1, n_terms, dtype=float)
    while True:
        nodes = 0.5 * (1.0 - np.cos(np.pi * np.arange(M) / (M - 1))) * alpha_max
        W = _gl_kernels(nodes, n_terms, j - 1.0, 1.0 / j)
        Q, Rq, _ = sla.qr(W.T, mode="economic", pivoting=True, check_finite=False)  # rank-revealing
        d = np.abs(np.diag(Rq))
        q = int(np.sum(d > _BASIS_TOL * d[0]))
        if q <= M - 8 or M >= 1024:
            break
        M *= 2
    basis = np.ascontiguousarray(Q[:, :q].T)
    coeffs = W @ basis.T
    for a in (nodes, basis, coeffs):
        a.setflags(write=False)
    return nodes, basis, coeffs


@lru_cache(maxsize=16)
def _kernel_basis_fft(n_terms: int, alpha_max: float, nfft: int) -> np.ndarray:
    """``rfft`` of :func:`_kernel_basis` on ``nfft`` points (cached, read-only)."""
    Bf = sp_fft.rfft(_kernel_basis(n_terms, alpha_max)[1], n=nfft, axis=-1)
    Bf.setflags(write=False)
    return Bf


def _residual_triangles(E: np.ndarray, design: _Design, R: np.ndarray, S: np.ndarray, P: np.ndarray | None = None):
    """``S[i]``: triangular factor of the residual of channel ``i``'s ``q`` rows of ``E`` on the regressors.

    ``E`` is ``(m q, K−1)`` (channel-major blocks of ``q`` rows, any row
    stride); the residual ``P⊥E = E − (E Urᵀ) Ur`` is formed in ``R`` by two
    products, and each block is factored by Householder QR (LAPACK
    ``dgeqrt`` on the transposed block, no copy), so that
    ``‖S[i] c‖ = ‖P⊥ Eᵢᵀ c‖`` to rounding.  Rows of ``S[i]`` beyond ``K − 1`` are zero.
    """
    m, q = S.shape[:2]
    k = E.shape[1]
    proj = E @ design.Ur.T
    if P is not None:
        P[...] = proj.reshape(P.shape)
    np.matmul(proj, design.Ur, out=R)
    np.subtract(E, R, out=R)
    r = min(q, k)
    nb = max(1, min(8, r))
    S[:, r:] = 0.0
    for i in range(m):
        v, _, info = sla.lapack.dgeqrt(nb, R[i * q : (i + 1) * q].T, overwrite_a=1)
        if info != 0:  # pragma: no cover (LAPACK argument error)
            raise EstimationError(f"dgeqrt failed (info = {info})")
        S[i, :r] = v[:r]
    S *= np.tri(q, dtype=bool).T  # the triangle; below it dgeqrt keeps its reflectors


def _residual_grams(E: np.ndarray, design: _Design, R: np.ndarray, M: np.ndarray, P: np.ndarray | None = None):
    """``M[i] = P⊥Eᵢ (P⊥Eᵢ)ᵀ``: Gram matrix of the residual of channel ``i``'s ``q`` rows of ``E``.

    The fast path of :func:`_residual_triangles` (its reference): the
    residual ``P⊥E = E − (E Urᵀ) Ur`` is formed in ``R`` by the same two
    products, and then one batched product ``R_i R_iᵀ`` replaces the
    Householder QR of every block.  As the residual is formed explicitly
    (no ``EEᵀ − PPᵀ`` cancellation), ``cᵀ M[i] c = ‖P⊥Eᵢᵀ c‖²`` to a few
    units of rounding relative to ``‖P⊥Eᵢ‖²‖c‖²``.
    """
    m, q = M.shape[:2]
    k = E.shape[1]
    proj = _subtract_projection(E, design.Ur, R)
    if P is not None:
        P[...] = proj.reshape(P.shape)
    R3 = R.reshape(m, q, k)
    np.matmul(R3, R3.transpose(0, 2, 1), out=M)


def _extended_grams(P0: np.ndarray, E1: np.ndarray, Q: np.ndarray, M0: np.ndarray, M: np.ndarray, P: np.ndarray):
    """Grams ``M`` and projections ``P`` of a window from those of its training part (``M0``, ``P0``).

    ``P0`` (m, q, n): the part's projections on its basis; ``E1`` (m q, k₁):
    the rows of the basis convolutions after the part; ``Q`` (n + k₁, n + k₁)
    from :func:`~ecogsteer.estimation._basis._extended_basis`.  Then
    ``[P0ᵢ | E1ᵢ] Q = [Pᵢ | Zᵢ]``: the projections on the window's basis and
    the part of the residual the new rows add, ``Mᵢ = M0ᵢ + Zᵢ Zᵢᵀ``.  Both
    terms are Grams of explicitly formed residuals (orthogonal transformations
    of them), so no cancellation enters, as in :func:`_residual_grams`.
    """
    m, q, n = P0.shape
    W = np.concatenate([P0.reshape(m * q, n), E1], axis=1) @ Q  # (m q, n + k₁)
    P[...] = W[:, :n].reshape(P.shape)
    Z = W[:, n:].reshape(m, q, -1)
    np.matmul(Z, Z.transpose(0, 2, 1), out=M)
    M += M0


def _subtract_projection(E: np.ndarray, Ur: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``R = E − (E Urᵀ) Ur`` in place, the subtraction fused into the second product (BLAS ``dgemm``).

    ``R`` is C-contiguous ``(m, k)``; ``E`` (any row stride) is copied into it,
    the projection ``E Urᵀ`` is taken from the copy, and ``dgemm`` adds ``−1 · (E Urᵀ) Ur`` with ``β = 1`` on ``Rᵀ`` (the same
    memory, Fortran order), which saves the temporary product and one pass
    over it.  The same numbers as ``np.subtract(E, (E @ Ur.T) @ Ur)``: ``α =
    −1`` and ``β = 1`` are exact, and the rank-``n`` product (``n`` ≤ the
    BLAS's inner block) is added to ``E`` once.  Falls back to that formula
    when ``R`` is not C-contiguous.  Returns the projection ``E Urᵀ``.
    """
    if not (R.flags.c_contiguous and R.size and Ur.flags.c_contiguous):
        P = E @ Ur.T
        np.matmul(P, Ur, out=R)
        np.subtract(E, R, out=R)
        return P
    np.copyto(R, E)
    P = R @ Ur.T  # from the contiguous copy (the FFT rows have a power-of-two stride)
    out = sla.blas.dgemm(-1.0, Ur.T, P.T, beta=1.0, c=R.T, overwrite_c=1)
    if not np.shares_memory(out, R):  # pragma: no cover (dgemm copied c: keep its result)
        R[...] = out.T
    return P


def _reduced(design: _Design, alpha_max: float, train: _Design | None = None,
             method: str = "gram"):
    """:class:`_Reduced` models of a window and, optionally, of its training part ``train``.

    The training part (the first ``train.K`` samples, same history and memory)
    reuses the convolutions of the window: they are causal, so its rows are
    the first ``train.K − 1`` rows of the window's.  The channels are taken a
    few at a time, so that the convolutions (one batched inverse FFT of the
    signal's spectrum times the basis spectra) and the projections stay in cache.
    ``method``: ``"gram"`` (fast, :func:`_residual_grams`) or ``"qr"`` (the
    reference, :func:`_residual_triangles`).  With ``"gram"``, a window whose
    basis extends its training part's (``design.extends is train``, see
    :func:`~ecogsteer.estimation._basis._extended_basis`) takes its Grams from
    the training part's: ``M_i = M_i⁰ + Z_i Z_iᵀ`` with
    ``[Z_i | P_i] = [P_i⁰ | E_i¹] Q`` (``E_i¹``: the rows after the training
    part), one product with ``n + m`` columns instead of two with ``n``
    rows over all the window's rows (:func:`_extended_grams`).
    """
    if method not in ("gram", "qr"):
        raise ValueError(f"_reduced: method must be 'gram' or 'qr', got {method!r}")
    factor = _residual_grams if method == "gram" else _residual_triangles
    extend = method == "gram" and train is not None and design.extends is train
    nodes, _, coeffs = _kernel_basis(design.n_terms, float(alpha_max))
    Bf = _kernel_basis_fft(design.n_terms, float(alpha_max), design.nfft)
    n, q, N = design.n, coeffs.shape[1], design.nfft
    lo, K1 = design.H + 1, design.K - 1
    step = max(1, min(n, _CHUNK // (q * N)))
    S = np.empty((n, q, q))
    S_tr = None if train is None else np.empty((n, q, q))
    P = np.empty((n, q, design.Ur.shape[0]))
    P_tr = None if train is None else np.empty((n, q, train.Ur.shape[0]))

    def channels(g0, g1):  # channels g0 … g1−1, `step` at a time, with their own work arrays
        # (reused: a fresh large array costs a page fault per 4 kB on every chunk)
        R = np.empty((step * q, K1))
        R_tr = None if train is None else np.empty((step * q, train.K - 1))
        spec = np.empty((step, q, Bf.shape[-1]), complex)
        conv = np.empty((step, q, N))
        for c0 in range(g0, g1, step):
            c1 = min(g1, c0 + step)
            mq = (c1 - c0) * q
            np.multiply(design.Xf[c0:c1, None, :], Bf, out=spec[: c1 - c0])
            y = np.fft.irfft(spec[: c1 - c0], n=N, axis=-1, out=conv[: c1 - c0]).reshape(mq, N)
            if extend:
                factor(y[:, lo : lo + train.K - 1], train, R_tr[:mq], S_tr[c0:c1], P_tr[c0:c1])
                _extended_grams(P_tr[c0:c1], y[:, lo + train.K - 1 : lo + K1], design.extension,
                                S_tr[c0:c1], S[c0:c1], P[c0:c1])
                continue
            factor(y[:, lo : lo + K1], design, R[:mq], S[c0:c1], P[c0:c1])
            if train is not None:
                factor(y[:, lo : lo + train.K - 1], train, R_tr[:mq], S_tr[c0:c1], P_tr[c0:c1])

    # the chunks are independent and their FFTs, products and QRs release the GIL: with
    # scipy.fft.set_workers(w), w threads take a share of the channels each
    workers = min(sp_fft.get_workers(), -(-n // step))
    if workers > 1:
        from concurrent.futures import ThreadPoolExecutor

        bounds = np.linspace(0, n // step, workers + 1).round().astype(int) * step
        bounds[-1] = n
        with ThreadPoolExecutor(workers) as pool:
            for f in [pool.submit(channels, g0, g1) for g0, g1 in zip(bounds[:-1], bounds[1:])]:
                f.result()
    else:
        channels(0, n)
    if not np.all(np.isfinite(S)):
        raise EstimationError("the residual sum of squares is not finite; the data overflow")
    if method == "qr":
        return (_Reduced(design, S, nodes, coeffs, P=P),
                None if train is None else _Reduced(train, S_tr, nodes, coeffs, P=P_tr))
    return (_Reduced(design, None, nodes, coeffs, M=S, P=P),
            None if train is None else _Reduced(train, None, nodes, coeffs, M=S_tr, P=P_tr))



# --------------------------------------------------------------------------- profile search


@dataclass(frozen=True)
class ProfileAlpha:
    """Result of :func:`profile_alpha` (all arrays of shape (n,) unless stated).

    ``rss`` is the exact RSS at ``alpha``; ``rss_grid`` the reduced-model RSS
    on ``grid``; ``ci`` the profile-likelihood interval (hull of the set).
    ``modes`` are the local minima of the profile inside the likelihood-ratio
    set ``{α : N log(RSS(α)/RSS(α̂)) ≤ χ²₁(level)}``, with their deviance
    ``N log(RSS(mode)/RSS(α̂))`` (0 for ``α̂``), see :func:`_profile_modes`;
    ``ambiguous`` is true where there are two or more.
    """

    alpha: np.ndarray
    rss: np.ndarray
    ci: np.ndarray | None  # (n, 2)
    at_bound: np.ndarray  # bool
    grid: np.ndarray  # (G,)
    rss_grid: np.ndarray  # (G, n)
    rank: int
    n_equations: int
    modes: np.ndarray | None = None  # (n, M), NaN-padded, by increasing deviance; modes[:, 0] = alpha
    mode_deviance: np.ndarray | None = None  # (n, M)
    ambiguous: np.ndarray | None = None  # (n,) bool: a second mode lies in the likelihood-ratio set


def _brent_bounded(f, a, b, xf, fx, w, fw, v, fv, xatol: float, maxiter: int = 100):
    """Vectorised bounded Brent minimisation (SciPy's ``fminbound`` step rules).

    Every channel runs its own copy of Brent's method on ``[a_i, b_i]``, seeded
    with its best point ``xf`` and two more evaluated points ``w, v`` (so the
    first step can already be parabolic); ``f(x, idx)`` evaluates the active
    channels ``idx`` at once.  Returns the best point and value per channel.
    """
    a, b, xf, fx, w, fw, v, fv = (np.array(t, float) for t in (a, b, xf, fx, w, fw, v, fv))
    e = b - a
    rat = b - a
    for _ in range(maxiter):
        xm = 0.5 * (a + b)
        tol1 = _SQRT_EPS * np.abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        act = np.flatnonzero(np.abs(xf - xm) > tol2 - 0.5 * (b - a))
        if act.size == 0:
            break
        A_, B_, X_, FX, W_, FW, V_, FV = a[act], b[act], xf[act], fx[act], w[act], fw[act], v[act], fv[act]
        E_, R_, XM, T1, T2 = e[act], rat[act], xm[act], tol1[act], tol2[act]
        # parabolic step through (x, w, v)
        cand = np.abs(E_) > T1
        r = (X_ - W_) * (FX - FV)
        q = (X_ - V_) * (FX - FW)
        p = (X_ - V_) * q - (X_ - W_) * r
        q = 2.0 * (q - r)
        p = np.where(q > 0.0, -p, p)
        q = np.abs(q)
        e_new = np.where(cand, R_, E_)
        ok = cand & (np.abs(p) < np.abs(0.5 * q * E_)) & (p > q * (A_ - X_)) & (p < q * (B_ - X_))
        rat_new = np.where(ok, p / np.where(ok, q, 1.0), R_)
        xp = X_ + rat_new
        edge = ok & (((xp - A_) < T2) | ((B_ - xp) < T2))
        si = np.sign(XM - X_) + ((XM - X_) == 0)
        rat_new = np.where(edge, T1 * si, rat_new)
        # golden-section step otherwise
        eg = np.where(X_ >= XM, A_ - X_, B_ - X_)
        e_new = np.where(ok, e_new, eg)
        rat_new = np.where(ok, rat_new, _GOLDEN * eg)
        si = np.sign(rat_new) + (rat_new == 0)
        xu = X_ + si * np.maximum(np.abs(rat_new), T1)
        fu = f(xu, act)
        better = fu <= FX
        # bracket
        a[act] = np.where(better, np.where(xu >= X_, X_, A_), np.where(xu < X_, xu, A_))
        b[act] = np.where(better, np.where(xu >= X_, B_, X_), np.where(xu < X_, B_, xu))
        # points x (best), w (second best), v (previous w)
        c1 = ~better & ((fu <= FW) | (W_ == X_))
        c2 = ~better & ~c1 & ((fu <= FV) | (V_ == X_) | (V_ == W_))
        v[act] = np.where(better | c1, W_, np.where(c2, xu, V_))
        fv[act] = np.where(better | c1, FW, np.where(c2, fu, FV))
        w[act] = np.where(better, X_, np.where(c1, xu, W_))
        fw[act] = np.where(better, FX, np.where(c1, fu, FW))
        xf[act] = np.where(better, xu, X_)
        fx[act] = np.where(better, fu, FX)
        e[act], rat[act] = e_new, rat_new
    return xf, fx


def _illinois(g, left, right, gl, gr, xtol: float, maxiter: int = 60):
    """Vectorised Illinois (modified false position) roots of ``g`` in brackets ``[left, right]``.

    ``g(x, idx)`` evaluates the problems ``idx`` at once.  A problem is done
    when its bracket is shorter than ``xtol`` or when ``|g(x)|`` is below
    ``xtol`` times the secant slope of its bracket (the next step would be
    shorter than ``xtol``).
    """
    left, right, gl, gr = (np.array(t, float) for t in (left, right, gl, gr))
    root = 0.5 * (left + right)
    last = np.zeros(left.size, int)
    active = right - left > xtol
    for _ in range(maxiter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        L, R, GL, GR = left[idx], right[idx], gl[idx], gr[idx]
        xr = np.clip((L * GR - R * GL) / (GR - GL), L, R)
        gx = g(xr, idx)
        conv = np.abs(gx) <= xtol * np.abs(GR - GL) / (R - L)
        root[idx[conv]] = xr[conv]
        active[idx[conv]] = False
        same_left = np.sign(gx) == np.sign(GL)
        lst = last[idx]
        left[idx] = np.where(same_left, xr, L)
        gl[idx] = np.where(same_left, gx, np.where(lst == -1, GL / 2, GL))
        right[idx] = np.where(same_left, R, xr)
        gr[idx] = np.where(same_left, np.where(lst == 1, GR / 2, GR), gx)
        last[idx] = np.where(same_left, 1, -1)
        short = active & (right - left <= xtol)
        root[short] = 0.5 * (left[short] + right[short])
        active &= ~short
    return root


def profile_grid(alpha_max: float, grid_step: float = _GRID_STEP) -> np.ndarray:
    """The grid of the profile search: ``[0, α_max]`` in steps of at most ``grid_step`` (at least 3 points)."""
    return np.linspace(0.0, alpha_max, max(3, int(np.ceil(alpha_max / grid_step)) + 1))


def _profile(red: _Reduced, alpha_max: float, grid_step: float, xtol: float,
             ci: bool, level: float, ci_xtol: float, diff_from: _Design | None = None):
    """Profile search on a reduced model; returns the :class:`ProfileAlpha` and ``Δ^α̂ x`` (exact).

    ``diff_from``: a design whose rows start with ``red.design``'s (a window of
    which this is the training part); ``Δ^α̂ x`` is then returned for all of its
    rows (the first ``K − 1`` are this design's: the differences are causal).
    """
    design = red.design
    n = design.n
    grid = profile_grid(alpha_max, grid_step)
    G = grid.size
    R = red.rss_grid(grid)  # (G, n)
    # every local minimum of the grid is refined (the profile can have two basins)
    is_min = np.zeros(R.shape, bool)
    is_min[0] = R[0] < R[1]
    is_min[-1] = R[-1] < R[-2]
    is_min[1:-1] = (R[1:-1] <= R[:-2]) & (R[1:-1] < R[2:])
    is_min[np.argmin(R, axis=0), np.arange(n)] = True
    g0, ch = np.nonzero(is_min)
    lo, hi = np.maximum(g0 - 1, 0), np.minimum(g0 + 1, G - 1)
    # Brent starts from the grid point and its two neighbours (or the next one inwards)
    nb1 = np.where(g0 == 0, 1, np.where(g0 == G - 1, G - 2, np.where(R[lo, ch] <= R[hi, ch], lo, hi)))
    nb2 = np.where(g0 == 0, 2, np.where(g0 == G - 1, G - 3, np.where(nb1 == lo, hi, lo)))

    def f(a, idx):
        return red.rss(a, ch[idx])

    a_all, f_all = _brent_bounded(f, grid[lo], grid[hi], grid[g0], R[g0, ch], grid[nb1], R[nb1, ch],
                                  grid[nb2], R[nb2, ch], xatol=xtol)
    best = np.lexsort((f_all, ch))  # by channel, then by RSS
    first = best[np.r_[True, ch[best][1:] != ch[best][:-1]]]
    alpha, rss_red = a_all[first], f_all[first]
    at_bound = (alpha <= 0.0) | (alpha >= alpha_max)
    N = design.K - 1
    crit = _chi2_crit(level)
    interval = None
    if ci:
        interval = _profile_ci(red, grid, R, alpha, rss_red, N, crit, alpha_max, ci_xtol, a_all, f_all, ch)
    modes, dev = _profile_modes(a_all, f_all, ch, n, rss_red, N, crit, 1.5 * grid_step)
    modes[:, 0] = alpha  # the best refined minimum itself (merging may have kept a neighbour)
    dev[:, 0] = 0.0
    ambiguous = np.isfinite(modes[:, 1]) if modes.shape[1] > 1 else np.zeros(n, bool)
    D_all = design.diff(alpha) if diff_from is None else diff_from.diff(alpha)  # exact, for A and the RSS
    D = D_all[:, : design.K - 1]
    rss = red.exact_rss(D)
    for arr in (alpha, rss, at_bound, grid, R, modes, dev, ambiguous):
        arr.setflags(write=False)
    return ProfileAlpha(alpha, rss, interval, at_bound, grid, R, design.rank, N, modes, dev, ambiguous), D_all


@lru_cache(maxsize=8)
def _chi2_crit(level: float) -> float:
    from scipy import stats  # lazily: importing scipy.stats costs ~0.5 s in every process and Dask worker

    return float(stats.chi2.ppf(level, 1))


def _profile_modes(pts_a, pts_f, pts_ch, n, rss_best, N, crit, min_sep):
    """Modes of the profile inside the likelihood-ratio set, per channel.

    ``pts_*`` are the refined local minima of the grid (several per channel
    when the profile has several basins).  Minima of one channel closer than
    ``min_sep`` are one mode (two grid points that refined to the same
    minimum); a mode *qualifies* when its deviance
    ``N log(RSS(mode)/RSS(α̂)) ≤ crit``, i.e. it lies in the likelihood-ratio
    set that also defines the interval.  Two distinct local minima of the
    grid are separated by a grid point of higher RSS, so every qualifying
    mode beyond the first is a second basin of the likelihood: the window is
    then *ambiguous* (two-valued α, see ``docs/estimation.md``).

    Returns
    -------
    modes, deviance : ndarray, shape (n, M)
        By increasing deviance, NaN-padded (``M`` = the largest number of
        qualifying modes of a channel, at least 1).
    """
    order = np.lexsort((pts_a, pts_ch))
    a, f, c = pts_a[order], pts_f[order], pts_ch[order]
    new_run = np.r_[True, (c[1:] != c[:-1]) | (a[1:] - a[:-1] >= min_sep)]
    run = np.cumsum(new_run) - 1
    pick = np.lexsort((f, run))
    pick = pick[np.r_[True, run[pick][1:] != run[pick][:-1]]]  # lowest RSS of every run
    a, f, c = a[pick], f[pick], c[pick]
    with np.errstate(divide="ignore", invalid="ignore"):
        dev = N * np.log(f / rss_best[c])
    dev = np.maximum(np.where(np.isfinite(dev), dev, 0.0), 0.0)
    ok = dev <= crit
    a, dev, c = a[ok], dev[ok], c[ok]
    order = np.lexsort((dev, c))
    a, dev, c = a[order], dev[order], c[order]
    counts = np.bincount(c, minlength=n)
    M = max(1, int(counts.max()) if counts.size else 1)
    start = np.r_[0, np.cumsum(counts)[:-1]]
    rank = np.arange(c.size) - start[c]
    modes = np.full((n, M), np.nan)
    devs = np.full((n, M), np.nan)
    modes[c, rank] = a
    devs[c, rank] = dev
    return modes, devs


def _profile_ci(red, grid, R, alpha, rss, N, crit, alpha_max, xtol, pts_a, pts_f, pts_ch):
    """Profile-likelihood interval for every channel.

    The likelihood-ratio set ``{α : N log(RSS(α)/RSS(α̂)) ≤ crit}`` may have
    two pieces when the profile has two basins; the interval returned is its
    hull, from the leftmost to the rightmost point found inside (grid points,
    α̂ and the refined local minima ``pts_*``).  Each end is the root of the
    signed root deviance ``h(α) = √(N log(RSS(α)/RSS(α̂))) − √crit`` (close to
    linear in ``α``, so false position converges in a few steps) between that
    point and the grid point beyond it; it is ``0`` or ``alpha_max`` when the
    set reaches the end of the search range.
    """
    n = alpha.size
    z = np.sqrt(crit)
    G = grid.size
    hg = np.sqrt(np.maximum(N * np.log(R / rss), 0.0)) - z  # (G, n)
    hp = np.sqrt(np.maximum(N * np.log(pts_f / rss[pts_ch]), 0.0)) - z
    # inside points: grid points and refined minima (α̂ among them) with h < 0
    cand_a = np.concatenate([np.repeat(grid, n), pts_a])
    cand_c = np.concatenate([np.tile(np.arange(n), G), pts_ch])
    cand_h = np.concatenate([hg.ravel(), hp])
    ins = np.flatnonzero(cand_h < 0)
    order = ins[np.lexsort((cand_a[ins], cand_c[ins]))]  # by channel, then by α
    c_sorted = cand_c[order]
    first = order[np.r_[True, c_sorted[1:] != c_sorted[:-1]]]
    last = order[np.r_[c_sorted[1:] != c_sorted[:-1], True]]
    p_lo, h_lo = np.empty(n), np.empty(n)
    p_hi, h_hi = np.empty(n), np.empty(n)
    p_lo[cand_c[first]], h_lo[cand_c[first]] = cand_a[first], cand_h[first]
    p_hi[cand_c[last]], h_hi[cand_c[last]] = cand_a[last], cand_h[last]
    out = np.column_stack([np.zeros(n), np.full(n, alpha_max)])
    probs = []  # (channels, left, right, h_left, h_right, column)
    lo_ch = np.flatnonzero(p_lo > 0)
    if lo_ch.size:
        i = np.searchsorted(grid, p_lo[lo_ch]) - 1  # grid point just below, outside the set
        probs.append((lo_ch, grid[i], p_lo[lo_ch], hg[i, lo_ch], h_lo[lo_ch], 0))
    hi_ch = np.flatnonzero(p_hi < alpha_max)
    if hi_ch.size:
        i = np.searchsorted(grid, p_hi[hi_ch], side="right")  # grid point just above
        probs.append((hi_ch, p_hi[hi_ch], grid[i], h_hi[hi_ch], hg[i, hi_ch], 1))
    if probs:
        ch = np.concatenate([p[0] for p in probs])
        base = rss[ch]

        def h(a, idx):
            return np.sqrt(np.maximum(N * np.log(red.rss(a, ch[idx]) / base[idx]), 0.0)) - z

        roots = _illinois(h, *(np.concatenate([p[k] for p in probs]) for k in range(1, 5)), xtol)
        k0 = 0
        for chs, *_, col in probs:
            out[chs, col] = roots[k0 : k0 + chs.size]
            k0 += chs.size
    return out


@one_blas_thread
def profile_alpha(x, *, alpha_max: float = DEFAULT_ALPHA_MAX, memory=None, history=None,
                  ci: bool = True, level: float = 0.95, grid_step: float = _GRID_STEP,
                  xtol: float = _XTOL, ci_xtol: float = _CI_XTOL) -> ProfileAlpha:
    """Profile-likelihood orders ``α̂_i = argmin_{α ∈ [0, α_max]} RSS_i(α)``.

    ``RSS_i(α) = min_a Σ_{k=1}^{K−1} (Δ^α x_i[k] − a·x[k−1])²`` — the
    conditional Gaussian likelihood of ``Δ^α x[k] = A x[k−1] + e[k]``,
    profiled over ``A``.  ``RSS_i`` is evaluated through the reduced model of
    :class:`_Reduced` (exact to rounding) on a grid of step ``grid_step`` over
    ``[0, α_max]``, refined by a vectorised bounded Brent search from every
    local minimum of the grid (the profile can have two basins on short
    windows); the best refined minimum is returned, with its exact RSS.

    Parameters
    ----------
    x : array_like, shape (K, n)
    alpha_max : float
        Upper end of the search interval.
    memory : None, "full" or int
        Keep lags ``0 … memory`` of the GL sum; ``None``/"full": all samples
        (the window, plus ``history`` if given).
    history : array_like, shape (H, n), optional
        Samples just before the window; they enter the memory sum only.
    ci : bool
        Also compute the profile-likelihood interval at ``level``.
    level : float
        Coverage of the interval (χ²₁ quantile).
    grid_step, xtol, ci_xtol : float
        Coarse grid step; tolerance on ``α̂`` and on the interval ends.

    Returns
    -------
    ProfileAlpha
        ``ci[:, 0] = 0`` or ``ci[:, 1] = alpha_max`` where the interval reaches
        the end of the search range.
    """
    x = _check_data(x)
    K, n = x.shape
    _check_rows(K, n)
    alpha_max = _check_alpha_max(alpha_max)
    design = _Design(x, _check_history(history, n), _check_memory(memory, None))
    return _profile(_reduced(design, alpha_max)[0], alpha_max, grid_step, xtol, ci, level, ci_xtol)[0]
