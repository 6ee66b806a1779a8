"""Regularised coupling of one window: ridge and lasso towards ``A = 0`` off the diagonal, by forward validation.

Given the orders ``α``, row ``i`` of ``A`` regresses ``d_i[k] = Δ^{α_i} x_i[k]`` on the previous
sample of every channel, ``x[k−1]``.  At 2 channels least squares is sound; at the 64–128 contacts of a
clinical grid a window of 500–1000 samples holds too few samples for ``n²`` couplings between strongly
correlated channels, and the least-squares ``A`` predicts the next window worse than no coupling at all
(``docs/estimation.md``, §11).  The estimators here (option ``coupling``):

``"ridge"``
    ``min_a ‖d_i − X a‖² + λ Σ_{j≠i} a_j²``: shrinks the couplings towards 0, the channel's own
    coefficient ``a_i`` is free.  ``λ → ∞`` is the uncoupled model, ``λ = 0`` least squares.
``"lasso"``
    ``min_a ½‖d_i − X a‖² + λ Σ_{j≠i} w_j |a_j|`` (adaptive weights ``w_j = 1/|a_j^ridge|``), solved
    for all rows at once by ADMM on one factorisation of ``XᵀX`` (:func:`lasso_rows`).
``"uncoupled"``
    diagonal ``A``.
``"ls"``
    least squares, as Reed et al. (for reproduction).
``"auto"`` (default of the profile estimator)
    the ridge path ``λ ∈ {0} ∪ ρ·s² ∪ {∞}`` — least squares, :data:`RIDGE_GRID` and the uncoupled
    model — and ``λ`` chosen by forward validation inside the window (:func:`forward_validation`):
    never worse, on the validation blocks, than no coupling.

The penalty is a single ``λ`` per window, chosen on the pooled relative validation error
``Σ_i SSE_i(λ)/SSE_i(∞)``: a per-channel choice was tried and predicted the next window worse on
the shared recordings (selection noise).  ``λ`` is absolute (``ρ`` times the regressors' mean square
``s² = tr(XᵀX)/(nN)``), so the same ``λ`` means the same prior on the shorter fold fits.

All regressions share the matrix ``X``: one eigendecomposition of ``XᵀX`` per fold serves every
channel and every ``λ`` (:class:`RidgeBasis`); with ``e_i`` unpenalised the solution is a rank-one
update of the ridge solution, ``a_i = S b_i + λ t_i S e_i`` with ``S = (XᵀX + λI)⁻¹``, ``b_i = Xᵀd_i``
and ``t_i = (S b_i)_i / (1 − λ S_ii)`` (Sherman–Morrison), where
``1 − λ S_ii = Σ_m V_im² s_m²/(s_m² + λ)`` is formed without cancellation.

Arrays are time-first: ``X`` has shape ``(N, n)``.  A private module of the ``estimation`` layer.
"""

from __future__ import annotations

import numpy as np

from ..errors import EstimationError

__all__ = ["COUPLINGS", "RIDGE_GRID", "FOLD_CUTS", "RidgeBasis", "validation_folds", "forward_validation",
           "choose_penalty", "lasso_rows", "check_coupling", "COUPLING_RULES", "SKILL_TIE", "MIN_GAIN",
           "SKILL_PREDICTORS", "skill_losses"]

#: The coupling estimators (see the module docstring).
COUPLINGS = ("auto", "ridge", "lasso", "uncoupled", "ls")
#: ``ρ`` of the ridge path, ``λ = ρ · s²`` (``s²``: mean square of the regressors); 0 and ∞ are least
#: squares and the uncoupled model.
RIDGE_GRID = np.r_[0.0, np.logspace(1.0, 6.0, 6), np.inf]
#: Least relative improvement of the validated one-step error over the uncoupled model for a coupling to be
#: kept by ``"auto"``: on the shared 84-channel recording, couplings that validated 0.2–0.4 % better inside
#: their window predicted the next window up to 4 % worse (``docs/estimation.md`` §11).
MIN_GAIN = 0.01
#: Relative difference of two predictors' held-out errors below which they are reported as equal (a model
#: whose penalty kept no coupling in most windows is the uncoupled model there, to rounding).
SKILL_TIE = 1e-3
#: The predictors without coupling of the held-out skill: key (of ``rel_err_<key>``), name, whether it has
#: parameters (a loss to one without is a defect of the model whichever it is).
SKILL_PREDICTORS = (("persistence", "persistence", False), ("linear", "linear extrapolation", False),
                    ("uncoupled", "the uncoupled model", True), ("var1", "a ridge VAR(1)", True))


def skill_losses(ratios: dict) -> tuple[list, list]:
    """The predictors a model loses to, from its error ratios (model error ÷ predictor's, key → value or None).

    Returns ``(free, fitted)`` in :data:`SKILL_PREDICTORS` order: those
    without parameters it loses to at all (ratio > 1), and those with
    parameters it loses to beyond :data:`SKILL_TIE` (a penalty that kept no
    coupling makes the model the uncoupled one, to rounding).

    Examples
    --------
    >>> skill_losses({"persistence": 0.8, "linear": 1.2, "uncoupled": 1.0004, "var1": 1.1})
    (['linear'], ['var1'])
    """
    free = [k for k, _, par in SKILL_PREDICTORS if not par and ratios.get(k) is not None and ratios[k] > 1.0]
    fitted = [k for k, _, par in SKILL_PREDICTORS
              if par and ratios.get(k) is not None and ratios[k] > 1.0 + SKILL_TIE]
    return free, fitted


#: Forward validation: fold ``f`` fits rows ``[0, c_f N)`` and predicts rows ``[c_f N, c_{f+1} N)``.
FOLD_CUTS = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
#: One line per estimator, for ``estimation.json`` and the report.
COUPLING_RULES = {
    "auto": "ridge path from least squares to the uncoupled model (off-diagonal penalty), one penalty per window "
            "by forward validation (5 folds, one-standard-error rule); alpha profiled under the penalty",
    "ridge": "off-diagonal ridge, one penalty per window by forward validation (5 folds, one-standard-error "
             "rule); alpha profiled under the penalty",
    "lasso": "adaptive lasso off the diagonal (ADMM), its weight by forward validation; alpha profiled under the "
             "validated ridge penalty (the rows of A at the other modes of a two-valued alpha are ridge rows)",
    "uncoupled": "diagonal A (no coupling); alpha profiled under it",
    "ls": "least squares (Reed et al.)",
}
#: Relative eigenvalue below which a direction of ``XᵀX`` is null (least squares: minimum norm).
_NULL = 1e-13


def check_coupling(coupling: str, estimator: str = "profile") -> str:
    """The coupling estimator to use: ``coupling`` validated, ``None`` resolved per ``estimator``.

    ``None`` means the estimator's default: ``"auto"`` for ``"profile"``, ``"ls"`` for ``"wavelet"``
    (so that it still equals the published ``fracOrdUU``).
    """
    if coupling is None:
        return "auto" if estimator == "profile" else "ls"
    if coupling not in COUPLINGS:
        raise EstimationError(f"coupling must be one of {', '.join(repr(c) for c in COUPLINGS)}, got {coupling!r}")
    return coupling


class RidgeBasis:
    """The eigendecomposition ``XᵀX = V diag(s²) Vᵀ`` of one block of regressors, for every ridge row.

    Parameters
    ----------
    X : ndarray, shape (N, n)
        Regressors ``x[k−1]`` of the rows fitted.
    """

    def __init__(self, X: np.ndarray):
        G = X.T @ X
        s2, V = np.linalg.eigh(G)  # LAPACK syevd: as fast as the fastest SciPy driver (evd) at n = 16–128
        top = s2[-1] if s2.size else 0.0
        self.s2 = np.where(s2 > _NULL * top, s2, 0.0)
        self.V = V
        self.xx = np.diag(G).copy()  # ‖x_j‖²
        self.n = X.shape[1]

    def rotate(self, XtD: np.ndarray) -> np.ndarray:
        """``Vᵀ XᵀD`` for the cross-products ``XtD`` (n, m) of the targets."""
        return self.V.T @ XtD

    def rows(self, Bt: np.ndarray, channels: np.ndarray, lam) -> np.ndarray:
        """Coefficient rows ``a_j`` (m, n) of targets ``j`` with own channel ``channels[j]``.

        ``Bt = Vᵀ Xᵀ D`` (n, m) from :meth:`rotate`; ``lam`` a scalar or (m,).
        ``λ = 0``: the minimum-norm least squares; ``λ = ∞``: only ``a_{j, channels[j]}``.
        """
        return (self.V @ self.rotated_rows(Bt, channels, lam)).T + self._uncoupled_part(Bt, channels, lam)

    def rotated_rows(self, Bt, channels, lam) -> np.ndarray:
        """``Vᵀ a_j`` (n, m) of the finite-``λ`` rows (zero columns where ``λ = ∞``, see :meth:`rows`)."""
        ch = np.asarray(channels)
        lam = np.broadcast_to(np.asarray(lam, float), (ch.size,))
        s2 = self.s2[:, None]
        fin = np.isfinite(lam)
        C = np.zeros((self.n, ch.size))
        zero = fin & (lam == 0)
        if zero.any():
            inv = np.divide(1.0, self.s2, out=np.zeros_like(self.s2), where=self.s2 > 0)
            C[:, zero] = inv[:, None] * Bt[:, zero]
        pos = fin & (lam > 0)
        if pos.any():
            L = lam[pos]
            Dl = 1.0 / (s2 + L)  # (n, m')
            Vc = self.V[ch[pos]].T  # (n, m'): column j is V[channel_j, :]
            Bp = Bt[:, pos]
            sb = np.einsum("mj,mj->j", Vc * Dl, Bp)  # (S b_j)_{channel j}
            den = np.einsum("mj,mj->j", Vc * Vc, s2 * Dl)  # 1 − λ S_ii, without cancellation
            C[:, pos] = Dl * (Bp + (L * sb / den) * Vc)
        return C

    def rotated_path(self, Bt: np.ndarray, lams, channels=None) -> np.ndarray:
        """:meth:`rotated_rows` of every target for every ``λ`` of ``lams`` in one call.

        Parameters
        ----------
        Bt : ndarray, shape (n, m)
            ``Vᵀ Xᵀ D`` from :meth:`rotate`.
        lams : array_like, shape (L,)
            Penalties (``0``: minimum-norm least squares; non-finite: zero columns, as :meth:`rotated_rows`).
        channels : array_like of int, shape (m,), optional
            Own channel of every target (default: target ``j`` is channel ``j``, ``m = n``).

        Returns
        -------
        ndarray, shape (L, n, m)
            ``C[l]`` is :meth:`rotated_rows` ``(Bt, channels, lams[l])``.

        Notes
        -----
        With ``D_λ = diag(1/(s² + λ))`` and ``v_j = V[channels[j], :]``, the
        Sherman–Morrison terms of all the penalties are two matrix products,
        ``(S b_j)_c = Σ_m v_jm B_mj / (s_m² + λ)`` = ``((V_c ∘ B)ᵀ D)_jλ`` and
        ``1 − λ S_cc = ((V_c ∘ V_c)ᵀ (s² ∘ D))_jλ``, instead of :meth:`rotated_rows`
        on ``L`` tiled copies of ``Bt``.
        """
        lams = np.asarray(lams, float).ravel()
        n, m = Bt.shape
        ch = np.arange(m) if channels is None else np.asarray(channels)
        C = np.empty((lams.size, n, m))
        fin = np.isfinite(lams)
        pos = np.flatnonzero(fin & (lams > 0))
        if pos.size:
            lp = lams[pos]
            s2 = self.s2[:, None]
            Dl = 1.0 / (s2 + lp)  # (n, L'): diag(S) in the eigenbasis, one column per λ
            Vc = self.V[ch].T  # (n, m): column j is V[channel_j, :]
            sb = (Vc * Bt).T @ Dl  # (m, L'): (S b_j)_{channel j}
            den = (Vc * Vc).T @ (s2 * Dl)  # (m, L'): 1 − λ S_ii, without cancellation
            t = (lp * sb / den).T  # (L', m): the Sherman–Morrison weights λ t_j
            for k, li in enumerate(pos):  # C_λ = D_λ (Bt + Vc diag(λ t)), in place, slice by slice
                c = C[li]
                np.multiply(t[k], Vc, out=c)
                c += Bt
                c *= Dl[:, k, None]
        zero = np.flatnonzero(lams == 0)
        if zero.size:
            inv = np.divide(1.0, self.s2, out=np.zeros_like(self.s2), where=self.s2 > 0)
            C[zero] = inv[:, None] * Bt
        C[~fin] = 0.0
        return C

    def _uncoupled_part(self, Bt, channels, lam) -> np.ndarray:
        ch = np.asarray(channels)
        lam = np.broadcast_to(np.asarray(lam, float), (ch.size,))
        out = np.zeros((ch.size, self.n))
        inf = ~np.isfinite(lam)
        if inf.any():
            xd = np.einsum("jm,mj->j", self.V[ch[inf]], Bt[:, inf])  # x_c · d_j = (V Bt)[c, j]
            out[np.flatnonzero(inf), ch[inf]] = xd / self.xx[ch[inf]]
        return out


def validation_folds(X: np.ndarray, cuts=FOLD_CUTS) -> list:
    """The forward-validation folds of the regressors ``X`` (N, n): ``(a, b, basis, X[a:b] V)`` each.

    Fold ``f`` fits the rows ``[0, a)`` (``a = c_f N``) and predicts the rows
    ``[a, b)``; folds with fewer than ``n + 1`` fitting rows are left out.
    """
    N, n = X.shape
    edges = np.unique(np.clip((np.asarray(cuts) * N).astype(int), 0, N))
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        if a >= n + 1 and b > a:
            basis = RidgeBasis(X[:a])
            out.append((int(a), int(b), basis, X[a:b] @ basis.V))
    return out


def forward_validation(X: np.ndarray, targets: np.ndarray, lams, cuts=FOLD_CUTS, folds=None,
                       per_fold: bool = False, channels=None) -> np.ndarray:
    """Forward-validation sums of squared one-step errors of the ridge rows, per ``λ`` and target.

    Fold ``f`` fits the rows ``[0, c_f N)`` and predicts the rows
    ``[c_f N, c_{f+1} N)`` of the window; the targets' values there come from
    the recorded past (the regression rows are one-step predictions), so no
    sample predicted is used to fit.  Target ``j`` is channel ``channels[j]``'s
    (default: channel ``j``'s), whose own coefficient is not penalised.

    Parameters
    ----------
    X : ndarray, shape (N, n)
        Regressors.
    targets : ndarray, shape (N, m)
        ``m = n`` without ``channels``; several target sets on the same
        regressors and folds may be stacked side by side (e.g. ``(N, 2n)``
        with ``channels = np.r_[np.arange(n), np.arange(n)]``).
    lams : array_like, shape (L,)
        Absolute penalties (``0``: least squares, ``inf``: uncoupled), increasing.
    cuts : sequence of float
        Fold boundaries as fractions of ``N``.
    folds : list, optional
        :func:`validation_folds` of ``X`` (made from ``cuts`` if omitted).
    per_fold : bool
        Return every fold's sums, ``(F, L, m)``.
    channels : array_like of int, shape (m,), optional
        Own channel of every target column (default ``arange(n)``).

    Returns
    -------
    ndarray, shape (L, m)
        Summed over the folds (``(F, L, m)`` with ``per_fold``).

    Notes
    -----
    Per fold, the rotated rows of every finite ``λ`` come from one call of
    :meth:`RidgeBasis.rotated_path` (matrix products over the penalties, no
    tiled copies) and their predictions from one batched product with
    ``X[a:b] V``; the uncoupled model needs only ``(XᵀD)_{c_j j}/‖x_c‖²``.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> X = rng.standard_normal((400, 3)); D = X * [0.5, -0.2, 0.3] + 0.1 * rng.standard_normal((400, 3))
    >>> sse = forward_validation(X, D, [0.0, 10.0, np.inf])
    >>> bool(np.all(sse[-1] <= sse[0] * 1.02))  # the truth is uncoupled: the penalty cannot hurt much
    True
    """
    N, n = X.shape
    targets = np.asarray(targets, float)
    if targets.ndim != 2 or targets.shape[0] != N:
        raise EstimationError(f"forward validation: targets must have shape ({N}, m), got {targets.shape}")
    m = targets.shape[1]
    if channels is None:
        if m != n:
            raise EstimationError(f"forward validation: {m} target columns for {n} channels need `channels`")
        ch = np.arange(n)
    else:
        ch = np.asarray(channels)
        ch = ch.astype(int) if ch.size == 0 else ch
        if ch.shape != (m,) or not np.issubdtype(ch.dtype, np.integer) or (m and (ch.min() < 0 or ch.max() >= n)):
            raise EstimationError(f"forward validation: channels must be {m} integers in [0, {n}), got {channels!r}")
    lams = np.asarray(lams, float).ravel()
    fin = np.flatnonzero(np.isfinite(lams))
    inf = np.flatnonzero(~np.isfinite(lams))
    folds = validation_folds(X, cuts) if folds is None else folds
    if not folds:
        raise EstimationError(f"forward validation: {N} rows leave no fold with the {n + 1} fitting rows "
                              f"that {n} channels need (use a longer window)")
    out = np.zeros((len(folds), lams.size, m))
    cols = np.arange(m)
    XtT, done = np.zeros((n, m)), 0  # Xᵀ targets over the growing prefix, block by block
    for f, (a, b, basis, XvV) in enumerate(folds):
        XtT += X[done:a].T @ targets[done:a]
        done = a
        Dv = targets[a:b]
        if fin.size:
            E = np.matmul(XvV, basis.rotated_path(basis.rotate(XtT), lams[fin], ch))  # (L', b − a, m)
            E -= Dv  # the error's sign does not matter
            out[f, fin] = np.einsum("lkj,lkj->lj", E, E)
        if inf.size:  # the own channel only: x_c · d_j / ‖x_c‖², x_c · d_j = (XᵀD)[c, j]
            E = Dv - X[a:b][:, ch] * (XtT[ch, cols] / basis.xx[ch])
            out[f, inf] = np.einsum("kj,kj->j", E, E)
    return out if per_fold else out.sum(axis=0)


def choose_penalty(sse: np.ndarray, min_gain: float = 0.0) -> int:
    """Index of the ``λ`` (increasing, the last one ``∞``) chosen from forward-validation errors.

    ``sse`` is ``(F, L, m)`` (:func:`forward_validation` with ``per_fold``).
    The criterion of fold ``f`` is the mean relative error
    ``c_f(λ) = mean_j SSE_fj(λ)/SSE_fj(∞)`` (the uncoupled model scores 1 and
    channels of any amplitude weigh alike).  The *one-standard-error rule*
    (Hastie, Tibshirani & Friedman 2009, §7.10) then takes the largest ``λ``
    whose mean criterion is within one standard error (over the folds, of its
    difference to the best ``λ``) of the best: a coupling is kept only where
    the validation supports it.  With ``min_gain`` > 0, a choice that lowers the
    criterion by less than that fraction of the last ``λ``'s is replaced by the
    last (``∞``: no coupling).
    """
    sse = np.asarray(sse, float)
    if sse.ndim == 2:
        sse = sse[None]
    ref = sse[:, -1:, :]
    ok = np.all(ref[:, 0] > 0, axis=0)
    if not ok.any():
        return sse.shape[1] - 1
    c = np.mean(sse[:, :, ok] / ref[:, :, ok], axis=2)  # (F, L)
    c = np.where(np.isfinite(c), c, np.inf)
    m = c.mean(axis=0)
    best = int(np.argmin(m))
    F = c.shape[0]
    diff = c - c[:, best : best + 1]
    se = np.std(diff, axis=0, ddof=1) / np.sqrt(F) if F > 1 else np.zeros(m.size)
    within = np.flatnonzero((m - m[best] <= se) & np.isfinite(m))
    pick = int(within.max()) if within.size else best
    if 1.0 - m[pick] < min_gain * m[-1]:  # a coupling that improves by less than min_gain is not kept
        return sse.shape[1] - 1
    return pick


def lasso_rows(basis: RidgeBasis, XtD: np.ndarray, lam: float, weights: np.ndarray, *, start=None,
               rho: float | None = None, max_iter: int = 500, abstol: float = 1e-7, reltol: float = 1e-5):
    """Rows of ``A`` by the (adaptive) lasso off the diagonal, all rows at once by ADMM.

    Solves, for every channel ``i``, ``min_a ½‖d_i − X a‖² + λ Σ_{j≠i} w_ij |a_j|``
    (Boyd et al. 2011, §6.4, with the splitting ``a = z``): the ``a``-update
    ``(XᵀX + ρI) a = Xᵀd_i + ρ(z − u)`` uses the eigendecomposition of
    ``basis`` for every row, the ``z``-update soft-thresholds the couplings
    and keeps the diagonal.

    Parameters
    ----------
    basis : RidgeBasis
    XtD : ndarray, shape (n, n)
        ``Xᵀ D``, column ``i`` for channel ``i``.
    lam : float
    weights : ndarray, shape (n, n)
        ``w_ij`` for row ``i`` (the diagonal is ignored).
    start : ndarray, shape (n, n), optional
        Warm start (rows of ``A``).

    Returns
    -------
    A : ndarray, shape (n, n)
        The thresholded iterate ``z`` (exact zeros off the support).
    iterations : int
    """
    n = basis.n
    rho = float(np.mean(basis.s2)) if rho is None else float(rho)
    if not rho > 0:
        raise EstimationError("lasso coupling: the regressors are all zero")
    Z = np.zeros((n, n)) if start is None else np.array(start, float).T  # columns: rows of A
    U = np.zeros((n, n))
    thr = (lam / rho) * np.asarray(weights, float).T
    np.fill_diagonal(thr, 0.0)
    Dinv = 1.0 / (basis.s2 + rho)
    V = basis.V
    it = 0
    while it < max_iter:
        it += 1
        Th = V @ (Dinv[:, None] * (V.T @ (XtD + rho * (Z - U))))
        Z_old = Z
        Y = Th + U
        Z = np.sign(Y) * np.maximum(np.abs(Y) - thr, 0.0)
        U = Y - Z
        r = np.linalg.norm(Th - Z)
        s = rho * np.linalg.norm(Z - Z_old)
        if (r <= n * abstol + reltol * max(np.linalg.norm(Th), np.linalg.norm(Z))
                and s <= n * abstol + reltol * rho * np.linalg.norm(U)):
            break
    return Z.T, it
