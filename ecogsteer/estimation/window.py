"""Estimate a DTLFON ``Δ^α x[k+1] = A x[k] + B u[k]`` from one window of data.

:func:`fit_window` fits one window and returns a :class:`WindowFit`.  Two estimators of the orders
``α`` are provided; ``A`` is then the least-squares coupling of the Grünwald–Letnikov difference on
the previous sample:

``"profile"`` (default)
    The profile likelihood of the model over ``α ∈ [0, α_max]``
    (:func:`~ecogsteer.estimation.profile.profile_alpha`, module :mod:`ecogsteer.estimation.profile`).

``"wavelet"``
    The published Haar-slope method of Gupta et al. and Reed et al.
    (:func:`~ecogsteer.estimation.wavelet.haar_alpha`, module :mod:`ecogsteer.estimation.wavelet`).

Unknown inputs (Gupta et al.): after ``α`` and ``A``, the sparse inputs ``u[k]`` by the lasso ADMM
(:func:`~ecogsteer.estimation.lasso.lasso_admm`, module :mod:`ecogsteer.estimation.lasso`); as in the
published one-pass code, ``A`` is then refitted on ``Δ^α x − B u``.  This module also holds the quality
flags of a channel-window (:data:`QUALITY_FLAGS`, :func:`quality_flags`) and the rule that picks one
mode of a two-valued order (:func:`resolve_branches`).

Arrays are time-first: ``x`` has shape ``(K, n)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import frozen
from ..core._threads import one_blas_thread
from ..errors import EstimationError
from ._basis import _check_alpha_max, _check_data, _check_history, _check_memory, _check_rows, _Design
from .coupling import MIN_GAIN, RIDGE_GRID, check_coupling, choose_penalty, forward_validation, lasso_rows
from .lasso import heuristic_B, lasso_admm
from .profile import _CI_XTOL, _GRID_STEP, _XTOL, DEFAULT_ALPHA_MAX, _profile, _reduced, profile_grid
from .wavelet import WAVELET_MEMORY, haar_alpha


__all__ = [
    "WindowFit",
    "fit_window",
    "DEFAULT_LAM_SCALE",
    "QUALITY_FLAGS",
    "QualityThresholds",
    "quality_flags",
    "flag_names",
    "hf_score",
    "lag2_weight",
    "resolve_branches",
    "BRANCH_RULES",
]


# --------------------------------------------------------------------------- quality


#: Quality flags of a channel-window, in bit order (bit ``k`` of :attr:`WindowFit.quality` is ``QUALITY_FLAGS[k]``).
QUALITY_FLAGS = ("ambiguous", "at_bound", "negative_alpha", "low_r2", "worse_than_persistence", "hf_artefact",
                 "worse_than_linear")


@dataclass(frozen=True)
class QualityThresholds:
    """Thresholds of the quality flags (see :func:`quality_flags` and ``docs/estimation.md``).

    Attributes
    ----------
    low_r2 : float
        ``low_r2`` flags a one-step R² of ``x[k]`` below this (default 0.5:
        the model explains less than half of the window's variance).
    persistence : float
        ``worse_than_persistence`` flags a held-out one-step error above this
        multiple of the persistence forecast's (default 1).
    hf_score : float
        ``hf_artefact`` flags a high-frequency score (:func:`hf_score`) above
        this (default 12: a first difference twelve typical steps from the
        window's typical one; Gaussian data give about 3.5 on 1000 samples,
        real ECoG mostly 3–8 with a tail to about 15).
    """

    low_r2: float = 0.5
    persistence: float = 1.0
    hf_score: float = 12.0

    def __post_init__(self):
        for k in ("low_r2", "persistence", "hf_score"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise EstimationError(f"QualityThresholds.{k} must be a finite number, got {v!r}")
            object.__setattr__(self, k, float(v))


def hf_score(x) -> np.ndarray:
    """High-frequency artefact score per channel: ``max_k |d_k − d̄| / (1.2533 · mean_k |d_k − d̄|)``.

    ``d_k = x[k] − x[k−1]`` are the first differences of the window and
    ``1.2533 · mean|d − d̄|`` (``√(π/2)`` times the mean absolute deviation)
    estimates their SD for Gaussian data while a short burst barely moves
    it.  The score is the largest step in units of the typical one: it does
    not depend on the amplitude of the channel (a seizure's larger swings
    leave it unchanged), but a brief burst of high-frequency activity, a
    movement or electrode-pop artefact, raises it.  White Gaussian
    differences give about 3 on 400 samples and 3.5 on 1000.

    Parameters
    ----------
    x : array_like, shape (K, n)

    Returns
    -------
    ndarray, shape (n,)
        0 for a channel whose differences are all equal.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.random.default_rng(0).standard_normal((400, 2)).cumsum(axis=0)
    >>> x[200:203, 1] += [60.0, -60.0, 60.0]      # a burst on channel 1
    >>> s = hf_score(x)
    >>> bool(s[0] < 5 < 8 < s[1])
    True
    """
    x = np.asarray(x, dtype=float)
    d = np.diff(x, axis=0)
    d -= d.mean(axis=0)
    a = np.abs(d)
    scale = np.sqrt(np.pi / 2) * a.mean(axis=0)
    peak = a.max(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(scale > 0, peak / np.where(scale > 0, scale, 1.0), 0.0)


def lag2_weight(alpha) -> np.ndarray:
    """The lag-2 weight ``−ψ(α, 2) = α(1 − α)/2`` of each channel's own past.

    Written as a one-step prediction, the model reads
    ``x_i[k+1] = Σ_j (A + diag α)_ij x_j[k] + α_i(1 − α_i)/2 · x_i[k−1] − Σ_{j≥3} ψ(α_i, j) x_i[k+1−j]``:
    the lag-1 matrix ``A + diag α`` and this weight are what a short window
    determines; ``α`` and ``A_ii`` separately only through the weak lags ≥ 3.
    The twin orders ``α`` and ``1 − α`` have the same weight.

    Examples
    --------
    >>> lag2_weight([0.3, 0.7, 1.5]).round(3).tolist()
    [0.105, 0.105, -0.375]
    """
    a = np.asarray(alpha, dtype=float)
    return 0.5 * a * (1.0 - a)


def quality_flags(*, ambiguous, at_bound, alpha, r2, rel_err_persistence=None, hf=None,
                  estimator: str = "profile", thresholds: QualityThresholds | None = None,
                  rel_err_linear=None) -> np.ndarray:
    """Bitmask of the quality flags of channel-windows (bit ``k``: :data:`QUALITY_FLAGS` ``[k]``).

    All inputs broadcast to one shape (e.g. ``(n,)`` for a window, ``(W, n)``
    for a recording).  The flags:

    ``ambiguous``
        The profile has a second mode in the likelihood-ratio set (α is two-valued).
    ``at_bound``
        α lies on an end of the search range ``[0, α_max]``.
    ``negative_alpha``
        The wavelet estimate of α is negative (outside the model's range).
    ``low_r2``
        One-step R² below ``thresholds.low_r2``.
    ``worse_than_persistence``
        Held-out one-step error of the channel above ``thresholds.persistence``
        times that of persistence (``x̂[k] = x[k−1]``).
    ``hf_artefact``
        :func:`hf_score` above ``thresholds.hf_score``.
    ``worse_than_linear``
        Held-out one-step error above ``thresholds.persistence`` times that of
        linear extrapolation ``x̂[k] = 2x[k−1] − x[k−2]`` (the other predictor
        without parameters).

    Returns
    -------
    ndarray of uint8

    Examples
    --------
    >>> b = quality_flags(ambiguous=[True, False], at_bound=[False, False], alpha=[0.4, 1.2],
    ...                   r2=[0.99, 0.3])
    >>> flag_names(b[0]), flag_names(b[1])
    (['ambiguous'], ['low_r2'])
    """
    th = QualityThresholds() if thresholds is None else thresholds
    alpha = np.asarray(alpha, float)
    bits = [np.asarray(ambiguous, bool), np.asarray(at_bound, bool),
            (alpha < 0) if estimator == "wavelet" else np.zeros(alpha.shape, bool),
            np.asarray(r2, float) < th.low_r2]
    with np.errstate(invalid="ignore"):
        bits.append(np.zeros(alpha.shape, bool) if rel_err_persistence is None
                    else np.asarray(rel_err_persistence, float) > th.persistence)
        bits.append(np.zeros(alpha.shape, bool) if hf is None else np.asarray(hf, float) > th.hf_score)
        bits.append(np.zeros(alpha.shape, bool) if rel_err_linear is None
                    else np.asarray(rel_err_linear, float) > th.persistence)
    out = np.zeros(np.broadcast_shapes(*(b.shape for b in bits)), np.uint8)
    for k, b in enumerate(bits):
        out |= (b.astype(np.uint8) << k)
    return out


def flag_names(bits) -> list[str]:
    """The names of the flags set in one bitmask value (see :data:`QUALITY_FLAGS`)."""
    v = int(bits)
    return [name for k, name in enumerate(QUALITY_FLAGS) if v >> k & 1]


#: How :func:`resolve_branches` chose a channel-window's order: 0 the only mode, 1 continuity with
#: the neighbouring windows, 2 the likelihood's best (no unambiguous window near enough).
BRANCH_RULES = ("unique", "continuity", "likelihood")


def resolve_branches(alpha_modes, *, neighbours: int = 2, max_distance: int = 10):
    """Choose one mode of every ambiguous channel-window: the one continuous with its neighbours.

    The rule (documented in ``docs/estimation.md``): for channel ``i`` the
    *anchors* are the windows where its profile has a single mode in the
    likelihood-ratio set.  An ambiguous window takes the median ``r`` of the
    orders of up to ``neighbours`` anchors on each side within
    ``max_distance`` windows, and keeps its mode closest to ``r``.  Without
    such an anchor it keeps the likelihood's best mode (rule 2: unresolved,
    still flagged).  Both the chosen and the other modes are kept by the
    callers; nothing is discarded.

    Parameters
    ----------
    alpha_modes : array_like, shape (W, n, M)
        Modes per window and channel by increasing deviance (mode 0: the
        likelihood's argmin), NaN-padded (``WindowFit.alpha_modes`` stacked).
    neighbours : int
        Anchors used on each side.
    max_distance : int
        Farthest anchor used, in windows.

    Returns
    -------
    choice : ndarray of int8, shape (W, n)
        Index of the chosen mode.
    rule : ndarray of int8, shape (W, n)
        Index into :data:`BRANCH_RULES`.

    Examples
    --------
    >>> import numpy as np
    >>> modes = np.array([[[1.4, np.nan]], [[0.02, 1.38]], [[1.41, np.nan]]])  # (W=3, n=1, M=2)
    >>> choice, rule = resolve_branches(modes)
    >>> choice[:, 0].tolist(), [BRANCH_RULES[r] for r in rule[:, 0]]
    ([0, 1, 0], ['unique', 'continuity', 'unique'])
    """
    m = np.asarray(alpha_modes, dtype=float)
    if m.ndim != 3 or m.shape[2] < 1:
        raise EstimationError(f"alpha_modes must have shape (W, n, M), got {m.shape}")
    if isinstance(neighbours, bool) or int(neighbours) < 1 or int(max_distance) < 1:
        raise EstimationError(f"neighbours and max_distance must be >= 1, got {neighbours!r}, {max_distance!r}")
    W, n, M = m.shape
    choice = np.zeros((W, n), np.int8)
    rule = np.zeros((W, n), np.int8)
    if M == 1:
        return choice, rule
    amb = np.isfinite(m[:, :, 1])
    for i in np.flatnonzero(amb.any(axis=0)):
        anchors = np.flatnonzero(~amb[:, i])
        w = np.flatnonzero(amb[:, i])
        ref = np.full((w.size, 2 * int(neighbours)), np.nan)
        if anchors.size:
            pos = np.searchsorted(anchors, w)
            vals = m[anchors, i, 0]
            for k in range(int(neighbours)):
                for col, j in ((2 * k, pos - 1 - k), (2 * k + 1, pos + k)):
                    ok = (j >= 0) & (j < anchors.size)
                    jj = np.clip(j, 0, anchors.size - 1)
                    ok &= np.abs(anchors[jj] - w) <= int(max_distance)
                    ref[ok, col] = vals[jj[ok]]
        has = np.isfinite(ref).any(axis=1)
        rule[w, i] = np.where(has, 1, 2)
        if has.any():
            r = np.nanmedian(ref[has], axis=1)
            d = np.abs(m[w[has], i, :] - r[:, None])
            choice[w[has], i] = np.nanargmin(np.where(np.isfinite(d), d, np.inf), axis=1)
    return choice, rule


# --------------------------------------------------------------------------- window fit


def _frozen(a, dtype=None):
    """A read-only copy of ``a`` (None stays None), :func:`ecogsteer._validate.frozen` keeping the dtype by default."""
    return frozen(a, dtype)


@dataclass(frozen=True)
class WindowFit:
    """A DTLFON fitted to one window (see :func:`fit_window`).

    Attributes
    ----------
    alpha : (n,)
        Orders (profile: the likelihood's argmin, ``alpha_modes[:, 0]``).
    A : (n, n)
        Coupling, ``Δ^α x[k+1] = A x[k] + …``.
    A_plus_diag_alpha : (n, n)
        ``A + diag(α)``, the lag-1 coefficient of ``x[k+1]`` (``ψ(α, 1) = −α``);
        at lag 1 only this sum is well determined.
    alpha_ci : (n, 2) or None
        Profile-likelihood interval (profile estimator with ``ci=True``): the
        hull of the likelihood-ratio set, which spans every mode.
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
    alpha_modes, alpha_mode_deviance : (n, M) or None
        Profile estimator: every mode of the profile in the likelihood-ratio
        set (NaN-padded), by increasing deviance ``N log(RSS(mode)/RSS(α̂))``.
    alpha_mode_A : (n, M, n) or None
        Row ``i`` of ``A`` fitted with channel ``i``'s order at each mode
        (rows decouple given α); ``alpha_mode_A[:, 0] = A``.
    alpha_ambiguous : (n,) bool
        A second mode qualifies: α is two-valued in this window.
    lag2_weight : (n,)
        ``α(1 − α)/2`` (:func:`lag2_weight`), identifiable with ``A + diag α``.
    rel_err_persistence_channels : (n,) or None
        Held-out one-step error of each channel relative to persistence.
    hf_score : (n,)
        High-frequency artefact score (:func:`hf_score`).
    quality : (n,) uint8
        Bitmask of :data:`QUALITY_FLAGS` (:func:`quality_flags`, default thresholds).
    lam : float or None
        The lasso weight λ used for the unknown inputs.
    coupling : str
        The coupling estimator (:data:`~ecogsteer.estimation.coupling.COUPLINGS`).
    penalty, penalty_rel : float
        The ridge penalty ``λ`` of the profile and of ``A`` (0: least squares,
        ``inf``: uncoupled), absolute and relative to the regressors' mean
        square (``ρ = λ/s²``).
    lasso_penalty : float or None
        ``coupling="lasso"``: the lasso weight of ``A``.
    rel_err_linear, rel_err_uncoupled : float or None
        Held-out one-step error relative to linear extrapolation and to the
        uncoupled model (``1/rel_err_uncoupled`` is the gain of the coupling).
    rel_err_linear_channels, rel_err_uncoupled_channels, rel_err_var1_channels : (n,) or None
        The same per channel (and against the ridge VAR(1)).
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
    alpha_modes: np.ndarray | None = None
    alpha_mode_deviance: np.ndarray | None = None
    alpha_mode_A: np.ndarray | None = None
    alpha_ambiguous: np.ndarray | None = None
    lag2_weight: np.ndarray | None = None
    rel_err_persistence_channels: np.ndarray | None = None
    hf_score: np.ndarray | None = None
    quality: np.ndarray | None = None
    lam: float | None = None
    coupling: str = "ls"
    penalty: float = 0.0
    penalty_rel: float = 0.0
    lasso_penalty: float | None = None
    rel_err_linear: float | None = None
    rel_err_uncoupled: float | None = None
    rel_err_linear_channels: np.ndarray | None = None
    rel_err_uncoupled_channels: np.ndarray | None = None
    rel_err_var1_channels: np.ndarray | None = None

    def __post_init__(self):
        n = np.asarray(self.alpha).size
        if self.alpha_ambiguous is None:
            object.__setattr__(self, "alpha_ambiguous", np.zeros(n, bool))
        if self.lag2_weight is None:
            object.__setattr__(self, "lag2_weight", lag2_weight(self.alpha))
        shapes = {"alpha": (n,), "A": (n, n), "A_plus_diag_alpha": (n, n), "alpha_at_bound": (n,),
                  "r2": (n,), "rss": (n,), "alpha_ambiguous": (n,), "lag2_weight": (n,)}
        if self.alpha_ci is not None:
            shapes["alpha_ci"] = (n, 2)
        if self.u is not None:
            if self.B is None:
                raise ValueError("WindowFit: u given without B")
            shapes["u"] = (self.n_samples - 1, np.asarray(self.B).shape[1])
            shapes["B"] = (n, np.asarray(self.B).shape[1])
        M = None if self.alpha_modes is None else np.shape(self.alpha_modes)[-1]
        for key, shape in (("alpha_modes", (n, M)), ("alpha_mode_deviance", (n, M)),
                           ("alpha_mode_A", (n, M, n)), ("rel_err_persistence_channels", (n,)),
                           ("rel_err_linear_channels", (n,)), ("rel_err_uncoupled_channels", (n,)),
                           ("rel_err_var1_channels", (n,)),
                           ("hf_score", (n,)), ("quality", (n,))):
            if getattr(self, key) is not None:
                shapes[key] = shape
        for key, shape in shapes.items():
            arr = _frozen(getattr(self, key), np.uint8 if key == "quality" else None)
            if arr.shape != shape:
                raise ValueError(f"WindowFit.{key} must have shape {shape}, got {arr.shape}")
            object.__setattr__(self, key, arr)
        object.__setattr__(self, "r2_overall", float(self.r2_overall))
        object.__setattr__(self, "penalty", float(self.penalty))
        object.__setattr__(self, "penalty_rel", float(self.penalty_rel))
        object.__setattr__(self, "rank", int(self.rank))

    @property
    def n(self) -> int:
        return self.alpha.size

    @property
    def flags(self) -> list[list[str]]:
        """Names of the quality flags of every channel (empty list: none)."""
        q = np.zeros(self.n, np.uint8) if self.quality is None else self.quality
        return [flag_names(v) for v in q]

    def to_model(self):
        """The fitted network ``N(α, A, B)`` as a :class:`~ecogsteer.core.model.DTLFON` (``B = I`` without inputs)."""
        from ..core.model import DTLFON

        return DTLFON(self.alpha, self.A, self.B)

    def __repr__(self) -> str:
        a = self.alpha
        return (f"WindowFit(n={self.n}, estimator={self.estimator!r}, n_samples={self.n_samples}, "
                f"alpha={a.min():.3g} … {a.max():.3g}, r2_overall={self.r2_overall:.3g}, "
                f"ambiguous={int(np.count_nonzero(self.alpha_ambiguous))}, "
                f"flagged={0 if self.quality is None else int(np.count_nonzero(self.quality))})")


@dataclass(frozen=True)
class _Coupled:
    """α, ``Δ^α x`` and ``A`` of one window under its coupling estimator (internal to :func:`fit_window`)."""

    alpha: np.ndarray
    A: np.ndarray
    D: np.ndarray
    ci: np.ndarray | None
    at_bound: np.ndarray
    prof: object
    lam: float  # absolute ridge penalty of the profile (0: least squares, inf: uncoupled)
    lasso_lam: float | None = None


def _ridge_lams(design) -> np.ndarray:
    return RIDGE_GRID * design.mean_square


def _validated_ridge(design, D, grid) -> float:
    """The ridge ``λ`` of ``grid`` (absolute) chosen by forward validation for targets ``D``.

    A window too short for any fold keeps the last (largest) ``λ`` of the grid
    when it is the uncoupled model: a coupling needs validation to be kept.
    """
    try:
        sse = forward_validation(design.X, D.T, grid, folds=design.folds, per_fold=True)
    except EstimationError:
        if np.isinf(grid[-1]):
            return float(grid[-1])
        raise
    return float(grid[choose_penalty(sse, MIN_GAIN if np.isinf(grid[-1]) else 0.0)])


def _uncoupled_alpha(red, alpha_max):
    """The orders of the uncoupled model on the profile's grid (step 0.01): the grid argmin of its profile.

    The point at which the penalty is validated, and the orders of the uncoupled
    predictor of the held-out errors; not refined.  Evaluated coarse to fine:
    every fifth grid point, then the fine grid within five steps of each
    coarse local minimum (the profile is smooth on that scale; the test
    compares with the whole grid).
    """
    grid = profile_grid(alpha_max)
    G = grid.size
    red = red.penalised(np.inf)
    coarse = np.unique(np.r_[np.arange(0, G, 5), G - 1])
    R = red.rss_grid(grid[coarse])  # (Gc, n)
    is_min = np.zeros(R.shape, bool)
    is_min[0] = R[0] <= R[1]
    is_min[-1] = R[-1] <= R[-2]
    is_min[1:-1] = (R[1:-1] <= R[:-2]) & (R[1:-1] <= R[2:])
    g, ch = np.nonzero(is_min)
    offs = np.arange(-5, 6)
    cand = np.clip(coarse[g][:, None] + offs[None, :], 0, G - 1)  # (m, 11) fine indices around each
    rss = red.rss(grid[cand].ravel(), np.repeat(ch, offs.size)).reshape(cand.shape)
    best_local = np.argmin(rss, axis=1)
    fine_idx, fine_rss = cand[np.arange(ch.size), best_local], rss[np.arange(ch.size), best_local]
    order = np.lexsort((fine_idx, fine_rss, ch))  # by channel, then RSS, then the lower α on a tie
    first = order[np.r_[True, ch[order][1:] != ch[order][:-1]]]
    out = np.empty(red.design.n)
    out[ch[first]] = grid[fine_idx[first]]
    return out


def _penalty(design, red, x, estimator, coupling, alpha_max, diff_from=None):
    """The validated ridge penalty of one window (or of a training part), and its uncoupled model.

    The targets of the forward validation are the differences at the orders
    of the uncoupled model (the grid argmin of its profile; the wavelet orders
    for the wavelet estimator).  Returns ``(lam, alpha0, D0)``: ``alpha0`` the
    uncoupled orders (None for a fixed penalty without ``diff_from``) and
    ``D0`` their differences over the rows of ``diff_from`` (default the
    design's own): the training part of a window passes the window, whose
    rows continue its own, for the held-out predictor.
    """
    fixed = {"ls": 0.0, "uncoupled": np.inf}.get(coupling)
    if fixed is not None and diff_from is None:  # nothing to validate, no held-out predictor to make
        return fixed, None, None
    alpha0 = _uncoupled_alpha(red, alpha_max) if estimator == "profile" else haar_alpha(x)
    D0 = (design if diff_from is None else diff_from).diff(alpha0)
    if fixed is not None:
        return fixed, alpha0, D0
    lams = _ridge_lams(design)
    if coupling in ("ridge", "lasso"):  # finite positive penalties only
        lams = lams[1:-1]
    return _validated_ridge(design, D0[:, : design.K - 1], lams), alpha0, D0


def _couple(design, red, x, estimator, coupling, alpha_max, ci, level, lam, diff_from=None, wavelet=None) -> _Coupled:
    """Orders and coupling of one window at the ridge penalty ``lam`` (profile: α profiled under it).

    ``diff_from``: the window of which this is the training part; the result's
    ``D`` then covers its rows (see :func:`_profile`).  ``wavelet``: the
    wavelet orders and their differences ``(alpha, D)`` if already made (they
    do not depend on the coupling).
    """
    if estimator == "profile":
        redp = red if lam == 0 else red.penalised(lam)
        prof, D_all = _profile(redp, alpha_max, _GRID_STEP, _XTOL, ci, level, _CI_XTOL, diff_from)
        alpha, ci_arr, at_bound = np.array(prof.alpha), prof.ci, np.array(prof.at_bound)
    else:
        prof = None
        alpha, D_all = wavelet if wavelet is not None else (haar_alpha(x), None)
        ci_arr, at_bound = None, np.zeros(x.shape[1], bool)
        if D_all is None:
            D_all = (design if diff_from is None else diff_from).diff(alpha)
    D = D_all[:, : design.K - 1]  # (n, K-1)
    A = design.coupling(D, lam)
    lasso_lam = None
    if coupling == "lasso":
        A, lasso_lam = _lasso_coupling(design, D, A)
    return _Coupled(alpha, A, D_all, ci_arr, at_bound, prof, lam, lasso_lam)


def _lasso_coupling(design, D, A_ridge):
    """Adaptive lasso rows at the orders of ``D``, ``λ`` by forward validation along a warm-started path."""
    n = design.n
    w = 1.0 / np.maximum(np.abs(A_ridge), 1e-12 * max(np.abs(A_ridge).max(), 1e-300))
    basis = design.ridge_basis
    XtD = design.X.T @ D.T
    # the smallest λ that zeroes every coupling: the gradient at the uncoupled fit
    A_unc = design.coupling(D, np.inf)
    grad = np.abs(design.X.T @ (D - A_unc @ design.X.T).T) / w.T  # (n, n): [j, i] for row i
    np.fill_diagonal(grad, 0.0)
    lam_max = float(grad.max())
    if not lam_max > 0:
        return A_unc, 0.0
    path = lam_max * np.logspace(0.0, -3.0, 10)
    sse = np.zeros((len(design.folds), path.size, n))
    for f, (a, b, fb, _) in enumerate(design.folds):
        XtDf = design.X[:a].T @ D[:, :a].T
        start = None
        for li, lam in enumerate(path):
            start, _ = lasso_rows(fb, XtDf, lam, w, start=start)
            E = D[:, a:b] - start @ design.X[a:b].T
            sse[f, li] = np.einsum("ik,ik->i", E, E)
    best = path.size - 1 - choose_penalty(sse[:, ::-1])  # increasing λ, the all-zero couplings last
    start = None
    for lam in path[: best + 1]:
        start, _ = lasso_rows(basis, XtD, lam, w, start=start)
    return start, float(path[best])


def _mode_rows(design, prof, A, inputs=None, lam=0.0) -> np.ndarray:
    """``(n, M, n)``: row ``i`` of A fitted with channel ``i``'s order at each of its modes.

    ``inputs`` (n, K−1), if given, is ``B u`` subtracted from the differences
    before the fit (as for the unknown-input refit of A).
    """
    n, M = prof.modes.shape
    out = np.full((n, M, n), np.nan)
    out[:, 0] = A
    ch, m = np.nonzero(np.isfinite(prof.modes[:, 1:]))
    if ch.size:
        D = design.diff(prof.modes[ch, m + 1], ch)
        if inputs is not None:
            D = D - inputs[ch]
        out[ch, m + 1] = design.coupling(D, lam, ch)
    return out


def _noise_scale(Y: np.ndarray) -> float:
    """Robust scale of the residuals ``Y`` (pooled): ``1.4826 · median |Y − median Y|``."""
    med = np.median(Y)
    s = 1.4826 * float(np.median(np.abs(Y - med)))
    if not s > 0:  # more than half of the residuals equal: fall back to the SD
        s = float(np.std(Y))
    return s


#: Default ``c`` of the scale-free lasso weight ``λ = c · σ̂`` (see :func:`fit_window`).
DEFAULT_LAM_SCALE = 3.0


@one_blas_thread
def fit_window(x, *, estimator: str = "profile", memory=None, history=None,
               alpha_max: float = DEFAULT_ALPHA_MAX, unknown_inputs: bool = False, B=None,
               n_inputs: int | None = None, lam: float | None = None, lam_scale: float = DEFAULT_LAM_SCALE,
               ci: bool = True, level: float = 0.95, holdout: float = 0.2,
               thresholds: QualityThresholds | None = None, coupling: str | None = None) -> WindowFit:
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
    lam : float, optional
        Absolute lasso weight λ, in the units of the data.  The published code
        uses ``λ = 0.5`` (pass ``lam=0.5`` to reproduce it); its result then
        depends on the units (volts or µV give different supports).
    lam_scale : float
        Without ``lam``: the scale-free weight ``λ = lam_scale · σ̂`` with
        ``σ̂ = 1.4826 · MAD`` of the residuals ``y_k = Δ^α x[k] − A x[k−1]``
        (pooled over channels and steps; the sparse inputs barely move a
        median).  The lasso is solved on ``y/σ̂`` with weight ``lam_scale``
        (stopping rules included) and ``u`` is scaled back, so rescaling the
        data rescales ``u`` and leaves its support unchanged.  Default 3: a
        step whose residual is three noise SDs away is an input.
    ci : bool
        Profile-likelihood interval for α (profile estimator only).
    level : float
        Its coverage, and the level of the likelihood-ratio set whose modes
        are reported (``alpha_modes``) and flag a window ``ambiguous``.
    holdout : float
        Fraction of the window (at its end) held out for the one-step error:
        the model is fitted on the first ``1 − holdout`` part by the same
        estimator and coupling, and its one-step predictions of the held-out
        samples (the GL memory uses every earlier sample) are compared with
        those of predictors without coupling, by the Frobenius norm of the
        error: persistence ``x̂[k] = x[k−1]`` (``rel_err_persistence``), linear
        extrapolation ``2x[k−1] − x[k−2]`` (``rel_err_linear``), the uncoupled
        model (``rel_err_uncoupled``) and a ridge VAR(1) (``rel_err_var1``);
        < 1: the model predicts better.  Per channel in the ``…_channels``
        fields.  ``0`` skips this.
    thresholds : QualityThresholds, optional
        Thresholds of the quality flags (:func:`quality_flags`).
    coupling : {"auto", "ridge", "lasso", "uncoupled", "ls"}, optional
        The estimator of ``A`` given α (:mod:`~ecogsteer.estimation.coupling`).
        Default: ``"auto"`` for the profile estimator — the ridge path from
        least squares to the uncoupled model, ``λ`` by forward validation
        inside the window, α profiled under the penalty (``docs/estimation.md``
        §11) — and ``"ls"`` for the wavelet estimator (the published method).

    Returns
    -------
    WindowFit

    Raises
    ------
    EstimationError
        Non-finite data, a constant channel, too few samples for ``n``
        regressors, or invalid settings; the message says which channel/why.

    Examples
    --------
    >>> import numpy as np
    >>> from ecogsteer.core.model import DTLFON, simulate
    >>> rng = np.random.default_rng(1)
    >>> x = simulate(DTLFON([1.5, 1.5], [[-0.3, 0.1], [0.0, -0.2]]), np.zeros(2),
    ...              rng.standard_normal((1999, 2)))
    >>> fit = fit_window(x)
    >>> fit.alpha.round(1).tolist(), fit.alpha_ambiguous.tolist()
    ([1.5, 1.5], [False, False])
    """
    if estimator not in ("profile", "wavelet"):
        raise EstimationError(f'estimator must be "profile" or "wavelet", got {estimator!r}')
    coupling = check_coupling(coupling, estimator)
    x = _check_data(x, min_samples=8 if estimator == "wavelet" else 2)
    K, n = x.shape
    _check_rows(K, n)
    history = _check_history(history, n)
    mem = _check_memory(memory, None if estimator == "profile" else WAVELET_MEMORY)
    amax = _check_alpha_max(alpha_max) if estimator == "profile" else None
    if not 0 <= holdout < 1:
        raise EstimationError(f"holdout must be in [0, 1), got {holdout!r}")
    if not 0 < level < 1:
        raise EstimationError(f"level must be in (0, 1), got {level!r}")
    if B is not None and not unknown_inputs:
        raise EstimationError("B is only used for the unknown inputs: pass unknown_inputs=True")
    if lam is not None and not (np.isfinite(lam) and lam > 0):
        raise EstimationError(f"lam must be a positive number (or None for the scale-free λ), got {lam!r}")
    if not (np.isfinite(lam_scale) and lam_scale > 0):
        raise EstimationError(f"lam_scale must be a positive number, got {lam_scale!r}")
    xc = x[1:] - x[1:].mean(axis=0)
    ss = np.einsum("ki,ki->i", xc, xc)
    if np.any(ss == 0):
        const = np.flatnonzero(ss == 0)
        raise EstimationError(f"channel(s) {const.tolist()} are constant after the first sample", const)

    K_tr = int(np.floor(K * (1.0 - holdout)))
    if holdout > 0 and (K - K_tr < 1 or K_tr - 1 < n + 1):
        raise EstimationError(
            f"holdout={holdout} leaves {K_tr} training and {K - K_tr} test samples for {n} "
            f"channels; at least {n + 2} training samples are needed (use holdout=0 or a longer window)")
    train = _Design(x[:K_tr], history, mem) if holdout > 0 else None
    design = _Design(x, history, mem, extends=train if estimator == "profile" else None)  # (the profile's Grams)
    red = red_tr = None
    if estimator == "profile":
        red, red_tr = _reduced(design, amax, train)
    try:
        ridge_lam = _penalty(design, red, x, estimator, coupling, amax)[0]
    except EstimationError as exc:
        raise EstimationError(f"validating the coupling's penalty: {exc}", exc.channels) from None
    cp = _couple(design, red, x, estimator, coupling, amax, ci and estimator == "profile", level, ridge_lam)
    alpha, A, D, ci_arr, at_bound, prof = cp.alpha, cp.A, cp.D, cp.ci, cp.at_bound, cp.prof

    U_in = B_used = lam_used = BU = None
    if unknown_inputs:
        if B is None:
            B_used = heuristic_B(A, n_inputs)
        else:
            B_used = np.array(B, dtype=float)
            if B_used.ndim != 2 or B_used.shape[0] != n or not np.all(np.isfinite(B_used)):
                raise EstimationError(f"B must be a finite ({n}, p) matrix, got shape {B_used.shape}")
        Y = (D - A @ design.X.T).T  # y_k = Δ^α x[k] − A x[k−1], (K−1, n)
        if lam is None:  # scale-free: solve on y/σ̂ with weight c, scale u back
            sigma = _noise_scale(Y)
            if not sigma > 0:
                raise EstimationError("the residuals are all zero: there is no noise scale for the lasso weight")
            U_in = lasso_admm(Y / sigma, B_used, float(lam_scale)) * sigma
            lam_used = float(lam_scale) * sigma
        else:
            U_in = lasso_admm(Y, B_used, float(lam))
            lam_used = float(lam)
        BU = B_used @ U_in.T
        A = design.coupling(D - BU, cp.lam) if coupling != "lasso" else _lasso_coupling(design, D - BU, A)[0]

    resid = design.residual(D) if U_in is None and coupling == "ls" else D - A @ design.X.T
    rss = np.einsum("ik,ik->i", resid, resid)
    r2 = 1.0 - rss / ss

    skill = None
    if holdout > 0:
        skill = _holdout_errors(x, estimator, coupling, amax, level, design, train, red_tr)

    modes = dev = mode_A = None
    ambiguous = np.zeros(n, bool)
    if prof is not None:
        modes, dev, ambiguous = prof.modes, prof.mode_deviance, prof.ambiguous
        mode_A = _mode_rows(design, prof, A, BU, cp.lam)
    hf = hf_score(x)
    sk = skill or {}
    rel_ch = sk.get("persistence_channels")
    quality = quality_flags(ambiguous=ambiguous, at_bound=at_bound, alpha=alpha, r2=r2, rel_err_persistence=rel_ch,
                            hf=hf, estimator=estimator, thresholds=thresholds,
                            rel_err_linear=sk.get("linear_channels"))
    return WindowFit(alpha=alpha, A=A, A_plus_diag_alpha=A + np.diag(alpha), alpha_ci=ci_arr,
                     alpha_at_bound=at_bound, u=U_in, B=B_used, r2=r2,
                     r2_overall=1.0 - rss.sum() / ss.sum(), rel_err_persistence=sk.get("persistence"),
                     rel_err_var1=sk.get("var1"), rss=rss, rank=design.rank, estimator=estimator,
                     memory=mem, alpha_max=amax, n_samples=K, alpha_modes=modes, alpha_mode_deviance=dev,
                     alpha_mode_A=mode_A, alpha_ambiguous=ambiguous, lag2_weight=lag2_weight(alpha),
                     rel_err_persistence_channels=rel_ch, hf_score=hf, quality=quality, lam=lam_used,
                     coupling=coupling, penalty=cp.lam, penalty_rel=cp.lam / design.mean_square,
                     lasso_penalty=cp.lasso_lam,
                     rel_err_linear=sk.get("linear"), rel_err_uncoupled=sk.get("uncoupled"),
                     rel_err_linear_channels=sk.get("linear_channels"),
                     rel_err_uncoupled_channels=sk.get("uncoupled_channels"),
                     rel_err_var1_channels=sk.get("var1_channels"))


def _holdout_errors(x, estimator, coupling, amax, level, design, train, red_tr) -> dict:
    """One-step errors on ``x[K_tr:]`` of the model fitted on ``x[:K_tr]``, against the predictors without coupling.

    The model is :func:`fit_window` of the training part (the same estimator
    and coupling, its penalty validated inside the training part).  The
    predictors: persistence ``x̂[k] = x[k−1]``; linear extrapolation
    ``2x[k−1] − x[k−2]`` (the DTLFON with α = 2, A = 0: no parameters); the
    uncoupled model of the training part (its orders, diagonal ``A`` by least
    squares); and a ridge VAR(1) ``x̂[k] = Â x[k−1]`` (off-diagonal ridge,
    penalty by forward validation in the training part).  Returns the pooled
    and per-channel ratios ``‖e_model‖/‖e_predictor‖``.
    """
    K_tr = train.K
    try:
        lam_tr, alpha_unc, D_unc = _penalty(train, red_tr, x[:K_tr], estimator, coupling, amax, diff_from=design)
        cp = _couple(train, red_tr, x[:K_tr], estimator, coupling, amax, False, level, lam_tr, diff_from=design,
                     wavelet=(alpha_unc, D_unc) if estimator == "wavelet" else None)
    except EstimationError as exc:
        raise EstimationError(f"in the training part of the holdout split: {exc}", exc.channels) from None
    Xp = x[K_tr - 1 : -1]  # x[k−1]
    e_model = cp.D[:, K_tr - 1 :] - cp.A @ Xp.T  # Δ^α x[k], k = K_tr … K−1, every earlier sample
    A_unc = train.coupling(D_unc[:, : K_tr - 1], np.inf)
    e_unc = D_unc[:, K_tr - 1 :] - A_unc @ Xp.T
    e_pers = (x[K_tr:] - Xp).T
    e_lin = (x[K_tr:] - 2.0 * Xp + x[K_tr - 2 : -2]).T
    Yv = x[1:K_tr].T  # VAR(1) targets x[k], k = 1 … K_tr − 1
    A_var = train.coupling(Yv, _validated_ridge(train, Yv, _ridge_lams(train)[1:]))
    e_var = (x[K_tr:] - Xp @ A_var.T).T
    sq = {k: np.einsum("ik,ik->i", e, e) for k, e in
          (("model", e_model), ("persistence", e_pers), ("linear", e_lin), ("uncoupled", e_unc), ("var1", e_var))}
    out = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in ("persistence", "linear", "uncoupled", "var1"):
            pooled = np.sqrt(sq["model"].sum() / sq[k].sum())
            ch = np.sqrt(sq["model"] / sq[k])
            out[k] = float(pooled) if np.isfinite(pooled) else None
            out[k + "_channels"] = np.where(np.isfinite(ch), ch, np.nan)
    return out
