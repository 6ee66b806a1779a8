"""Shared pieces of the window estimators: validation of a window and the regression of one window.

:class:`_Design` is the regression ``Δ^{α_i} x_i[k]`` on ``x[k−1]``, ``k = 1 … K−1``, that the
profile estimator (:mod:`~ecogsteer.estimation.profile`) and
:func:`~ecogsteer.estimation.window.fit_window` (for either estimator of the orders) use: an orthonormal basis of the regressors
(Cholesky QR twice, or the SVD) and the FFT of the data, so that the exact Grünwald–Letnikov difference
for any orders costs one product and one inverse FFT.  Private to the ``estimation`` layer.

Arrays are time-first: ``x`` has shape ``(K, n)``.
"""

from __future__ import annotations

import weakref

import numpy as np
from scipy import fft as sp_fft
from scipy import linalg as sla

from .._validate import as_memory
from ..core.fractional import _gl_recursion
from ..errors import EstimationError


# --------------------------------------------------------------------------- validation


def _check_data(x, name: str = "x", min_samples: int = 2) -> np.ndarray:
    """Validate a (K, n) window: finite, non-constant channels, enough samples."""
    try:
        x = np.array(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EstimationError(f"{name} is not a numeric array: {exc}") from None
    if x.ndim != 2:
        raise EstimationError(f"{name} must be (samples, channels), got shape {x.shape}")
    K, n = x.shape
    if n == 0:
        raise EstimationError(f"{name} has no channels")
    if K < min_samples:
        raise EstimationError(f"{name} has {K} samples; at least {min_samples} are needed")
    finite = np.isfinite(x)
    if not finite.all():
        bad = np.flatnonzero(~finite.all(axis=0))
        first = int(np.flatnonzero(~finite[:, bad[0]])[0])
        raise EstimationError(
            f"{name} has non-finite values in channel(s) {bad.tolist()} "
            f"(first at sample {first} of channel {int(bad[0])})", bad)
    const = np.flatnonzero(np.ptp(x, axis=0) == 0)
    if const.size:
        raise EstimationError(
            f"{name} has zero variance in channel(s) {const.tolist()}: a constant channel "
            "carries no dynamics (drop it or mark it bad)", const)
    return x


def _check_history(history, n: int) -> np.ndarray | None:
    if history is None:
        return None
    h = np.array(history, dtype=float)
    if h.ndim != 2 or h.shape[1] != n:
        raise EstimationError(f"history must have shape (H, {n}), got {h.shape}")
    if not np.all(np.isfinite(h)):
        bad = np.flatnonzero(~np.isfinite(h).all(axis=0))
        raise EstimationError(f"history has non-finite values in channel(s) {bad.tolist()}", bad)
    return h if h.shape[0] else None


def _check_memory(memory, default):
    return default if memory is None else as_memory(memory, error=EstimationError)


def _check_alpha_max(alpha_max) -> float:
    a = float(alpha_max)
    if not np.isfinite(a) or a <= 0:
        raise EstimationError(f"alpha_max must be a positive finite number, got {alpha_max!r}")
    return a


def _check_rows(K: int, n: int):
    if K - 1 < n + 1:
        raise EstimationError(
            f"too few samples: {K} samples give {K - 1} equations for {n} regressors per channel; "
            f"at least {n + 2} samples are needed (use a longer window or fewer channels)")


# --------------------------------------------------------------------------- the regression


def _gl_kernels(alpha, n_terms: int, jm1: np.ndarray, inv_j: np.ndarray) -> np.ndarray:
    """``ψ(α_m, j)``, ``j < n_terms``, one row per order, by ``ψ(a, j) = ψ(a, j−1)(j−1−a)/j``.

    ``jm1 = j − 1`` and ``inv_j = 1/j`` for ``j = 1 … n_terms − 1``.
    """
    return _gl_recursion(np.asarray(alpha, float).ravel(), n_terms, rows=True, jm1=jm1, inv_j=inv_j)


def _cholesky_qr2(X: np.ndarray):
    """``Qᵀ`` and ``R⁻ᵀ`` of ``X = QR`` by Cholesky QR twice, or None if ``X`` is not well conditioned.

    CholeskyQR2 (Fukaya, Nakatsukasa, Yanagisawa & Yamamoto, 2014):
    ``R₁ = chol(XᵀX)``, ``Q₁ = X R₁⁻¹``, ``R₂ = chol(Q₁ᵀQ₁)``, ``Q = Q₁ R₂⁻¹``,
    ``R = R₂ R₁``; four products of the size of ``X`` instead of a
    Householder SVD.  ``Q`` is orthonormal to rounding when the first pass is
    (``‖Q₁ᵀQ₁ − I‖_F ≤ 0.1``, i.e. ``κ(X)² u ≲ 0.1``), which is checked; then
    ``κ(X) ≲ 10⁷`` and ``X`` has full numerical rank in the sense of
    ``numpy.linalg.matrix_rank``.  Otherwise None (the caller takes the SVD).
    """
    n = X.shape[1]
    try:
        R1 = sla.cholesky(X.T @ X, lower=False, check_finite=False)
    except np.linalg.LinAlgError:
        return None
    R1i, info = sla.lapack.dtrtri(R1, lower=0)
    if info != 0 or not np.all(np.isfinite(R1i)):
        return None
    Q1t = R1i.T @ X.T  # (X R₁⁻¹)ᵀ
    G = Q1t @ Q1t.T
    if not np.linalg.norm(G - np.eye(n)) <= 0.1:
        return None
    R2i = sla.lapack.dtrtri(sla.cholesky(G, lower=False, check_finite=False), lower=0)[0]
    Rit = (R1i @ R2i).T  # R⁻ᵀ = (R₁⁻¹ R₂⁻¹)ᵀ
    return np.ascontiguousarray(R2i.T @ Q1t), Rit


def _extended_basis(part: "_Design", X: np.ndarray):
    """``Ur``, ``R⁻ᵀ`` and ``Q`` of regressors ``X`` whose first rows are those of ``part`` (its Cholesky QR kept).

    With ``X = [X₀; X₁]``, ``X₀ = U₀ᵀ T₀`` (``U₀ = part.Ur``, ``T₀ = U₀ X₀``):
    ``X = diag(U₀ᵀ, I) S`` with ``S = [T₀; X₁]`` of ``n + m`` rows only, and
    the Householder QR ``S = Q [R; 0]`` gives the orthonormal basis
    ``Urᵀ = diag(U₀ᵀ, I) Q[:, :n]`` with ``Ur X = R``.  ``Q[:, n:]`` carries a
    residual of the part into the residual of the whole (see
    :func:`~ecogsteer.estimation.profile._reduced`): for a row ``e = [e₀, e₁]``,
    ``‖P⊥e‖² = ‖P₀⊥e₀‖² + ‖[e₀U₀ᵀ, e₁] Q[:, n:]‖²``, a sum of two squares (no
    cancellation).  None when ``part`` is not a full-rank Cholesky QR prefix of ``X``
    (the caller factors ``X`` itself).
    """
    N0, n = part.X.shape
    if not part._cholqr or part.rank != n or N0 >= X.shape[0] or not np.array_equal(X[:N0], part.X):
        return None
    S = np.vstack([part.T, X[N0:]])
    Q, R = sla.qr(S, mode="full", check_finite=False)
    Rn = R[:n]
    Ri, info = sla.lapack.dtrtri(Rn, lower=0)
    if info != 0 or not np.all(np.isfinite(Ri)):  # pragma: no cover (X has more rows than its full-rank part)
        return None
    Ur = np.empty((n, X.shape[0]))
    Ur[:, :N0] = Q[:n, :n].T @ part.Ur
    Ur[:, N0:] = Q[n:, :n].T
    return Ur, np.ascontiguousarray(Ri.T), Q


class _Design:
    """The regression of one window: ``Δ^{α_i} x_i[k]`` on ``x[k−1]``, ``k = 1 … K−1``.

    Holds an orthonormal basis ``Ur`` of the regressors' column space and the
    map from projections on it to the minimum-norm least-squares coefficients
    (Cholesky QR when the regressors are well conditioned, see
    :func:`_cholesky_qr2`; otherwise the SVD, with the numerical rank of
    ``numpy.linalg.matrix_rank``), and the FFT of the data, so that the exact
    difference for any orders costs one product and one inverse FFT.

    ``extends``: the design of the window's first samples (its training part,
    same history and memory).  Its basis is then extended by the remaining rows
    (:func:`_extended_basis`) instead of factoring all rows again, and the
    residuals of the part carry over (:attr:`extension`); the part takes its
    ridge basis from the window's validation fold on the same rows, if made.
    """

    def __init__(self, x: np.ndarray, history: np.ndarray | None, memory: int | None,
                 extends: "_Design | None" = None):
        K, n = x.shape
        self.K, self.n = K, n
        self.H = 0 if history is None else history.shape[0]
        full = x if history is None else np.vstack([history, x])
        L = full.shape[0]
        self.n_terms = L if memory is None else min(L, memory + 1)
        j = np.arange(1, self.n_terms, dtype=float)
        self._jm1, self._inv_j = j - 1.0, 1.0 / j
        # only rows k >= H + 1 of the convolutions are used: a circular convolution of length N is
        # the linear one aliased by N, y[k] + y[k + N] + …, which is exact there once
        # H + 1 + N >= L + n_terms − 1 (a quarter shorter than L + n_terms − 1 with a window of history)
        self.nfft = sp_fft.next_fast_len(max(L, L + self.n_terms - 2 - self.H), real=True)
        self._full, self._Xf = full, None
        X = x[:-1]
        ext = None if extends is None else _extended_basis(extends, X)
        qr = _cholesky_qr2(X) if ext is None else None
        self._cholqr = qr is not None
        self.extends, self.extension, self._prefix_of = None, None, None
        if ext is not None:
            self.rank = n
            self.Ur, self._C, Q = ext
            self.extends, self.extension = extends, Q  # Q (n + m, n + m) of _extended_basis
            extends._prefix_of = weakref.ref(self)  # (no reference cycle between the two designs)
        elif qr is not None:
            self.rank = n
            self.Ur, self._C = qr  # (n, K-1), R⁻ᵀ
        else:
            U, s, Vt = np.linalg.svd(X, full_matrices=False)
            tol = s[0] * max(X.shape) * np.finfo(float).eps if s.size else 0.0
            r = int(np.sum(s > tol))
            self.rank = r
            self.Ur = np.ascontiguousarray(U[:, :r].T)  # (r, K-1)
            self._C = Vt[:r] / s[:r, None]  # X⁺ = Vᵣ Sᵣ⁻¹ Uᵣᵀ
        self.X = X
        self._ridge = self._tsvd = self._folds = self._xx = self._T = None

    @property
    def Xf(self) -> np.ndarray:
        """``rfft`` of the data with its history on :attr:`nfft` points, ``(n, F)`` channel-major (made once).

        A training part whose differences are taken over its window's rows never needs it.
        """
        if self._Xf is None:
            self._Xf = sp_fft.rfft(self._full.T, n=self.nfft, axis=-1)
            self._full = None
        return self._Xf

    def kernel_rows(self, alpha) -> np.ndarray:
        """``ψ(α_m, j)`` for ``j < n_terms``, one row per order (any real order)."""
        return _gl_kernels(alpha, self.n_terms, self._jm1, self._inv_j)

    def convolve(self, kernels_f: np.ndarray, channels) -> np.ndarray:
        """Rows ``k = 1 … K−1`` of ``x_i ∗ kernel`` for the FFT'd kernels ``(…, F)`` and channels ``(m,)``."""
        y = sp_fft.irfft(self.Xf[channels] * kernels_f, n=self.nfft, axis=-1)
        return y[..., self.H + 1 : self.H + self.K]

    def diff(self, alpha, channels=None) -> np.ndarray:
        """``Δ^α x_i[k]`` for ``k = 1 … K−1``, channel-major ``(m, K−1)``."""
        ch = np.arange(self.n) if channels is None else np.asarray(channels)
        return self.convolve(sp_fft.rfft(self.kernel_rows(alpha), n=self.nfft, axis=-1), ch)

    def residual(self, d: np.ndarray) -> np.ndarray:
        """Residual of the least-squares fit of rows ``d`` (…, K−1) on the regressors."""
        return d - (d @ self.Ur.T) @ self.Ur

    def coupling(self, D: np.ndarray, lam=0.0, channels=None) -> np.ndarray:
        """Rows of ``A`` with ``D[j] ≈ A[j] · x[k−1]``; ``D`` is (m, K−1) for ``channels`` (default all).

        ``lam = 0`` (default): the minimum-norm least squares.  Otherwise the
        ridge towards 0 off the diagonal, ``min ‖d_j − X a‖² + λ Σ_{c≠j} a_c²``
        (``λ = ∞``: the uncoupled row), by :class:`~ecogsteer.estimation.coupling.RidgeBasis`.
        """
        lam = np.asarray(lam, float)
        if not np.any(lam):
            return (D @ self.Ur.T) @ self._C
        ch = np.arange(self.n) if channels is None else np.asarray(channels)
        if np.all(np.isinf(lam)):  # uncoupled rows: one coefficient each, no factorisation
            Xc = self.X[:, ch]
            out = np.zeros((ch.size, self.n))
            out[np.arange(ch.size), ch] = np.einsum("jk,kj->j", D, Xc) / np.einsum("kj,kj->j", Xc, Xc)
            return out
        b = self.ridge_basis
        return b.rows(b.rotate(self.X.T @ D.T), ch, lam)

    def penalised_rss(self, D: np.ndarray, lam=0.0, channels=None) -> np.ndarray:
        """``‖d_j − X a_j‖² + λ Σ_{c≠j} a_jc²`` at the rows of :meth:`coupling` (the penalised profile)."""
        ch = np.arange(self.n) if channels is None else np.asarray(channels)
        lam = np.broadcast_to(np.asarray(lam, float), (ch.size,))
        if not np.any(lam):
            r = self.residual(D)
            return np.einsum("ik,ik->i", r, r)
        A = self.coupling(D, lam, ch)
        r = D - A @ self.X.T
        off = A.copy()
        off[np.arange(ch.size), ch] = 0.0
        pen = np.where(np.isfinite(lam), lam, 0.0) * np.einsum("ij,ij->i", off, off)
        return np.einsum("ik,ik->i", r, r) + pen

    @property
    def ridge_basis(self):
        """:class:`~ecogsteer.estimation.coupling.RidgeBasis` of the regressors (made once)."""
        if self._ridge is None:
            from .coupling import RidgeBasis

            p = None if self._prefix_of is None else self._prefix_of()
            N = self.X.shape[0]
            same = [f[2] for f in (p._folds or ()) if f[0] == N] if p is not None else []
            # the window's fold on the same rows: the same matrix, the same factorisation (bit-identical)
            self._ridge = same[0] if same and np.array_equal(p.X[:N], self.X) else RidgeBasis(self.X)
        return self._ridge

    @property
    def xx(self) -> np.ndarray:
        """``‖x_j‖²`` of the regressors: the diagonal of ``XᵀX`` as the ridge basis forms it (without its eigh)."""
        if self._ridge is not None:
            return self._ridge.xx
        if self._xx is None:
            self._xx = np.diag(self.X.T @ self.X).copy()
        return self._xx

    @property
    def folds(self) -> list:
        """:func:`~ecogsteer.estimation.coupling.validation_folds` of the regressors (made once)."""
        if self._folds is None:
            from .coupling import validation_folds

            self._folds = validation_folds(self.X)
        return self._folds

    @property
    def T(self) -> np.ndarray:
        """``T = Ur X`` (r, n): the regressors in the coordinates of :attr:`Ur` (``X = Urᵀ T``), made once."""
        if self._T is None:
            self._T = self.Ur @ self.X
        return self._T

    @property
    def regressor_svd(self):
        """``(W, s, Vt)``: the SVD of :attr:`T` (``X = Urᵀ T``), made once."""
        if self._tsvd is None:
            self._tsvd = np.linalg.svd(self.T, full_matrices=False)
        return self._tsvd

    @property
    def mean_square(self) -> float:
        """``s² = tr(XᵀX)/(n N)``: the mean square of the regressors (the unit of the ridge ``λ``)."""
        return float(np.einsum("kj,kj->", self.X, self.X)) / self.X.size
