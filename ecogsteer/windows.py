"""Sliding windows over a recording, read one at a time.

A model is fitted per window (as in Reed et al. 2022/2023, whose HUP64
models the paper steers in Sec. IV-C): the window of ``K`` samples starting
at sample ``s`` is ``x[s], …, x[s+K-1]``, with either zero history before it (Reed et al.: the fractional differences of
Eq. (2) start at the window's first sample, ``history=0``) or the ``H``
preceding samples ``x[s-H], …, x[s-1]`` kept as memory (``history>0``).

:func:`iter_windows` streams: it reads each window, plus its history and the
filter margins, with one ``Recording.get_data(start, stop)`` call, never the
whole file.  Before the first window it checks the analysed stretch for bad
channels once, chunk by chunk, so that every window has the same channels.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from .io import Recording, RecordingError
from .preprocess import Preprocessing, as_samples_channels, detect_bad_channels_chunked, resample_ratio

__all__ = ["Window", "window_bounds", "iter_windows", "MIN_WINDOW_SAMPLES"]

#: Shortest window accepted, in samples.
MIN_WINDOW_SAMPLES = 4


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
    fs = float(sfreq)
    if not np.isfinite(fs) or fs <= 0:
        raise ValueError(f"sfreq must be positive, got {sfreq!r}")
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
        self.sfreq = float(sfreq)
        if not np.isfinite(self.sfreq) or self.sfreq <= 0:
            raise ValueError(f"sfreq must be positive, got {sfreq!r}")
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


def _range(src, t_min, t_max) -> tuple[int, int]:
    dur = src.n_samples / src.sfreq
    lo = 0 if t_min is None else int(round(float(t_min) * src.sfreq))
    hi = src.n_samples if t_max is None else int(round(float(t_max) * src.sfreq))
    if not 0 <= lo < hi <= src.n_samples:
        raise ValueError(f"t_min={t_min!r}, t_max={t_max!r} s must satisfy 0 <= t_min < t_max <= {dur:g} s")
    return lo, hi


def iter_windows(
    recording_or_array,
    sfreq: float | None = None,
    *,
    window: float,
    step: float | None = None,
    history=0,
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
        (``"window"``: as long as the window; 0: none, as Reed et al.).
    preprocessing : Preprocessing, optional
        Default :class:`Preprocessing()` (bad-channel detection + demeaning).
        Bad channels are found once over the analysed stretch; filters run on
        the window with its history and a margin of
        :meth:`Preprocessing.context_samples` on each side; the mean removed is
        that of the window (also subtracted from its history).
    t_min, t_max : float, optional
        Only windows inside ``[t_min, t_max]`` seconds (history may reach
        before ``t_min``).
    channels : sequence of str, optional
        Names of an array's columns (default ``ch1, ch2, …``).
    chunk_seconds : float
        Chunk length of the bad-channel scan.
    scan_bad_channels : bool
        False when the caller has already excluded the bad channels over the
        analysed stretch (as :func:`ecogsteer.batch.prepare_job` does once for
        all chunks); a non-finite sample met later is still an error.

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
    """
    is_rec = isinstance(recording_or_array, Recording)
    src = recording_or_array if is_rec else _ArraySource(recording_or_array, sfreq, channels)
    error = RecordingError if is_rec else ValueError
    prep = Preprocessing() if preprocessing is None else preprocessing
    if not isinstance(prep, Preprocessing):
        raise TypeError(f"preprocessing must be a Preprocessing, got {type(prep).__name__}")
    try:
        if is_rec and sfreq is not None and abs(float(sfreq) - src.sfreq) > 1e-9 * src.sfreq:
            raise ValueError(f"sfreq={sfreq!r} does not match the recording's {src.sfreq:g} Hz")
        fs = src.sfreq
        lo, hi = _range(src, t_min, t_max)
        starts, stops = window_bounds(hi - lo, fs, window, step)
        starts, stops = starts + lo, stops + lo
        if isinstance(history, str):
            if history != "window":
                raise ValueError(f"history must be seconds or 'window', got {history!r}")
            n_hist = int(stops[0] - starts[0])
        else:
            h = float(history)
            if not np.isfinite(h) or h < 0:
                raise ValueError(f"history must be >= 0 seconds, got {history!r}")
            n_hist = int(round(h * fs))
        pad = prep.context_samples(fs)
        if 2 * pad + 1 > src.n_samples:
            warnings.warn(
                f"{src.name}: the filters ({2 * pad + 1} samples) are longer than the recording "
                f"({src.n_samples} samples); edge effects are likely",
                RuntimeWarning,
                stacklevel=2,
            )
        ratio = resample_ratio(fs, prep.resample_to) if prep.resample_to is not None else (1, 1)
        scan_lo, scan_hi = max(0, lo - n_hist - pad), min(src.n_samples, hi + pad)
        found = (src.find_bad_channels(scan_lo, scan_hi, chunk_seconds=chunk_seconds, **prep.thresholds)
                 if scan_bad_channels else {})
        bads = prep.select_bads(found)
        if bads:
            src = src.exclude(bads)
    except RecordingError:
        raise
    except ValueError as exc:
        raise error(f"{src.name}: {exc}") from None
    return _generate(src, starts, stops, n_hist, pad, ratio, prep, tuple(prep.record(bads)))


def _generate(src, starts, stops, n_hist, pad, ratio, prep, steps) -> Iterator[Window]:
    up, down = ratio
    fs = src.sfreq
    for i, (a, b) in enumerate(zip(starts.tolist(), stops.tolist())):
        h = min(n_hist, a)
        seg_lo, seg_hi = max(0, a - h - pad), min(src.n_samples, b + pad)
        seg_lo -= seg_lo % down  # lands on a sample of the resampled grid
        x = src.get_data(seg_lo, seg_hi)
        if not np.all(np.isfinite(x)):  # cannot happen after the scan, unless the file changed
            bad = [src.channels[j] for j in np.flatnonzero(~np.isfinite(x).all(axis=0))]
            raise RecordingError(f"{src.name}: non-finite samples in channels {bad} of window {i}")
        with warnings.catch_warnings():
            # segments cut at the recording's edges may be shorter than the filter; the margins
            # still make the window equal to the filtered continuous signal (checked in iter_windows)
            warnings.filterwarnings("ignore", message="filter_length .* is longer than the signal")
            y, fs_out, _ = prep.transform(x, fs)
        k_out, h_out = (b - a) * up // down, h * up // down
        w0 = min(int(round((a - seg_lo) * up / down)), y.shape[0] - k_out)
        data = y[w0 : w0 + k_out]
        hist = y[w0 - h_out : w0] if n_hist > 0 else None
        if prep.demean:
            mu = data.mean(axis=0)
            data = data - mu
            hist = hist - mu if hist is not None else None
        yield Window(
            index=i, start=a, stop=b, t_start=a / fs, t_stop=b / fs,
            data=np.ascontiguousarray(data), history=None if hist is None else np.ascontiguousarray(hist),
            channels=tuple(src.channels), sfreq=float(fs_out), steps=steps,
        )
