"""Pick the pre-ictal and ictal models among per-window estimates (issue 3, item 5; issue 10, item 6).

The paper (Sec. IV-C) steers the HUP64 model fitted 12 s before the seizure
onset, ``N(α, A, B)``, to the one fitted 48 s after it, ``N(α_d, A_d, B)``
(Reed et al. 2023, 1-s windows).  A single 1-s window, however, can sit on
either branch of a two-valued likelihood, or on an artefact.  The default here
is therefore a *range* of windows: the pre-ictal model summarises the windows
lying entirely inside ``onset − 60 … onset − 10 s`` (:data:`PRE_ICTAL_RANGE`)
and the ictal model those inside ``onset + 10 … onset + 50 s``
(:data:`ICTAL_RANGE`); both default ranges are clipped to the windows that
exist (and the ictal one to the seizure offset when it is known).

A range model is a robust summary over the range's *unflagged* windows,
channel by channel (a channel-window is unflagged when its quality bitmask is
0, see :data:`ecogsteer.estimation.window.QUALITY_FLAGS`):

- ``α_i`` is the median of channel ``i``'s clean orders;
- the identifiable lag-1 matrix ``M = A + diag α`` is the median of its rows
  ``M[i, :]`` over the same windows, and ``A = M − diag α``;
- the lag-2 weight ``α(1 − α)/2`` the median likewise;
- the spread is the interquartile range of each.

A channel with no clean window in the range falls back to all its windows,
and the model says so (``flagged``, ``warnings``).  A *time point* ``t``
selects one window instead: among the windows that contain ``onset + t``,
the one whose centre is closest (the earlier on a tie); a model from a flagged
or ambiguous window carries the flag and a warning.  The model names itself
(:attr:`SelectedModel.description`, e.g. "median of 50 windows, −60 … −10 s").

:func:`export_problem` writes the steering problem (pre-ictal network →
ictal target) that ``ecogsteer steer`` reads, warning when a model is flagged.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..core.model import DTLFON
from ..core.problem import QPConstraints, SteeringProblem, write_problem
from ..errors import SelectionError
from ..units import STEERING_UNITS, from_volts

__all__ = ["SelectionError", "SelectedModel", "select_model", "select_models", "export_problem",
           "PRE_ICTAL_OFFSET", "ICTAL_OFFSET", "PRE_ICTAL_RANGE", "ICTAL_RANGE", "DEFAULT_HORIZON", "EDGE_SUPPORT",
           "EDGE_SUPPORT_RULE"]

log = logging.getLogger("ecogsteer.estimation.selection")

#: The paper's time points, in seconds relative to the seizure onset.
PRE_ICTAL_OFFSET = -12.0
ICTAL_OFFSET = 48.0
#: Default ranges (s relative to the onset): robust models from ~50 windows of 1 s each.
PRE_ICTAL_RANGE = (-60.0, -10.0)
ICTAL_RANGE = (10.0, 50.0)
#: Steps of the HUP64 example (Sec. IV-C, Fig. "test1": k = 0 … 100).
DEFAULT_HORIZON = 100
#: A coupling of a model summarised over windows is *supported* when at least this fraction of the windows
#: estimate it non-zero with the model's sign (selection stability, Meinshausen & Bühlmann 2010: 0.6–0.9).
EDGE_SUPPORT = 0.9
#: :data:`EDGE_SUPPORT` in words.
EDGE_SUPPORT_RULE = (f"a coupling is supported when at least {EDGE_SUPPORT:.0%} of the model's windows estimate it "
                     "non-zero with the model's sign")


@dataclass(frozen=True)
class SelectedModel:
    """A model picked (or summarised) from per-window estimates.

    Attributes
    ----------
    label : str
    alpha : (n,)
    A : (n, n)
    windows : tuple of int
        Indices of the windows in the point or range.
    t_start, t_stop : float
        Span of those windows (s from the start of the recording).
    relative : float or (float, float)
        The time point or range used, relative to the onset (a default range clipped to the data).
    how : str
        ``"window"`` (one window), ``"median"`` or ``"mean"``.
    x_end : (n,) or None
        Last sample of the last window used, if the estimates carry it.
    channels : tuple of str
    A_plus_diag_alpha : (n, n) or None
        The identifiable lag-1 matrix of the model.
    lag2_weight : (n,) or None
        ``α(1 − α)/2`` summarised like ``α``.
    alpha_spread : (n,) or None
        Interquartile range of α over the windows used (0 for one window).
    A_plus_diag_alpha_spread : (n, n) or None
        Interquartile range of each entry of ``A + diag α``.
    n_used : (n,) int or None
        Windows used per channel (the unflagged ones, or all as a fallback).
    flagged : bool
        The model rests on flagged channel-windows (a flagged single window,
        or a channel of a range without a clean window).
    ambiguous : bool
        The model rests on a channel-window where α is two-valued.
    warnings : tuple of str
        Plain-language warnings, one per problem.
    description : str
        How the model was made, e.g. "median of 48 of 50 windows (2 flagged), −60 … −10 s".
    edge_support : (n, n) or None
        Selection stability of every coupling across the windows used (a range
        of windows only): the fraction of the windows of row ``i`` whose
        ``A[i, j]`` is non-zero with the sign of the model's (NaN on the
        diagonal).  :attr:`supported_edges` are those at or above
        :data:`EDGE_SUPPORT`.
    """

    label: str
    alpha: np.ndarray
    A: np.ndarray
    windows: tuple
    t_start: float
    t_stop: float
    relative: object
    how: str
    x_end: np.ndarray | None = None
    channels: tuple = field(default=())
    A_plus_diag_alpha: np.ndarray | None = None
    lag2_weight: np.ndarray | None = None
    alpha_spread: np.ndarray | None = None
    A_plus_diag_alpha_spread: np.ndarray | None = None
    n_used: np.ndarray | None = None
    flagged: bool = False
    ambiguous: bool = False
    warnings: tuple = ()
    description: str = ""
    edge_support: np.ndarray | None = None

    def __post_init__(self):
        alpha = np.array(self.alpha, dtype=float)
        n = alpha.size
        A = np.array(self.A, dtype=float)
        if alpha.ndim != 1 or A.shape != (n, n):
            raise ValueError(f"SelectedModel: alpha (n,) and A (n, n) expected, got {alpha.shape}, {A.shape}")
        for key, val in (("alpha", alpha), ("A", A)):
            val.setflags(write=False)
            object.__setattr__(self, key, val)
        if self.A_plus_diag_alpha is None:
            object.__setattr__(self, "A_plus_diag_alpha", A + np.diag(alpha))
        if self.lag2_weight is None:
            object.__setattr__(self, "lag2_weight", 0.5 * alpha * (1.0 - alpha))
        for key, shape in (("x_end", (n,)), ("A_plus_diag_alpha", (n, n)), ("lag2_weight", (n,)),
                           ("alpha_spread", (n,)), ("A_plus_diag_alpha_spread", (n, n)), ("n_used", (n,)),
                           ("edge_support", (n, n))):
            val = getattr(self, key)
            if val is None:
                continue
            arr = np.array(val, dtype=int if key == "n_used" else float)
            if arr.shape != shape:
                raise ValueError(f"SelectedModel.{key} must have shape {shape}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, key, arr)
        object.__setattr__(self, "windows", tuple(int(w) for w in self.windows))
        object.__setattr__(self, "warnings", tuple(str(w) for w in self.warnings))
        object.__setattr__(self, "flagged", bool(self.flagged))
        object.__setattr__(self, "ambiguous", bool(self.ambiguous))

    def to_model(self, B=None) -> DTLFON:
        """The selected network ``N(α, A, B)`` (``B`` the identity by default)."""
        return DTLFON(self.alpha, self.A, B)

    @property
    def supported_edges(self) -> np.ndarray | None:
        """``(n, n)`` bool: couplings whose :attr:`edge_support` is at least :data:`EDGE_SUPPORT` (None for one window)."""
        if self.edge_support is None:
            return None
        with np.errstate(invalid="ignore"):
            return (self.edge_support >= EDGE_SUPPORT) & ~np.eye(self.alpha.size, dtype=bool) & (self.A != 0)

    @property
    def n_supported_edges(self) -> int | None:
        """How many couplings are supported (None for one window)."""
        m = self.supported_edges
        return None if m is None else int(np.count_nonzero(m))

    def __repr__(self) -> str:
        return (f"SelectedModel(label={self.label!r}, n={self.alpha.size}, how={self.how!r}, "
                f"windows={len(self.windows)}, flagged={self.flagged}, ambiguous={self.ambiguous}, "
                f"description={self.description!r})")

    def as_dict(self) -> dict:
        rel = list(self.relative) if isinstance(self.relative, tuple) else self.relative
        out = {"label": self.label, "how": self.how, "relative_to_onset": rel, "description": self.description,
               "windows": list(self.windows), "t_start": self.t_start, "t_stop": self.t_stop,
               "alpha": self.alpha.tolist(), "A": self.A.tolist(),
               "A_plus_diag_alpha": self.A_plus_diag_alpha.tolist(), "lag2_weight": self.lag2_weight.tolist(),
               "flagged": self.flagged, "ambiguous": self.ambiguous, "warnings": list(self.warnings)}
        for key in ("alpha_spread", "A_plus_diag_alpha_spread", "n_used"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key).tolist()
        if self.edge_support is not None:
            out["edge_support"] = np.where(np.isfinite(self.edge_support), self.edge_support, 0.0).tolist()
            out["supported_edges"] = self.n_supported_edges
            out["edge_support_threshold"] = EDGE_SUPPORT
        return out


def _arrays(t_start, t_stop, alpha, A, x_end=None):
    t0 = np.asarray(t_start, dtype=float)
    t1 = np.asarray(t_stop, dtype=float)
    al = np.asarray(alpha, dtype=float)
    AA = np.asarray(A, dtype=float)
    W = t0.size
    if t0.ndim != 1 or t1.shape != (W,) or W == 0:
        raise SelectionError(f"t_start and t_stop must be non-empty (W,) arrays, got {t0.shape}, {t1.shape}")
    if al.ndim != 2 or al.shape[0] != W:
        raise SelectionError(f"alpha must have shape (W={W}, n), got {al.shape}")
    n = al.shape[1]
    if AA.shape != (W, n, n):
        raise SelectionError(f"A must have shape ({W}, {n}, {n}), got {AA.shape}")
    if not (np.all(np.isfinite(t0)) and np.all(np.isfinite(t1)) and np.all(t1 > t0)):
        raise SelectionError("window bounds must be finite with t_stop > t_start")
    xe = None
    if x_end is not None:
        xe = np.asarray(x_end, dtype=float)
        if xe.shape != (W, n):
            raise SelectionError(f"x_end must have shape ({W}, {n}), got {xe.shape}")
    return t0, t1, al, AA, xe


def _fmt(t) -> str:
    return f"{t:g} s"


def _rel(v: float) -> str:
    return "0" if v == 0 else f"{v:+g}".replace("-", "−")


def _windows(k: int) -> str:
    return f"{k} window" + ("" if k == 1 else "s")


def _optional(value, shape, name, dtype=float):
    if value is None:
        return None
    arr = np.asarray(value, dtype=dtype)
    if arr.shape != shape:
        raise SelectionError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


def _names_of_flags(bits: int) -> list[str]:
    from .window import flag_names
    return flag_names(bits)


def _iqr(x, axis=0):
    q75, q25 = np.percentile(x, [75, 25], axis=axis)
    return q75 - q25


def select_model(t_start, t_stop, alpha, A, *, onset: float, at, how: str = "median",
                 x_end=None, label: str = "model", channels=(), quality=None, alpha_ambiguous=None,
                 offset: float | None = None, clip: bool = False) -> SelectedModel:
    """One model from per-window estimates, at a time point or over a range around the onset.

    Parameters
    ----------
    t_start, t_stop : array_like, shape (W,)
        Window bounds (s from the start of the recording).
    alpha : array_like, shape (W, n)
    A : array_like, shape (W, n, n)
    onset : float
        Seizure onset (s from the start of the recording).
    at : float or (float, float)
        Time point ``t`` relative to the onset (the window containing
        ``onset + t`` whose centre is closest), or a range ``(lo, hi)``
        (every window inside ``[onset + lo, onset + hi]``, summarised over
        the unflagged ones, see the module docstring).
    how : {"median", "mean"}
        Summary over a range (elementwise, per channel).
    x_end : array_like, shape (W, n), optional
        Last sample of every window; the selected model keeps the one of its
        last window.
    label : str
    channels : sequence of str
    quality : array_like, shape (W, n), optional
        Quality bitmask per channel-window (0 = clean); without it every window counts as clean.
    alpha_ambiguous : array_like, shape (W, n), optional
        Two-valued α per channel-window.
    offset : float, optional
        Seizure offset; with ``clip`` a range is cut at it when it starts after the onset.
    clip : bool
        Clip the range to the windows that exist (used for the default ranges)
        instead of raising when it is not covered.

    Returns
    -------
    SelectedModel

    Raises
    ------
    SelectionError
        The time point or range is outside the windows, or no window
        contains it / lies inside it (the message gives the coverage).

    Examples
    --------
    >>> import numpy as np
    >>> t0 = np.arange(100.0)
    >>> alpha = np.full((100, 1), 1.4); alpha[60, 0] = 0.03          # one window on the other branch
    >>> A = np.full((100, 1, 1), -0.2); A[60] = 1.17
    >>> q = np.zeros((100, 1), np.uint8); q[60] = 1                   # ... flagged ambiguous
    >>> m = select_model(t0, t0 + 1, alpha, A, onset=80.0, at=(-60, -10), quality=q)
    >>> m.description, m.alpha.tolist(), m.flagged
    ('median of 49 of 50 windows (1 flagged), −60 … −10 s', [1.4], False)
    """
    t0, t1, al, AA, xe = _arrays(t_start, t_stop, alpha, A, x_end)
    W, n = al.shape
    q = _optional(quality, (W, n), "quality", np.uint8)
    amb = _optional(alpha_ambiguous, (W, n), "alpha_ambiguous", bool)
    q = np.zeros((W, n), np.uint8) if q is None else q
    amb = np.zeros((W, n), bool) if amb is None else amb
    names = tuple(channels) if len(channels) == n else tuple(f"ch{i + 1}" for i in range(n))
    onset = float(onset)
    if not np.isfinite(onset):
        raise SelectionError(f"onset must be a finite number of seconds, got {onset!r}")
    cover = f"the windows cover {_fmt(t0.min())} – {_fmt(t1.max())} of the recording"
    eye = np.eye(n, dtype=bool)
    M_all = AA + al[:, :, None] * eye
    warn: list[str] = []
    if np.ndim(at) == 0:
        t = onset + float(at)
        if not t0.min() <= t < t1.max():
            raise SelectionError(f"{label}: onset {at:+g} s = {_fmt(t)} is outside the recording; {cover}")
        inside = np.flatnonzero((t0 <= t) & (t < t1))
        if inside.size == 0:
            near = int(np.argmin(np.abs(0.5 * (t0 + t1) - t)))
            raise SelectionError(
                f"{label}: no window contains onset {at:+g} s = {_fmt(t)} (the nearest is window {near}, "
                f"{_fmt(t0[near])} – {_fmt(t1[near])}); use a range instead")
        centre = 0.5 * (t0[inside] + t1[inside])
        w = int(inside[np.argmin(np.abs(centre - t))])  # argmin takes the earlier on a tie
        idx = np.array([w])
        alpha_sel, A_sel, how_used, rel = al[w], AA[w], "window", float(at)
        M_sel, spread_a, spread_M, n_used = M_all[w], np.zeros(n), np.zeros((n, n)), np.ones(n, int)
        flagged, ambiguous = bool(q[w].any()), bool(amb[w].any())
        for i in np.flatnonzero(q[w]):
            warn.append(f"{label} model: channel {names[i]} of its window ({_fmt(t0[w])} – {_fmt(t1[w])}) "
                        f"is flagged ({', '.join(_names_of_flags(q[w, i]))})")
        description = f"window at {_rel(float(at))} s ({_fmt(t0[w])} – {_fmt(t1[w])})"
    else:
        lo, hi = (float(v) for v in at)
        if not lo < hi:
            raise SelectionError(f"{label}: range ({lo:g}, {hi:g}) s must have lo < hi")
        if how not in ("median", "mean"):
            raise SelectionError(f'how must be "median" or "mean", got {how!r}')
        if clip:
            first, last = t0.min() - onset, t1.max() - onset
            ictal_side = lo >= 0
            end = float(offset) - onset if offset is not None and np.isfinite(offset) and ictal_side else np.inf
            c_lo, c_hi = max(lo, first), min(hi, last, end)
            inside = (t0 >= onset + c_lo - 1e-9) & (t1 <= onset + c_hi + 1e-9)
            if not (c_lo < c_hi and inside.any()):  # a short recording: all windows on that side of the onset
                c_lo, c_hi = (0.0, min(last, end)) if ictal_side else (first, 0.0)
                if c_lo < c_hi:
                    warn.append(f"{label} model: the default range {_rel(lo)} … {_rel(hi)} s lies outside the "
                                f"windows ({cover}); it uses the windows {_rel(c_lo)} … {_rel(c_hi)} s instead")
            lo, hi = c_lo, c_hi
            if not lo < hi:
                raise SelectionError(f"{label}: the default range {at[0]:+g} … {at[1]:+g} s from the onset "
                                     f"lies outside the windows; {cover} (give the model a time point or range)")
        a, b = onset + lo, onset + hi
        if a < t0.min() - 1e-9 or b > t1.max() + 1e-9:
            raise SelectionError(
                f"{label}: onset {lo:+g} … {hi:+g} s = {_fmt(a)} – {_fmt(b)} is not covered by the "
                f"recording; {cover}")
        idx = np.flatnonzero((t0 >= a - 1e-9) & (t1 <= b + 1e-9))
        if idx.size == 0:
            raise SelectionError(
                f"{label}: no window lies entirely inside {_fmt(a)} – {_fmt(b)} (windows are "
                f"{_fmt(float(np.median(t1 - t0)))} long)")
        agg = np.median if how == "median" else np.mean
        alpha_sel, M_sel = np.empty(n), np.empty((n, n))
        spread_a, spread_M, n_used = np.empty(n), np.empty((n, n)), np.empty(n, int)
        support = np.full((n, n), np.nan)
        flagged = ambiguous = False
        for i in range(n):
            clean = idx[q[idx, i] == 0]
            use = clean if clean.size else idx
            if not clean.size:
                flagged = True
                ambiguous |= bool(amb[idx, i].any())
                counts = {}
                for v in q[idx, i]:
                    for f in _names_of_flags(v):
                        counts[f] = counts.get(f, 0) + 1
                warn.append(f"{label} model: all {idx.size} windows of channel {names[i]} are flagged ("
                            + ", ".join(f"{k} {v}" for k, v in counts.items())
                            + "); its summary uses them all")
            alpha_sel[i] = agg(al[use, i])
            M_sel[i] = agg(M_all[use, i, :], axis=0)
            spread_a[i] = _iqr(al[use, i])
            spread_M[i] = _iqr(M_all[use, i, :], axis=0)
            n_used[i] = use.size
            sign = np.sign(M_sel[i] - (np.arange(n) == i) * alpha_sel[i])  # the model's A[i, :]
            support[i] = np.mean(np.sign(AA[use, i, :]) == sign[None, :], axis=0) * (sign != 0)
            support[i, i] = np.nan
        A_sel, how_used, rel = M_sel - np.diag(alpha_sel), how, (lo, hi)
        n_flag = int(np.count_nonzero(q[idx].any(axis=1)))
        used_txt = (f"{how} of {_windows(idx.size)}" if n_flag == 0 else
                    f"{how} of {_windows(idx.size)}, all flagged" if np.all(q[idx] != 0) else
                    f"{how} of {int(n_used.min())} of {_windows(idx.size)} ({n_flag} flagged)"
                    if np.all(n_used == n_used.min()) else
                    f"{how} of {int(n_used.min())}–{int(n_used.max())} of {_windows(idx.size)} per channel "
                    f"({n_flag} flagged)")
        description = f"{used_txt}, {_rel(lo)} … {_rel(hi)} s"
    if not (np.all(np.isfinite(alpha_sel)) and np.all(np.isfinite(A_sel))):
        raise SelectionError(f"{label}: the selected estimates are not finite (windows {idx.tolist()})")
    if ambiguous:
        warn.append(f"{label} model: α is two-valued (ambiguous) in a window it rests on; its stability "
                    "verdict and any steering problem built on it inherit that ambiguity")
    return SelectedModel(label=label, alpha=alpha_sel, A=A_sel, windows=tuple(idx.tolist()),
                         t_start=float(t0[idx].min()), t_stop=float(t1[idx].max()), relative=rel,
                         how=how_used, x_end=None if xe is None else xe[idx[-1]], channels=tuple(channels),
                         A_plus_diag_alpha=M_sel, lag2_weight=0.5 * alpha_sel * (1 - alpha_sel)
                         if how_used == "window" else _lag2(al, idx, q, agg, n),
                         alpha_spread=spread_a, A_plus_diag_alpha_spread=spread_M, n_used=n_used,
                         flagged=flagged, ambiguous=ambiguous, warnings=tuple(warn), description=description,
                         edge_support=None if how_used == "window" else support)


def _lag2(al, idx, q, agg, n):
    out = np.empty(n)
    for i in range(n):
        clean = idx[q[idx, i] == 0]
        use = clean if clean.size else idx
        out[i] = agg(0.5 * al[use, i] * (1 - al[use, i]))
    return out


def select_models(estimates, onset: float | None = None, *, pre=None, ictal=None,
                  how: str = "median") -> tuple[SelectedModel, SelectedModel]:
    """The pre-ictal and ictal models of a set of per-window estimates.

    Parameters
    ----------
    estimates : object or mapping
        Anything with ``t_start``, ``t_stop``, ``alpha``, ``A`` (and optionally
        ``x_end``, ``channels``, ``onset``, ``offset``, ``quality``,
        ``alpha_ambiguous``) as attributes or keys: an
        :class:`ecogsteer.pipeline.estimate.EstimationResult` or a loaded
        ``estimates.npz``.
    onset : float, optional
        Seizure onset (s); default the estimates' own ``onset``.
    pre, ictal : float or (float, float), optional
        Time points or ranges relative to the onset.  Default the ranges
        :data:`PRE_ICTAL_RANGE` and :data:`ICTAL_RANGE`, clipped to the
        windows (and the ictal one to the offset); the paper's single windows
        are ``pre=-12, ictal=48``.
    how : {"median", "mean"}

    Returns
    -------
    (pre_ictal, ictal) : SelectedModel

    Examples
    --------
    >>> t = np.arange(200.0)
    >>> alpha = np.where(t[:, None] < 100, 0.6, 0.2) * np.ones((200, 2))
    >>> est = {"t_start": t, "t_stop": t + 1, "alpha": alpha, "A": np.full((200, 2, 2), -0.1), "onset": 100.0}
    >>> pre, ictal = select_models(est)
    >>> pre.alpha.tolist(), ictal.alpha.tolist()
    ([0.6, 0.6], [0.2, 0.2])
    >>> pre.description
    'median of 50 windows, −60 … −10 s'
    """
    def get(key, default=None):
        if isinstance(estimates, dict) or hasattr(estimates, "files"):
            return estimates[key] if key in estimates else default
        return getattr(estimates, key, default)

    if onset is None:
        onset = get("onset")
        if onset is None or np.size(onset) != 1 or not np.isfinite(float(np.asarray(onset))):
            raise SelectionError("no seizure onset: the estimates carry none, so pass onset= (seconds)")
    chans = get("channels", ())
    off = get("offset")
    off = None if off is None or np.size(off) != 1 else float(np.asarray(off))
    arrays = dict(t_start=get("t_start"), t_stop=get("t_stop"), alpha=get("alpha"), A=get("A"),
                  x_end=get("x_end"), onset=float(np.asarray(onset)), how=how,
                  channels=tuple(str(c) for c in chans), quality=get("quality"),
                  alpha_ambiguous=get("alpha_ambiguous"), offset=off)
    for key in ("t_start", "t_stop", "alpha", "A"):
        if arrays[key] is None:
            raise SelectionError(f"the estimates have no {key!r}")
    return (select_model(**arrays, at=PRE_ICTAL_RANGE if pre is None else pre, clip=pre is None,
                         label="pre-ictal"),
            select_model(**arrays, at=ICTAL_RANGE if ictal is None else ictal, clip=ictal is None, label="ictal"))


def export_problem(path, pre: SelectedModel, ictal: SelectedModel, *, x0=None, xd=None,
                   horizon: int = DEFAULT_HORIZON, B=None, memory="full", method: str = "min-energy",
                   name: str = "pre_to_ictal", constraints: QPConstraints | None = None,
                   units: str = STEERING_UNITS):
    """Write the steering problem ``N(α, A, B)`` (pre-ictal) → ``N(α_d, A_d, B)`` (ictal).

    This is the direction of the paper's HUP64 example (Sec. IV-C); swap the
    two models to steer the seizure back to the pre-ictal state.

    Parameters
    ----------
    path : str or Path
        ``.toml`` or ``.json`` (written atomically by :func:`ecogsteer.core.problem.write_problem`); above
        16 channels its arrays go to the ``.npz`` of the same name beside it, which the file names.
    pre, ictal : SelectedModel
    x0 : array_like, shape (n,), optional
        Initial state in volts, like the estimates; default the last sample
        of the pre-ictal window(s) (``pre.x_end``), the state in which
        steering would start.
    xd : array_like, shape (n,), optional
        Desired final state in volts; default zeros, the equilibrium of the
        unforced zero-mean model (the estimates have no intercept).
    units : str
        Unit the problem is stated in (its ``units`` key): ``x0`` and ``xd``
        are converted from volts by :func:`ecogsteer.units.from_volts`.
        Default :data:`ecogsteer.units.STEERING_UNITS` (µV), the unit the
        command line and the pipelines use too.
    horizon : int
        Number of inputs ``T``; default 100, as in the HUP64 example.
    B : array_like, shape (n, p), optional
        Input matrix; identity (every channel actuated, as in the example).
    memory, method, name, constraints
        See :class:`ecogsteer.core.problem.SteeringProblem`.

    Returns
    -------
    Path

    Examples
    --------
    >>> import os, tempfile
    >>> from ecogsteer.core.problem import load_problem
    >>> t = np.arange(200.0)
    >>> est = {"t_start": t, "t_stop": t + 1, "alpha": np.full((200, 2), 0.5), "A": np.full((200, 2, 2), -0.1),
    ...        "x_end": np.full((200, 2), 2e-6), "onset": 100.0}
    >>> pre, ictal = select_models(est)
    >>> prob = load_problem(export_problem(os.path.join(tempfile.mkdtemp(), "p.toml"), pre, ictal))
    >>> prob.units, prob.x0.round(9).tolist()   # x_end is in volts, the problem in µV
    ('uV', [2.0, 2.0])
    """
    n = pre.alpha.size
    for m in (pre, ictal):
        for w in m.warnings:
            log.warning("%s", w)
            warnings.warn(f"steering problem {name}: {w}", RuntimeWarning, stacklevel=2)
    if ictal.alpha.size != n:
        raise SelectionError(f"the pre-ictal model has {n} channels, the ictal one {ictal.alpha.size}")
    if pre.channels and ictal.channels and tuple(pre.channels) != tuple(ictal.channels):
        raise SelectionError("the pre-ictal and ictal models use different channels")
    if x0 is None:
        if pre.x_end is None:
            raise SelectionError("x0 is needed: the pre-ictal model carries no last sample (x_end)")
        x0 = pre.x_end
    xd = np.zeros(n) if xd is None else xd
    problem = SteeringProblem(network=DTLFON(pre.alpha, pre.A, B), alpha_d=ictal.alpha, A_d=ictal.A,
                              x0=from_volts(x0, units), xd=from_volts(xd, units), horizon=horizon,
                              memory=memory, method=method,
                              constraints=QPConstraints() if constraints is None else constraints, name=name,
                              units=units)
    return write_problem(path, problem)
