"""Estimate a DTLFON ``Δ^α x[k+1] = A x[k] + B u[k]`` from one window of data.

Two estimators of the orders ``α`` are provided; ``A`` is then the least-squares
coupling of the Grünwald–Letnikov difference on the previous sample.

``"profile"`` (default)
    Per channel, ``α_i ∈ [0, α_max]`` minimises the residual sum of squares of
    regressing ``Δ^{α_i} x_i[k]`` on ``x[k−1]`` (all channels as regressors),
    ``k = 1 … K−1``.  Given ``α`` the rows of ``A`` decouple, and every row
    shares the same regressor matrix, so one SVD serves the whole window and
    the search is a 1-D problem per channel: a coarse grid for all channels at
    once (one batched FFT convolution), then a vectorised bounded Brent search.
    This is the conditional Gaussian (profile) likelihood of the model, and it
    is consistent.  Its confidence interval is the profile-likelihood interval
    ``{α : N log(RSS(α)/RSS(α̂)) ≤ χ²₁(0.95)}`` with ``N = K−1`` equations.

``"wavelet"``
    The published method of Gupta, Pequito & Bogdan, "Learning latent
    fractional dynamics with unknown unknowns" (ACC 2019) and "Dealing with
    unknown unknowns" (ACC 2018), used for ECoG by Reed et al. (2022, 2023):
    ``α_i`` is half the slope of ``log2`` of the Haar detail-coefficient
    variance against the dyadic level (:func:`haar_alpha`), and ``A`` is fitted
    on a 20-term Grünwald–Letnikov difference.  Reference code: GitHub
    ``gaurav71531/UUknowns``, ``fracModel.py`` (class ``fracOrdUU``, commit
    040cf0c6), and its copy used for the epilepsy pipeline, GitHub
    ``Yaoyuewang/fractional-control-epilepsy``, ``FOS/functions.py`` (commit
    32377f94), which defaults to one pass (``niter = 1``).  For a DTLFON the
    detail variance only follows ``2^{2αj}`` when ``A_ii = 0``: a non-zero
    ``A_ii`` flattens the spectrum ``|(1 − e^{−iω})^α − A_ii e^{−iω}|^{−2}`` at
    low frequency, so the wavelet slope is biased towards 0.

Unknown inputs (Gupta et al.): after ``α`` and ``A``, the sparse inputs ``u[k]``
solve, for every time step, ``min ½‖y_k − B u_k‖² + λ‖u_k‖₁`` with
``y_k = Δ^α x[k+1] − A x[k]``, by Boyd's lasso ADMM with the published settings
(``λ = 0.5``, ``ρ = 1/λ``, at most 100 iterations, ``ABSTOL = 1e-4``,
``RELTOL = 1e-2``); :func:`lasso_admm` runs all time steps at once and keeps
each step's own stopping rule.  As in the published one-pass code, ``A`` is then
refitted on ``Δ^α x − B u``.

Arrays are time-first: ``x`` has shape ``(K, n)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import fft as sp_fft
from scipy import linalg as sla
from scipy import stats

from .fractional import _gl_recursion, gl_weights

__all__ = [
    "EstimationError",
    "WindowFit",
    "fit_window",
    "haar_alpha",
    "profile_alpha",
    "ProfileAlpha",
    "lasso_admm",
    "heuristic_B",
    "WAVELET_MEMORY",
    "DEFAULT_ALPHA_MAX",
]

#: Number of past samples in the published wavelet estimator's GL difference (``numFract``).
WAVELET_MEMORY = 20
#: Default upper bound of the profile search: the 0–1 range reported for ECoG, with margin.
DEFAULT_ALPHA_MAX = 1.5
_GOLDEN = 0.5 * (3.0 - np.sqrt(5.0))
_SQRT_EPS = np.sqrt(np.finfo(float).eps)
#: Largest batch (channels × orders × FFT length) convolved at once.
_CHUNK = 1 << 22


class EstimationError(ValueError):
    """The data cannot be fitted; the message says why (and ``channels`` lists the culprits)."""

    def __init__(self, message: str, channels=()):
        super().__init__(message)
        self.channels = tuple(int(c) for c in channels)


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
    if memory is None:
        return default
    if isinstance(memory, str) and memory.strip().lower() == "full":
        return None
    if isinstance(memory, bool) or not isinstance(memory, (int, np.integer)) or memory < 0:
        raise EstimationError(f'memory must be None, "full" or a non-negative integer, got {memory!r}')
    return int(memory)


# --------------------------------------------------------------------------- Haar slope


def haar_alpha(x) -> np.ndarray:
    """Fractional orders by the Haar-wavelet slope of Gupta et al. (published code).

    For each channel (mean removed), the Haar transform is iterated on the
    approximation coefficients, ``a_{j+1}[m] = (s[2m] + s[2m+1])/√2`` and
    ``d_{j+1}[m] = (s[2m+1] − s[2m])/√2``, over ``J = ⌊log2 K⌋`` levels.  The
    unbiased variance (``ddof = 1``) of the details at levels ``j = 1 … J−1``
    (the last level, with at most three coefficients, is dropped) is regressed
    in ``log2`` on ``j``, and ``α = slope / 2``: a fractionally integrated
    process ``Δ^α x = e`` has spectrum ``∝ |ω|^{−2α}``, so its detail variance
    grows as ``2^{2αj}``.  The value is returned as computed; it may be
    negative (anti-persistent data).

    This reproduces ``fracOrdUU._getFractionalOrder`` of GitHub
    ``gaurav71531/UUknowns`` (``fracModel.py``) to rounding, vectorised over
    channels.  The copy in ``Yaoyuewang/fractional-control-epilepsy`` adds
    ``1e-10`` to each variance before the logarithm, which is not done here (it
    depends on the units of the data).  The MATLAB ``WT_estimator_v4.m`` of the
    same repository uses another convention (first 7 levels, ``1 − slope/2``)
    and is not followed.

    Parameters
    ----------
    x : array_like, shape (K, n)
        ``K >= 8`` samples.

    Returns
    -------
    ndarray, shape (n,)
    """
    x = _check_data(x, min_samples=8)
    K = x.shape[0]
    n_scales = int(np.floor(np.log2(K)))
    s = x - x.mean(axis=0)
    logvar = np.empty((n_scales - 1, x.shape[1]))
    for level in range(n_scales - 1):
        m = s.shape[0] // 2
        a, b = s[: 2 * m : 2], s[1 : 2 * m : 2]
        c = (a + b) / 2  # the published arithmetic, kept for bit-level agreement
        d = -2 * (a - c) / np.sqrt(2)
        s = 2 * c / np.sqrt(2)
        logvar[level] = np.log2(np.var(d, axis=0, ddof=1))
    j = np.arange(1, n_scales, dtype=float)
    jc = j - j.mean()
    slope = jc @ (logvar - logvar.mean(axis=0)) / (jc @ jc)
    return slope / 2


# --------------------------------------------------------------------------- the regression


class _Design:
    """The regression of one window: ``Δ^{α_i} x_i[k]`` on ``x[k−1]``, ``k = 1 … K−1``.

    Holds the SVD of the regressor matrix (numerical rank as in
    ``numpy.linalg.matrix_rank``) and the FFT of the data, so that the
    difference for any orders costs one product and one inverse FFT.
    """

    def __init__(self, x: np.ndarray, history: np.ndarray | None, memory: int | None):
        K, n = x.shape
        self.K, self.n = K, n
        self.H = 0 if history is None else history.shape[0]
        full = x if history is None else np.vstack([history, x])
        L = full.shape[0]
        self.n_terms = L if memory is None else min(L, memory + 1)
        self.nfft = sp_fft.next_fast_len(L + self.n_terms - 1, real=True)
        self.Xf = sp_fft.rfft(full.T, n=self.nfft, axis=-1)  # (n, F), channel-major
        X = x[:-1]
        U, s, Vt = np.linalg.svd(X, full_matrices=False)
        tol = s[0] * max(X.shape) * np.finfo(float).eps if s.size else 0.0
        r = int(np.sum(s > tol))
        self.rank = r
        self.Ur = np.ascontiguousarray(U[:, :r].T)  # (r, K-1)
        self.pinvT = (Vt[:r].T / s[:r]) @ self.Ur  # pinv(X), (n, K-1)
        self.X = X

    def _kernels_f(self, alpha: np.ndarray) -> np.ndarray:
        w = _gl_recursion(np.asarray(alpha, float).ravel(), self.n_terms)  # any real order
        return sp_fft.rfft(w.T, n=self.nfft, axis=-1)

    def diff(self, alpha, channels=None) -> np.ndarray:
        """``Δ^α x_i[k]`` for ``k = 1 … K−1``, channel-major ``(m, K−1)``."""
        alpha = np.asarray(alpha, float)
        ch = np.arange(self.n) if channels is None else np.asarray(channels)
        y = sp_fft.irfft(self.Xf[ch] * self._kernels_f(alpha), n=self.nfft, axis=-1)
        return y[:, self.H + 1 : self.H + self.K]

    def residual(self, d: np.ndarray) -> np.ndarray:
        """Residual of the least-squares fit of rows ``d`` (…, K−1) on the regressors."""
        return d - (d @ self.Ur.T) @ self.Ur

    def rss(self, alpha, channels) -> np.ndarray:
        r = self.residual(self.diff(alpha, channels))
        return np.einsum("ik,ik->i", r, r)

    def rss_grid(self, grid: np.ndarray) -> np.ndarray:
        """RSS of every channel at every order of ``grid``, shape (G, n), in memory-bounded chunks."""
        G = grid.size
        Wf = self._kernels_f(grid)  # (G, F)
        out = np.empty((G, self.n))
        step = max(1, _CHUNK // (G * self.nfft))
        for c0 in range(0, self.n, step):
            c1 = min(self.n, c0 + step)
            y = sp_fft.irfft(self.Xf[c0:c1, None, :] * Wf[None], n=self.nfft, axis=-1)
            d = y[:, :, self.H + 1 : self.H + self.K]
            r = self.residual(d)
            out[:, c0:c1] = np.einsum("igk,igk->gi", r, r)
        return out

    def coupling(self, D: np.ndarray) -> np.ndarray:
        """Minimum-norm least-squares ``A`` with rows ``D[i] ≈ A[i] · x[k−1]``; D is (n, K−1)."""
        return D @ self.pinvT.T


# --------------------------------------------------------------------------- profile search


@dataclass(frozen=True)
class ProfileAlpha:
    """Result of :func:`profile_alpha` (all arrays of shape (n,) unless stated)."""

    alpha: np.ndarray
    rss: np.ndarray
    ci: np.ndarray | None  # (n, 2)
    at_bound: np.ndarray  # bool
    grid: np.ndarray  # (G,)
    rss_grid: np.ndarray  # (G, n)
    rank: int
    n_equations: int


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
    """Vectorised Illinois (modified false position) root of ``g`` in brackets ``[left, right]``."""
    left, right, gl, gr = (np.array(t, float) for t in (left, right, gl, gr))
    last = np.zeros(left.size, int)
    for _ in range(maxiter):
        act = np.flatnonzero(right - left > xtol)
        if act.size == 0:
            break
        L, R, GL, GR = left[act], right[act], gl[act], gr[act]
        xr = (L * GR - R * GL) / (GR - GL)
        xr = np.clip(xr, L, R)  # guards rounding only: the bracket is kept
        gx = g(xr, act)
        same_left = np.sign(gx) == np.sign(GL)
        lst = last[act]
        left[act] = np.where(same_left, xr, L)
        gl[act] = np.where(same_left, gx, np.where(lst == -1, GL / 2, GL))
        right[act] = np.where(same_left, R, xr)
        gr[act] = np.where(same_left, np.where(lst == 1, GR / 2, GR), gx)
        last[act] = np.where(same_left, 1, -1)
        hit = gx == 0
        left[act[hit]] = right[act[hit]] = xr[hit]
    return 0.5 * (left + right)


def _profile(design: _Design, alpha_max: float, grid_step: float, xtol: float,
             ci: bool, level: float, ci_xtol: float) -> ProfileAlpha:
    n = design.n
    G = max(3, int(np.ceil(alpha_max / grid_step)) + 1)
    grid = np.linspace(0.0, alpha_max, G)
    R = design.rss_grid(grid)  # (G, n)
    if not np.all(np.isfinite(R)):
        raise EstimationError("the residual sum of squares is not finite; the data overflow")
    ch = np.arange(n)
    g0 = np.argmin(R, axis=0)
    lo, hi = np.maximum(g0 - 1, 0), np.minimum(g0 + 1, G - 1)
    # seed Brent with the grid minimum and its two neighbours (or the next one inwards)
    nb1 = np.where(g0 == 0, 1, np.where(g0 == G - 1, G - 2, np.where(R[lo, ch] <= R[hi, ch], lo, hi)))
    nb2 = np.where(g0 == 0, 2, np.where(g0 == G - 1, G - 3, np.where(nb1 == lo, hi, lo)))

    def f(a, idx):
        return design.rss(a, idx)

    alpha, rss = _brent_bounded(f, grid[lo], grid[hi], grid[g0], R[g0, ch], grid[nb1], R[nb1, ch],
                                grid[nb2], R[nb2, ch], xatol=xtol)
    at_bound = (alpha <= 0.0) | (alpha >= alpha_max)
    N = design.K - 1
    interval = None
    if ci:
        crit = stats.chi2.ppf(level, 1)
        interval = _profile_ci(design, grid, R, alpha, rss, N, crit, alpha_max, ci_xtol)
    for arr in (alpha, rss, at_bound, grid, R):
        arr.setflags(write=False)
    return ProfileAlpha(alpha, rss, interval, at_bound, grid, R, design.rank, N)


def _profile_ci(design, grid, R, alpha, rss, N, crit, alpha_max, xtol):
    """Profile-likelihood interval ``{α : N log(RSS(α)/RSS(α̂)) ≤ crit}`` per channel."""
    n = alpha.size
    gg = N * np.log(R / rss) - crit  # (G, n), >= -crit everywhere
    below = grid[:, None] < alpha[None, :]
    above = grid[:, None] > alpha[None, :]
    out = np.empty((n, 2))
    # lower end: last grid point below alpha with g >= 0 brackets the crossing
    cand_lo = below & (gg >= 0)
    has_lo = cand_lo.any(axis=0)
    i_lo = np.where(has_lo, grid.size - 1 - np.argmax(cand_lo[::-1], axis=0), 0)
    cand_hi = above & (gg >= 0)
    has_hi = cand_hi.any(axis=0)
    i_hi = np.where(has_hi, np.argmax(cand_hi, axis=0), grid.size - 1)
    out[:, 0] = 0.0
    out[:, 1] = alpha_max
    idx_lo, idx_hi = np.flatnonzero(has_lo), np.flatnonzero(has_hi)
    ch = np.concatenate([idx_lo, idx_hi])
    if ch.size:
        ch_ = np.arange(n)
        # lower: [grid[i], min(grid[i+1], alpha)], g(grid[i]) >= 0 > g(right)
        l_lo = grid[i_lo[idx_lo]]
        nxt = np.minimum(i_lo[idx_lo] + 1, grid.size - 1)
        r_lo = np.where(grid[nxt] < alpha[idx_lo], grid[nxt], alpha[idx_lo])
        gr_lo = np.where(grid[nxt] < alpha[idx_lo], gg[nxt, ch_[idx_lo]], -crit)
        # upper: [max(grid[i-1], alpha), grid[i]]
        r_hi = grid[i_hi[idx_hi]]
        prv = np.maximum(i_hi[idx_hi] - 1, 0)
        l_hi = np.where(grid[prv] > alpha[idx_hi], grid[prv], alpha[idx_hi])
        gl_hi = np.where(grid[prv] > alpha[idx_hi], gg[prv, ch_[idx_hi]], -crit)
        left = np.concatenate([l_lo, l_hi])
        right = np.concatenate([r_lo, r_hi])
        gl = np.concatenate([gg[i_lo[idx_lo], idx_lo], gl_hi])
        gr = np.concatenate([gr_lo, gg[i_hi[idx_hi], idx_hi]])
        base = rss[ch]

        def g(a, idx):
            return N * np.log(design.rss(a, ch[idx]) / base[idx]) - crit

        roots = _illinois(g, left, right, gl, gr, xtol)
        out[idx_lo, 0] = roots[: idx_lo.size]
        out[idx_hi, 1] = roots[idx_lo.size :]
    return out


def profile_alpha(x, *, alpha_max: float = DEFAULT_ALPHA_MAX, memory=None, history=None,
                  ci: bool = True, level: float = 0.95, grid_step: float = 0.1,
                  xtol: float = 1e-6, ci_xtol: float = 1e-4) -> ProfileAlpha:
    """Profile-likelihood orders ``α̂_i = argmin_{α ∈ [0, α_max]} RSS_i(α)``.

    ``RSS_i(α) = min_a Σ_{k=1}^{K−1} (Δ^α x_i[k] − a·x[k−1])²`` — the
    conditional Gaussian likelihood of ``Δ^α x[k] = A x[k−1] + e[k]``,
    profiled over ``A``.  The search is a grid of step ``grid_step`` over
    ``[0, α_max]`` for all channels at once, refined by a vectorised bounded
    Brent search in the grid cell pair around each channel's minimum.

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
    return _profile(design, alpha_max, grid_step, xtol, ci, level, ci_xtol)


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


# --------------------------------------------------------------------------- unknown inputs


def heuristic_B(A, n_inputs: int | None = None, threshold: float = 0.01, tol: float = 1e-7) -> np.ndarray:
    """Gupta et al.'s heuristic input matrix from an estimated ``A``.

    ``fracOrdUU._setHeuristicBMat`` (GitHub ``gaurav71531/UUknowns``,
    ``fracModel.py``): keep the entries of ``A`` with ``|A_ij| > threshold``,
    take a QR factorisation (no pivoting) and keep the first ``n_inputs``
    columns whose ``|R_jj| > tol`` (linearly independent columns).  If there
    are fewer, the published fallback ``[I_p; 0]`` is used (the published code
    then raises on a rank test; ecogsteer keeps the fallback).

    Parameters
    ----------
    A : array_like, shape (n, n)
    n_inputs : int, optional
        ``p``; the published default ``⌊n/2⌋``.

    Returns
    -------
    ndarray, shape (n, p)
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    p = n // 2 if n_inputs is None else int(n_inputs)
    if not 1 <= p <= n:
        raise EstimationError(f"the number of unknown inputs must be in 1 … {n}, got {p} "
                              "(the heuristic needs at least 2 channels)")
    Bf = np.where(np.abs(A) > threshold, A, 0.0)
    R = sla.qr(Bf, mode="r")[0]
    cols = np.flatnonzero(np.abs(np.diag(R)) > tol)
    if cols.size < p:
        return np.vstack([np.eye(p), np.zeros((n - p, p))])
    return Bf[:, cols[:p]].copy()


def lasso_admm(Y, B, lam: float = 0.5, *, rho: float | None = None, max_iter: int = 100,
               abstol: float = 1e-4, reltol: float = 1e-2, return_iterations: bool = False):
    """Batched lasso ``min_u ½‖y_t − B u‖² + λ‖u‖₁`` for every row ``y_t`` of ``Y``, by ADMM.

    Boyd et al.'s lasso ADMM (``lasso.m``, as ported in the published
    ``fracOrdUU._getLassoSoln``): ``x ← (BᵀB + ρI)⁻¹(Bᵀy + ρ(z − w))``,
    ``z ← S_{λ/ρ}(x + w)``, ``w ← w + x − z``, stopped per row when
    ``‖x − z‖ < √p·abstol + reltol·max(‖x‖, ‖z‖)`` and
    ``‖ρ(z − z_old)‖ < √p·abstol + reltol·‖ρw‖``; the row's ``z`` is returned.
    All rows iterate together; a row leaves the batch at its own stopping
    iteration, so the result equals the one-row-at-a-time loop.

    Parameters
    ----------
    Y : array_like, shape (T, m)
    B : array_like, shape (m, p)
    lam : float
        ``λ > 0``.
    rho : float, optional
        Penalty parameter; ``1/λ`` as in the published code.
    max_iter, abstol, reltol
        The published settings by default.
    return_iterations : bool
        Also return the number of iterations of every row.

    Returns
    -------
    U : ndarray, shape (T, p)
    iterations : ndarray of int, shape (T,)  (if ``return_iterations``)
    """
    Y = np.asarray(Y, dtype=float)
    B = np.asarray(B, dtype=float)
    if Y.ndim != 2 or B.ndim != 2 or B.shape[0] != Y.shape[1]:
        raise EstimationError(f"lasso: Y (T, m) and B (m, p) do not match: {Y.shape} and {B.shape}")
    if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(B))):
        raise EstimationError("lasso: Y and B must be finite")
    if not lam > 0:
        raise EstimationError(f"lam must be positive, got {lam!r}")
    rho = 1.0 / lam if rho is None else float(rho)
    T, m = Y.shape
    p = B.shape[1]
    if m >= p:  # skinny: Cholesky of BᵀB + ρI
        Minv = sla.cho_solve(sla.cho_factor(B.T @ B + rho * np.eye(p), lower=True), np.eye(p))
    else:  # fat: matrix inversion lemma with I + BBᵀ/ρ
        C = sla.cho_factor(np.eye(m) + (B @ B.T) / rho, lower=True)
        Minv = np.eye(p) / rho - B.T @ sla.cho_solve(C, B) / rho**2
    Minv = 0.5 * (Minv + Minv.T)
    kappa = lam / rho
    c0 = np.sqrt(p) * abstol
    out = np.zeros((T, p))
    iters = np.full(T, max_iter)
    act = np.arange(T)
    Atb = Y @ B
    z = np.zeros((T, p))
    w = np.zeros((T, p))
    for k in range(max_iter):
        x = (Atb + rho * (z - w)) @ Minv
        zold = z
        v = x + w
        z = np.maximum(0.0, v - kappa) - np.maximum(0.0, -v - kappa)
        w = w + (x - z)
        r = np.sqrt(np.einsum("ij,ij->i", x - z, x - z))
        dz = rho * (z - zold)
        s = np.sqrt(np.einsum("ij,ij->i", dz, dz))
        eps_pri = c0 + reltol * np.sqrt(np.maximum(np.einsum("ij,ij->i", x, x), np.einsum("ij,ij->i", z, z)))
        rw = rho * w
        eps_dual = c0 + reltol * np.sqrt(np.einsum("ij,ij->i", rw, rw))
        done = (r < eps_pri) & (s < eps_dual)
        if done.any():
            out[act[done]] = z[done]
            iters[act[done]] = k + 1
            keep = ~done
            act, z, w, Atb = act[keep], z[keep], w[keep], Atb[keep]
            if act.size == 0:
                break
    out[act] = z
    return (out, iters) if return_iterations else out


# --------------------------------------------------------------------------- window fit


def _frozen(a):
    if a is None:
        return None
    a = np.array(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class WindowFit:
    """A DTLFON fitted to one window (see :func:`fit_window`).

    Attributes
    ----------
    alpha : (n,)
        Orders.
    A : (n, n)
        Coupling, ``Δ^α x[k+1] = A x[k] + …``.
    A_plus_diag_alpha : (n, n)
        ``A + diag(α)``, the lag-1 coefficient of ``x[k+1]`` (``ψ(α, 1) = −α``);
        at lag 1 only this sum is well determined.
    alpha_ci : (n, 2) or None
        Profile-likelihood interval (profile estimator with ``ci=True``).
    alpha_at_bound : (n,) bool
        The profile minimum lies on an end of ``[0, alpha_max]``.
    u : (K−1, p) or None
        Sparse unknown inputs; ``u[k−1]`` acts on the step to ``x[k]``.
    B : (n, p) or None
        Input matrix used for ``u``.
    r2 : (n,)
        In-sample one-step-ahead R² of ``x[k]`` (without the inputs ``u``).
    r2_overall : float
        ``1 − ΣRSS / ΣSS``, pooled over channels.
    rel_err_persistence, rel_err_var1 : float or None
        Held-out one-step error relative to persistence and to a VAR(1) model.
    rss : (n,)
        Residual sum of squares per channel.
    rank : int
        Numerical rank of the regressor matrix ``[x[0] … x[K−2]]``.
    estimator : str
    memory : int or None
        Lags kept in the GL sum (``None``: all available samples).
    alpha_max : float or None
    n_samples : int
    """

    alpha: np.ndarray
    A: np.ndarray
    A_plus_diag_alpha: np.ndarray
    alpha_ci: np.ndarray | None
    alpha_at_bound: np.ndarray
    u: np.ndarray | None
    B: np.ndarray | None
    r2: np.ndarray
    r2_overall: float
    rel_err_persistence: float | None
    rel_err_var1: float | None
    rss: np.ndarray
    rank: int
    estimator: str
    memory: int | None
    alpha_max: float | None
    n_samples: int

    def __post_init__(self):
        n = np.asarray(self.alpha).size
        shapes = {"alpha": (n,), "A": (n, n), "A_plus_diag_alpha": (n, n), "alpha_at_bound": (n,),
                  "r2": (n,), "rss": (n,)}
        if self.alpha_ci is not None:
            shapes["alpha_ci"] = (n, 2)
        if self.u is not None:
            if self.B is None:
                raise ValueError("WindowFit: u given without B")
            shapes["u"] = (self.n_samples - 1, np.asarray(self.B).shape[1])
            shapes["B"] = (n, np.asarray(self.B).shape[1])
        for key, shape in shapes.items():
            arr = _frozen(getattr(self, key))
            if arr.shape != shape:
                raise ValueError(f"WindowFit.{key} must have shape {shape}, got {arr.shape}")
            object.__setattr__(self, key, arr)
        object.__setattr__(self, "r2_overall", float(self.r2_overall))
        object.__setattr__(self, "rank", int(self.rank))

    @property
    def n(self) -> int:
        return self.alpha.size


def _fit_alpha_A(x, history, estimator, memory, alpha_max, ci, level):
    """α (by the chosen estimator) and the least-squares A for one window."""
    design = _Design(x, history, memory)
    if estimator == "profile":
        prof = _profile(design, alpha_max, 0.1, 1e-6, ci, level, 1e-4)
        alpha, ci_arr, at_bound = np.array(prof.alpha), prof.ci, np.array(prof.at_bound)
    else:
        alpha, ci_arr, at_bound = haar_alpha(x), None, np.zeros(x.shape[1], bool)
    D = design.diff(alpha)  # (n, K-1)
    A = design.coupling(D)
    return design, alpha, A, D, ci_arr, at_bound


def fit_window(x, *, estimator: str = "profile", memory=None, history=None,
               alpha_max: float = DEFAULT_ALPHA_MAX, unknown_inputs: bool = False, B=None,
               n_inputs: int | None = None, lam: float = 0.5, ci: bool = True, level: float = 0.95,
               holdout: float = 0.2) -> WindowFit:
    """Fit ``Δ^α x[k+1] = A x[k] (+ B u[k])`` to one window of data.

    Parameters
    ----------
    x : array_like, shape (K, n)
        The window, time first.
    estimator : {"profile", "wavelet"}
        Orders by profile likelihood (default, see :func:`profile_alpha`) or by
        the published Haar slope (:func:`haar_alpha`).
    memory : None, "full" or int
        Lags ``0 … memory`` of the GL sum.  ``None``: the estimator's default,
        all available samples for ``"profile"`` and the published 20 for
        ``"wavelet"``.
    history : array_like, shape (H, n), optional
        Samples before the window, used as memory (zero history otherwise, as
        in the published code).
    alpha_max : float
        Search range ``[0, alpha_max]`` of the profile estimator.
    unknown_inputs : bool
        Estimate sparse inputs ``u`` by :func:`lasso_admm` and refit ``A`` on
        ``Δ^α x − B u`` (one pass, as the published code).
    B : array_like, shape (n, p), optional
        Input matrix; :func:`heuristic_B` of the first ``A`` if omitted.
    n_inputs : int, optional
        ``p`` for the heuristic (default ``⌊n/2⌋``).
    lam : float
        Lasso weight λ.
    ci : bool
        Profile-likelihood interval for α (profile estimator only).
    level : float
        Its coverage.
    holdout : float
        Fraction of the window (at its end) held out for the one-step error:
        the model, persistence ``x̂[k] = x[k−1]`` and a least-squares VAR(1)
        ``x̂[k] = Â_v x[k−1]`` are fitted on the first ``1 − holdout`` part, and
        their one-step predictions of the held-out samples (the GL memory uses
        every earlier sample) are compared by the Frobenius norm of the error:
        ``rel_err_persistence = ‖e_model‖/‖e_persistence‖`` and
        ``rel_err_var1 = ‖e_model‖/‖e_var1‖`` (< 1: the model predicts better).
        ``0`` skips this (both ``None``).

    Returns
    -------
    WindowFit

    Raises
    ------
    EstimationError
        Non-finite data, a constant channel, too few samples for ``n``
        regressors, or invalid settings; the message says which channel/why.
    """
    if estimator not in ("profile", "wavelet"):
        raise EstimationError(f'estimator must be "profile" or "wavelet", got {estimator!r}')
    x = _check_data(x, min_samples=8 if estimator == "wavelet" else 2)
    K, n = x.shape
    _check_rows(K, n)
    history = _check_history(history, n)
    mem = _check_memory(memory, None if estimator == "profile" else WAVELET_MEMORY)
    amax = _check_alpha_max(alpha_max) if estimator == "profile" else None
    if not 0 <= holdout < 1:
        raise EstimationError(f"holdout must be in [0, 1), got {holdout!r}")

    design, alpha, A, D, ci_arr, at_bound = _fit_alpha_A(
        x, history, estimator, mem, amax, ci and estimator == "profile", level)

    U_in = B_used = None
    if B is not None and not unknown_inputs:
        raise EstimationError("B is only used for the unknown inputs: pass unknown_inputs=True")
    if unknown_inputs:
        if B is None:
            B_used = heuristic_B(A, n_inputs)
        else:
            B_used = np.array(B, dtype=float)
            if B_used.ndim != 2 or B_used.shape[0] != n or not np.all(np.isfinite(B_used)):
                raise EstimationError(f"B must be a finite ({n}, p) matrix, got shape {B_used.shape}")
        Y = (D - A @ design.X.T).T  # y_k = Δ^α x[k] − A x[k−1], (K−1, n)
        U_in = lasso_admm(Y, B_used, lam)
        A = design.coupling(D - B_used @ U_in.T)

    resid = design.residual(D) if U_in is None else D - A @ design.X.T
    rss = np.einsum("ik,ik->i", resid, resid)
    xc = x[1:] - x[1:].mean(axis=0)
    ss = np.einsum("ki,ki->i", xc, xc)
    r2 = 1.0 - rss / ss

    rel_p = rel_v = None
    K_tr = int(np.floor(K * (1.0 - holdout)))
    if holdout > 0:
        if K - K_tr < 1 or K_tr - 1 < n + 1:
            raise EstimationError(
                f"holdout={holdout} leaves {K_tr} training and {K - K_tr} test samples for {n} "
                f"channels; at least {n + 2} training samples are needed (use holdout=0 or a longer window)")
        rel_p, rel_v = _holdout_errors(x, history, estimator, mem, amax, level, K_tr, design)

    return WindowFit(alpha=alpha, A=A, A_plus_diag_alpha=A + np.diag(alpha), alpha_ci=ci_arr,
                     alpha_at_bound=at_bound, u=U_in, B=B_used, r2=r2,
                     r2_overall=1.0 - rss.sum() / ss.sum(), rel_err_persistence=rel_p,
                     rel_err_var1=rel_v, rss=rss, rank=design.rank, estimator=estimator,
                     memory=mem, alpha_max=amax, n_samples=K)


def _holdout_errors(x, history, estimator, mem, amax, level, K_tr, design):
    """One-step errors on ``x[K_tr:]`` of the model fitted on ``x[:K_tr]``, vs persistence and VAR(1)."""
    try:
        tr, alpha, A, _, _, _ = _fit_alpha_A(x[:K_tr], history, estimator, mem, amax, False, level)
    except EstimationError as exc:
        raise EstimationError(f"in the training part of the holdout split: {exc}", exc.channels) from None
    D = design.diff(alpha)[:, K_tr - 1 :]  # Δ^α x[k], k = K_tr … K−1
    Xp = x[K_tr - 1 : -1]  # x[k−1]
    e_model = D - A @ Xp.T
    e_pers = (x[K_tr:] - Xp).T
    A_var = np.linalg.lstsq(tr.X, x[1:K_tr], rcond=None)[0].T
    e_var = (x[K_tr:] - Xp @ A_var.T).T
    nm = np.linalg.norm(e_model)
    with np.errstate(divide="ignore"):
        rel_p = nm / np.linalg.norm(e_pers)
        rel_v = nm / np.linalg.norm(e_var)
    return (float(rel_p) if np.isfinite(rel_p) else None, float(rel_v) if np.isfinite(rel_v) else None)
