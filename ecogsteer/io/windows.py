"""Sliding windows over a recording, read one at a time.

A model is fitted per window (as in Reed et al. 2022/2023, whose HUP64
models the paper steers in Sec. IV-C): the window of ``K`` samples starting
at sample ``s`` is ``x[s], …, x[s+K-1]``, with either zero history before it (Reed et al.: the fractional differences of
Eq. (2) start at the window's first sample, ``history=0``) or the ``H``
preceding samples ``x[s-H], …, x[s-1]`` kept as memory (``history>0``).
The default is ``history="window"``: every window gets as many preceding
samples as it is long, wherever the recording has them (fewer at its start;
no zero padding).  Cutting windows from a continuous recording with zero
history truncates the Grünwald–Letnikov memory, and the profile intervals
then cover less than their level for large α (0.89 instead of 0.95 at
α ≥ 1.4, see ``docs/estimation.md``).

One plan, two paths.  :func:`plan_windows` computes everything a run needs
before any window is read: the window bounds, the history and filter margins
of every window, the stretch of the file those windows read (the *scan
range*), and the bad channels found on exactly that stretch, with the
onset-zone and extreme-amplitude channels kept and reported
(:meth:`~ecogsteer.preprocessing.preprocess.Preprocessing.triage`).  :func:`iter_windows`
(streaming) and :func:`ecogsteer.pipeline.batch.prepare_job` (chunked, cached, Dask)
both start from this plan, and :func:`iter_plan` reads the windows of a plan,
so the two paths cannot disagree about which samples a window uses or which
channels are dropped.

Windows stream: each is read, with its history and the filter margins, by one
``Recording.get_data(start, stop)`` call, never the whole file.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from .._validate import as_sfreq
from .recording import Recording, RecordingError
from ..preprocessing.preprocess import Preprocessing, as_samples_channels, detect_bad_channels_chunked, resample_ratio

__all__ = ["Window", "WindowPlan", "window_bounds", "plan_windows", "iter_plan", "iter_windows",
           "MIN_WINDOW_SAMPLES", "DEFAULT_HISTORY"]

#: Shortest window accepted, in samples.
MIN_WINDOW_SAMPLES = 4
#: Default memory before each window: as many preceding samples as the window is long.
DEFAULT_HISTORY = "window"


@dataclass(frozen=True, eq=False)
class Window:
    """One analysis window.

    Attributes
    ----------
    index : int
        Position in the sequence of windows (0, 1, …).
    start, stop : int
        Sample bounds ``[start, stop)`` in the recording's original sampling.
    t_start, t_stop : float
        The same bounds in seconds from the first sample.
    data : ndarray of float64, shape (K, n)
        The (preprocessed) window, time-first.
    history : ndarray of float64, shape (H, n), or None
        The (preprocessed) samples just before the window, None when
        ``history=0``.  Near the start of the recording ``H`` is shorter
        (only the samples that exist; no zero padding).
    channels : tuple of str
        Names of the ``n`` columns.
    sfreq : float
        Sampling rate of ``data`` (after any resampling).
    steps : tuple of dict
        The preprocessing applied, in order.
    """

    index: int
    start: int
    stop: int
    t_start: float
    t_stop: float
    data: np.ndarray
    history: np.ndarray | None = None
    channels: tuple = ()
    sfreq: float | None = None
    steps: tuple = ()

    def __post_init__(self):
        data = np.asarray(self.data, dtype=np.float64)
        if data.ndim != 2:
            raise ValueError(f"Window.data must be 2-D (samples, channels), got shape {data.shape}")
        object.__setattr__(self, "data", data)
        if self.history is not None:
            hist = np.asarray(self.history, dtype=np.float64)
            if hist.ndim != 2 or hist.shape[1] != data.shape[1]:
                raise ValueError(f"Window.history must have shape (H, {data.shape[1]}), got {hist.shape}")
            object.__setattr__(self, "history", hist)
        if self.channels and len(self.channels) != data.shape[1]:
            raise ValueError(f"Window has {len(self.channels)} channel names for {data.shape[1]} columns")
        if not 0 <= self.start < self.stop:
            raise ValueError(f"Window bounds [{self.start}, {self.stop}) are invalid")


def _samples(seconds, sfreq, name) -> int:
    v = float(seconds)
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive number of seconds, got {seconds!r}")
    return int(round(v * sfreq))


def window_bounds(n_samples: int, sfreq: float, window: float, step: float | None = None):
    """Sample bounds of the sliding windows.

    Windows of ``K = round(window · sfreq)`` samples start every
    ``S = round(step · sfreq)`` samples (``step < window`` overlaps them):
    ``starts = 0, S, 2S, …`` as long as ``start + K <= n_samples``.

    Parameters
    ----------
    n_samples : int
    sfreq : float
        Sampling rate (Hz).
    window : float
        Window length (s).
    step : float, optional
        Step between window starts (s); default ``window`` (no overlap).

    Returns
    -------
    starts, stops : ndarray of int
        ``stops = starts + K``.
    """
    fs = as_sfreq(sfreq)
    n = int(n_samples)
    k = _samples(window, fs, "window")
    s = k if step is None else _samples(step, fs, "step")
    if k < MIN_WINDOW_SAMPLES:
        raise ValueError(
            f"window={window!r} s is {k} samples at {fs:g} Hz; at least {MIN_WINDOW_SAMPLES} are needed"
        )
    if s < 1:
        raise ValueError(f"step={step!r} s is shorter than one sample at {fs:g} Hz")
    if k > n:
        raise ValueError(
            f"window={window!r} s ({k} samples) is longer than the recording "
            f"({n} samples, {n / fs:g} s)"
        )
    starts = np.arange(0, n - k + 1, s, dtype=np.int64)
    return starts, starts + k


class _ArraySource:
    """An in-memory (samples, channels) array with the reading interface of :class:`Recording`."""

    name = "array"

    def __init__(self, x, sfreq, channels=None):
        self._x = as_samples_channels(x, finite=False)
        if sfreq is None:
            raise ValueError("iter_windows on an array needs sfreq=")
        self.sfreq = as_sfreq(sfreq)
        n = self._x.shape[1]
        self.channels = tuple(f"ch{i + 1}" for i in range(n)) if channels is None else tuple(map(str, channels))
        if len(self.channels) != n:
            raise ValueError(f"{len(self.channels)} channel names given for an array of {n} channels")
        self.n_samples = self._x.shape[0]

    def get_data(self, start, stop):
        return self._x[start:stop].copy()

    def find_bad_channels(self, start, stop, *, chunk_seconds, **thresholds):
        step = max(int(round(chunk_seconds * self.sfreq)), 1)
        chunks = (self._x[a : min(a + step, stop)] for a in range(start, stop, step))
        return detect_bad_channels_chunked(chunks, self.channels, **thresholds)

    def exclude(self, bads):
        keep = [i for i, c in enumerate(self.channels) if c not in bads]
        if not keep:
            raise ValueError(f"no channels left after excluding bad channels {dict(bads)}")
        return _ArraySource(self._x[:, keep], self.sfreq, [self.channels[i] for i in keep])

    @property
    def bad_channels(self) -> dict:
        return {}


def _range(src, t_min, t_max) -> tuple[int, int]:
    dur = src.n_samples / src.sfreq
    lo = 0 if t_min is None else int(round(float(t_min) * src.sfreq))
    hi = src.n_samples if t_max is None else int(round(float(t_max) * src.sfreq))
    if not 0 <= lo < hi <= src.n_samples:
        raise ValueError(f"t_min={t_min!r}, t_max={t_max!r} s must satisfy 0 <= t_min < t_max <= {dur:g} s")
    return lo, hi


def _history_samples(history, window_samples: int, fs: float) -> int:
    if isinstance(history, str):
        if history != "window":
            raise ValueError(f"history must be seconds or 'window', got {history!r}")
        return int(window_samples)
    if history is None or isinstance(history, bool):
        raise ValueError(f"history must be seconds or 'window', got {history!r}")
    h = float(history)
    if not np.isfinite(h) or h < 0:
        raise ValueError(f"history must be >= 0 seconds, got {history!r}")
    return int(round(h * fs))


@dataclass(frozen=True, eq=False)
class WindowPlan:
    """Everything about a run's windows that is settled before the first one is read.

    Plain data (picklable); built by :func:`plan_windows`, read by
    :func:`iter_plan`.

    Attributes
    ----------
    starts, stops : ndarray of int, shape (W,)
        Window bounds in samples of the original sampling.
    n_hist : int
        Preceding samples requested as history (fewer at the recording's start).
    pad : int
        Filter margin on each side (:meth:`Preprocessing.context_samples`).
    ratio : (int, int)
        Resampling ratio ``up/down`` (``(1, 1)``: none).
    scan : (int, int)
        Sample range ``[lo, hi)`` read by the windows (histories and margins
        included): the stretch scanned for bad channels.
    found : dict
        Every channel the scan flagged, ``name -> reason``.
    bad_channels : dict
        The flagged channels this run drops (``name -> reason``).
    kept_channels : dict
        The flagged channels it keeps, with the reason (onset zone, extreme amplitude).
    channels : tuple of str
        The channels of the windows, in order.
    soz_channels : tuple of str
        Seizure-onset-zone labels among :attr:`channels`.
    sfreq : float
        Original sampling rate; :attr:`sfreq_out` after resampling.
    preprocessing : Preprocessing
        With bad-channel detection settled (the plan's bads are final).
    steps : tuple of dict
        The preprocessing as applied, the dropped and kept channels included.
    n_samples : int
        Length of the source (samples).
    """

    starts: np.ndarray
    stops: np.ndarray
    n_hist: int
    pad: int
    ratio: tuple
    scan: tuple
    found: dict
    bad_channels: dict
    kept_channels: dict
    channels: tuple
    soz_channels: tuple
    sfreq: float
    sfreq_out: float
    preprocessing: Preprocessing
    steps: tuple
    n_samples: int

    @property
    def n_windows(self) -> int:
        return int(self.starts.size)

    def segment(self, i: int) -> tuple[int, int, int]:
        """``(seg_lo, seg_hi, h)``: the samples read for window ``i`` and its history length."""
        return _segment(int(self.starts[i]), int(self.stops[i]), self.n_hist, self.pad, self.ratio[1],
                        self.n_samples)

    def describe(self) -> dict:
        """JSON-ready summary: grid, history, margins, scan range, channels."""
        return {"n_windows": self.n_windows, "window_samples": int(self.stops[0] - self.starts[0]),
                "step_samples": int(self.starts[1] - self.starts[0]) if self.n_windows > 1 else None,
                "history_samples": self.n_hist, "pad_samples": self.pad, "scan": list(self.scan),
                "bad_channels": dict(self.bad_channels), "kept_channels": dict(self.kept_channels),
                "channels": list(self.channels), "soz_channels": list(self.soz_channels)}


def _segment(a: int, b: int, n_hist: int, pad: int, down: int, n_samples: int) -> tuple[int, int, int]:
    h = min(n_hist, a)
    seg_lo, seg_hi = max(0, a - h - pad), min(n_samples, b + pad)
    seg_lo -= seg_lo % down  # lands on a sample of the resampled grid
    return seg_lo, seg_hi, h


def plan_windows(src, *, window: float, step: float | None = None, history=DEFAULT_HISTORY,
                 preprocessing: Preprocessing | None = None, t_min: float | None = None,
                 t_max: float | None = None, chunk_seconds: float = 60.0, scan_bad_channels: bool = True,
                 soz=None):
    """The one window plan of a run (see the module docstring), and the source without the dropped channels.

    Parameters
    ----------
    src : Recording or the array source of :func:`iter_windows`
    window, step : float
        Window length and step (s), :func:`window_bounds` on ``[t_min, t_max]``.
    history : float or "window"
        Seconds of preceding samples used as memory (default: as long as the
        window); they may reach before ``t_min``.
    preprocessing : Preprocessing, optional
    t_min, t_max : float, optional
    chunk_seconds : float
        Chunk length of the bad-channel scan.
    scan_bad_channels : bool
        False when the source has already been cleaned (nothing is scanned).
    soz : sequence of str, optional
        Seizure-onset-zone channels; default the recording's labels.

    Returns
    -------
    plan : WindowPlan
    src : the source without :attr:`WindowPlan.bad_channels`

    Raises
    ------
    ValueError
        Invalid window settings or range, no channel left (the caller adds the file name).
    """
    from dataclasses import replace as _replace

    prep = Preprocessing() if preprocessing is None else preprocessing
    if not isinstance(prep, Preprocessing):
        raise TypeError(f"preprocessing must be a Preprocessing, got {type(prep).__name__}")
    fs = src.sfreq
    lo, hi = _range(src, t_min, t_max)
    starts, stops = window_bounds(hi - lo, fs, window, step)
    starts, stops = starts + lo, stops + lo
    n_hist = _history_samples(history, int(stops[0] - starts[0]), fs)
    pad = prep.context_samples(fs)
    if 2 * pad + 1 > src.n_samples:
        warnings.warn(
            f"{src.name}: the filters ({2 * pad + 1} samples) are longer than the recording "
            f"({src.n_samples} samples); edge effects are likely",
            RuntimeWarning,
            stacklevel=3,
        )
    ratio = resample_ratio(fs, prep.resample_to) if prep.resample_to is not None else (1, 1)
    soz_all = tuple(getattr(src, "soz_channels", ()) if soz is None else soz)
    segs = [_segment(int(starts[i]), int(stops[i]), n_hist, pad, ratio[1], src.n_samples) for i in (0, -1)]
    scan = (min(g[0] for g in segs), max(g[1] for g in segs))  # every window reads inside this stretch
    found = (src.find_bad_channels(scan[0], scan[1], chunk_seconds=chunk_seconds, **prep.thresholds)
             if scan_bad_channels else {})
    bads, kept = prep.triage(found, soz_all)
    if bads:
        src = src.exclude(bads)
    for c in soz_all:
        if c in bads:
            warnings.warn(f"{src.name}: seizure-onset-zone channel {c} is dropped: {bads[c]}", RuntimeWarning,
                          stacklevel=3)
    # the windows must not rescan and drop channels window by window: bads are settled here
    settled = _replace(prep, detect_bads=False) if prep.detect_bads else prep
    plan = WindowPlan(starts=starts, stops=stops, n_hist=n_hist, pad=pad, ratio=tuple(ratio), scan=scan,
                      found=dict(found), bad_channels=dict(bads), kept_channels=dict(kept),
                      channels=tuple(src.channels), soz_channels=tuple(c for c in soz_all if c in src.channels),
                      sfreq=float(fs),
                      sfreq_out=float(prep.resample_to) if prep.resample_to is not None else float(fs),
                      preprocessing=settled, steps=tuple(prep.record(bads, kept)), n_samples=int(src.n_samples))
    return plan, src


def iter_windows(
    recording_or_array,
    sfreq: float | None = None,
    *,
    window: float,
    step: float | None = None,
    history=DEFAULT_HISTORY,
    preprocessing: Preprocessing | None = None,
    t_min: float | None = None,
    t_max: float | None = None,
    channels=None,
    chunk_seconds: float = 60.0,
    scan_bad_channels: bool = True,
) -> Iterator[Window]:
    """Sliding, preprocessed windows of a recording or an in-memory array, one at a time.

    Parameters
    ----------
    recording_or_array : Recording or array_like, shape (samples, channels)
    sfreq : float, optional
        Sampling rate of an array (checked against a Recording's if given).
    window, step : float
        Window length and step between starts, in seconds (:func:`window_bounds`).
    history : float or "window"
        Seconds of preceding samples to return as :attr:`Window.history`
        (default ``"window"``: as long as the window, wherever the recording
        has them; 0: none, as Reed et al.).
    preprocessing : Preprocessing, optional
        Default :class:`Preprocessing()` (bad-channel detection + demeaning).
        Bad channels are found once over the stretch the windows read
        (:func:`plan_windows`); filters run on the window with its history
        and a margin of :meth:`Preprocessing.context_samples` on each side;
        the mean removed is that of the window (also subtracted from its history).
    t_min, t_max : float, optional
        Only windows inside ``[t_min, t_max]`` seconds (history may reach
        before ``t_min``).
    channels : sequence of str, optional
        Names of an array's columns (default ``ch1, ch2, …``).
    chunk_seconds : float
        Chunk length of the bad-channel scan.
    scan_bad_channels : bool
        False when the caller has already excluded the bad channels over the
        analysed stretch; a non-finite sample met later is still an error.

    Returns
    -------
    iterator of Window
        Validation and the bad-channel scan happen when this is called; the
        windows are read lazily.

    Raises
    ------
    ValueError (RecordingError for a Recording)
        Window longer than the analysed stretch, non-positive window/step,
        no channel left, an sfreq that does not match; naming the file.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.random.default_rng(0).standard_normal((1000, 2)) * 1e-4   # volts
    >>> ws = list(iter_windows(x, 100.0, window=2.0))
    >>> len(ws), ws[0].history.shape, ws[1].history.shape   # history: as long as the window
    (5, (0, 2), (200, 2))
    """
    plan, src = _plan(recording_or_array, sfreq, channels, window=window, step=step, history=history,
                      preprocessing=preprocessing, t_min=t_min, t_max=t_max, chunk_seconds=chunk_seconds,
                      scan_bad_channels=scan_bad_channels)
    return iter_plan(src, plan)


def _plan(recording_or_array, sfreq, channels, **kwargs):
    """:func:`plan_windows` on a Recording or an array, errors naming the file."""
    is_rec = isinstance(recording_or_array, Recording)
    src = recording_or_array if is_rec else _ArraySource(recording_or_array, sfreq, channels)
    error = RecordingError if is_rec else ValueError
    prep = kwargs.get("preprocessing")
    if prep is not None and not isinstance(prep, Preprocessing):
        raise TypeError(f"preprocessing must be a Preprocessing, got {type(prep).__name__}")
    try:
        if is_rec and sfreq is not None and abs(float(sfreq) - src.sfreq) > 1e-9 * src.sfreq:
            raise ValueError(f"sfreq={sfreq!r} does not match the recording's {src.sfreq:g} Hz")
        return plan_windows(src, **kwargs)
    except RecordingError:
        raise
    except ValueError as exc:
        raise error(f"{src.name}: {exc}") from None


def iter_plan(src, plan: WindowPlan, i0: int = 0, i1: int | None = None) -> Iterator[Window]:
    """Windows ``i0 … i1−1`` of ``plan``, read from ``src`` (the source returned with the plan).

    ``Window.index`` is the window's index in the plan.
    """
    if tuple(src.channels) != tuple(plan.channels):
        raise ValueError(f"{src.name}: the source's channels {list(src.channels)[:8]} are not the plan's "
                         f"{list(plan.channels)[:8]}")
    i1 = plan.n_windows if i1 is None else int(i1)
    if not 0 <= int(i0) <= i1 <= plan.n_windows:
        raise ValueError(f"windows {i0} … {i1} are not in the plan (0 … {plan.n_windows})")
    return _generate(src, plan, int(i0), i1)


def _generate(src, plan: WindowPlan, i0: int, i1: int, reuse: bool = True) -> Iterator[Window]:
    """The windows ``i0 … i1−1``: each segment read, checked, preprocessed and cut.

    ``reuse``: the samples a segment shares with the one before (the
    history of a window is the previous window) are taken from that read,
    and only the new ones are read (the same values: reading is sample by
    sample); ``False`` reads every segment whole (the reference path).
    """
    up, down = plan.ratio
    fs = src.sfreq
    prep = plan.preprocessing
    prev = None  # (seg_lo, seg_hi, samples) of the last segment
    for i in range(i0, i1):
        a, b = int(plan.starts[i]), int(plan.stops[i])
        seg_lo, seg_hi, h = plan.segment(i)
        if reuse and prev is not None and prev[0] <= seg_lo < prev[1] < seg_hi:
            x = np.concatenate([prev[2][seg_lo - prev[0]:], src.get_data(prev[1], seg_hi)])
        else:
            x = src.get_data(seg_lo, seg_hi)
        prev = (seg_lo, seg_hi, x)
        if not np.all(np.isfinite(x)):  # inside the scanned stretch: only if the file changed since the plan
            bad = [src.channels[j] for j in np.flatnonzero(~np.isfinite(x).all(axis=0))]
            raise RecordingError(f"{src.name}: non-finite samples in channels {bad} of window {i} (samples "
                                 f"{seg_lo}–{seg_hi}, inside the stretch scanned for bad channels "
                                 f"{plan.scan[0]}–{plan.scan[1]}: did the file change?)")
        with warnings.catch_warnings():
            # segments cut at the recording's edges may be shorter than the filter; the margins
            # still make the window equal to the filtered continuous signal (checked in iter_windows)
            warnings.filterwarnings("ignore", message="filter_length .* is longer than the signal")
            y, fs_out, _ = prep.transform(x, fs)
        k_out, h_out = (b - a) * up // down, h * up // down
        w0 = min(int(round((a - seg_lo) * up / down)), y.shape[0] - k_out)
        data = y[w0 : w0 + k_out]
        hist = y[w0 - h_out : w0] if plan.n_hist > 0 else None
        if prep.demean:
            mu = data.mean(axis=0)
            data = data - mu
            hist = hist - mu if hist is not None else None
        yield Window(
            index=i, start=a, stop=b, t_start=a / fs, t_stop=b / fs,
            data=np.ascontiguousarray(data), history=None if hist is None else np.ascontiguousarray(hist),
            channels=tuple(src.channels), sfreq=float(fs_out), steps=plan.steps,
        )
