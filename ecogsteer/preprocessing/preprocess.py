"""Preprocessing of multichannel recordings, as pure functions on arrays.

Every function takes data time-first, ``x`` of shape ``(samples, channels)``,
and returns a new array; nothing is changed in place.  The MNE filters, which
work channels-first, are called on the transpose.

The default pipeline is the Reed-style one (Reed et al. 2022/2023): no
filtering, only each window's mean is removed (:func:`demean`), after the
channels that are flat, non-finite or of physically implausible amplitude have
been dropped (:func:`detect_bad_channels`; channels of merely extreme
amplitude are reported and kept, see below).  Filters (:func:`notch`, :func:`bandpass`), the
common average reference (:func:`common_average`) and resampling
(:func:`resample`) are optional; :class:`Preprocessing` holds the choice and
records every step it applies as a plain dict, e.g.
``[{"step": "notch", "freqs": [60.0, 120.0]}, {"step": "demean"}]``, which the
outputs store.

Bad channels
------------
A channel is *non-finite* if any sample is NaN or ±inf, *flat* if its standard
deviation (SD) is zero or below ``flat_tol`` times the median SD of the
channels, *implausible* if its SD is at least ``max_sd_ratio`` (50) times the
median SD or its peak-to-peak amplitude exceeds ``max_ptp`` (a physical limit,
in the data's units, volts for a :class:`~ecogsteer.io.recording.Recording`: 1 V), and
*extreme* if the robust z-score of its log SD,

    z_i = (log σ_i − median_j log σ_j) / max(1.4826 · MAD_j(log σ_j), 0.1),

exceeds ``z_thresh`` (1.4826 · MAD estimates the SD of normal data; the floor
0.1, i.e. a 10 % spread of SDs, keeps a homogeneous array of channels from
turning tiny differences into huge z-scores).

A channel is *step-like* if at least 90 % of its successive samples are equal, and
*quantised* if its smallest non-zero step between samples is at least 0.1 times its SD: auxiliary
DC inputs, triggers and other digital channels that a file types as ECoG (on the shared Nihon Kohden
EDF the DC inputs step in 2.2 mV units, 0.66–0.9 SD, while its ECoG channels' steps are about 0.001 SD).
Both are dropped, as flat channels are.

Extreme is not bad on ECoG.  With the floor, ``z = 5`` is an SD only
``e^0.5 ≈ 1.65`` times the median on a homogeneous grid, and the seizure-onset
zone is often the channel of largest amplitude (on the pt01 epoch the onset
channel AD2 has ``z = 5.3``).  :class:`Preprocessing` therefore drops
non-finite, flat and implausible channels by default, and only *reports*
extreme ones (``drop_extreme=True`` drops them too); a channel labelled as
seizure-onset zone is never dropped by detection unless it is non-finite or
the user asks (``keep_soz=False``), and is then reported as such
(:meth:`Preprocessing.select_bads`).  The statistics can be accumulated chunk by
chunk (:class:`ChannelStats`, merged with the pairwise update of Chan, Golub &
LeVeque, 1979), so that a long recording is checked without loading it whole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Iterable

import numpy as np

from .._validate import as_sfreq

__all__ = [
    "as_samples_channels",
    "notch",
    "bandpass",
    "common_average",
    "resample",
    "resample_ratio",
    "demean",
    "ChannelStats",
    "classify_channels",
    "detect_bad_channels",
    "detect_bad_channels_chunked",
    "Preprocessing",
]

#: Floor of the robust spread of log SDs (natural log) in the extreme-channel test.
MIN_LOG_SD_SPREAD = 0.1
#: Consistency constant turning a MAD into an SD estimate for normal data.
_MAD_TO_SD = 1.4826
#: Default notch transition bandwidth (Hz), as in ``mne.filter.notch_filter``.
_NOTCH_TRANS_BANDWIDTH = 1.0
_FIR = dict(method="fir", phase="zero", fir_window="hamming", fir_design="firwin")


def as_samples_channels(x, name: str = "x", *, finite: bool = True) -> np.ndarray:
    """Validate a time-first data array.

    Parameters
    ----------
    x : array_like, shape (samples, channels)
    name : str
        Name used in error messages.
    finite : bool
        If True, reject NaN and ±inf, naming the first offending channel.

    Returns
    -------
    ndarray of float64, shape (samples, channels)
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"{name} must be 2-D (samples, channels), got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{name} is empty, shape {a.shape}")
    if finite:
        bad = ~np.isfinite(a)
        if bad.any():
            ch = int(np.flatnonzero(bad.any(axis=0))[0])
            raise ValueError(
                f"{name} has {int(bad[:, ch].sum())} non-finite samples in channel {ch}; "
                "drop the channel first (see detect_bad_channels)"
            )
    return a


def _check_sfreq(sfreq, name: str = "sfreq") -> float:
    return as_sfreq(sfreq, key=name)


def _notch_params(sfreq: float, freqs, notch_widths=None):
    fs = _check_sfreq(sfreq)
    f = np.atleast_1d(np.asarray(freqs, dtype=float))
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError(f"notch freqs must be positive finite numbers, got {freqs!r}")
    if np.any(f >= fs / 2):
        raise ValueError(
            f"notch frequency {float(f[f >= fs / 2][0]):g} Hz is not below the Nyquist "
            f"frequency {fs / 2:g} Hz (sfreq {fs:g} Hz)"
        )
    w = f / 200.0 if notch_widths is None else np.broadcast_to(np.asarray(notch_widths, float), f.shape)
    return fs, f, w


def notch(x, sfreq, freqs, *, notch_widths=None, trans_bandwidth=_NOTCH_TRANS_BANDWIDTH) -> np.ndarray:
    """Zero-phase FIR notch filter (``mne.filter.notch_filter``).

    Parameters
    ----------
    x : array_like, shape (samples, channels)
    sfreq : float
        Sampling rate in Hz.
    freqs : float or sequence of float
        Frequencies to remove (Hz), e.g. ``[60, 120, 180]``.
    notch_widths : float or sequence, optional
        Stop-band widths (Hz); default ``freqs / 200`` as in MNE.
    trans_bandwidth : float
        Transition bandwidth (Hz) on each side, default 1 Hz as in MNE.

    Returns
    -------
    ndarray, shape (samples, channels)
    """
    import mne

    a = as_samples_channels(x)
    fs, f, w = _notch_params(sfreq, freqs, notch_widths)
    y = mne.filter.notch_filter(
        a.T, fs, f, notch_widths=w, trans_bandwidth=trans_bandwidth, verbose="warning", **_FIR
    )
    return np.ascontiguousarray(y.T)


def _bandpass_params(sfreq, l_freq, h_freq):
    fs = _check_sfreq(sfreq)
    if l_freq is None and h_freq is None:
        raise ValueError("bandpass needs l_freq, h_freq or both (got neither)")
    if l_freq is not None and not (np.isfinite(l_freq) and 0 < l_freq < fs / 2):
        raise ValueError(f"l_freq={l_freq!r} must lie in (0, {fs / 2:g}) Hz (Nyquist of sfreq {fs:g} Hz)")
    if h_freq is not None and not (np.isfinite(h_freq) and 0 < h_freq < fs / 2):
        raise ValueError(f"h_freq={h_freq!r} must lie in (0, {fs / 2:g}) Hz (Nyquist of sfreq {fs:g} Hz)")
    if l_freq is not None and h_freq is not None and not l_freq < h_freq:
        raise ValueError(f"l_freq={l_freq!r} must be below h_freq={h_freq!r}")
    return fs


def bandpass(x, sfreq, l_freq, h_freq) -> np.ndarray:
    """Zero-phase FIR band-pass, high-pass or low-pass (``mne.filter.filter_data``).

    Parameters
    ----------
    x : array_like, shape (samples, channels)
    sfreq : float
        Sampling rate in Hz.
    l_freq, h_freq : float or None
        Pass-band edges (Hz). ``l_freq=None`` gives a low-pass filter,
        ``h_freq=None`` a high-pass filter.

    Returns
    -------
    ndarray, shape (samples, channels)
    """
    import mne

    a = as_samples_channels(x)
    fs = _bandpass_params(sfreq, l_freq, h_freq)
    y = mne.filter.filter_data(a.T, fs, l_freq, h_freq, verbose="warning", **_FIR)
    return np.ascontiguousarray(y.T)


def common_average(x) -> np.ndarray:
    """Common average reference: subtract the mean over channels at each sample.

    ``y[k, i] = x[k, i] − (1/n) Σ_j x[k, j]``, so every row of ``y`` sums to zero.
    """
    a = as_samples_channels(x)
    if a.shape[1] < 2:
        raise ValueError(f"common average reference needs at least 2 channels, got {a.shape[1]}")
    return a - a.mean(axis=1, keepdims=True)


def resample_ratio(sfreq, new_sfreq) -> tuple[int, int]:
    """Integers ``(up, down)`` with ``new_sfreq / sfreq == up / down`` exactly (to 1e-9)."""
    fs = _check_sfreq(sfreq)
    new = _check_sfreq(new_sfreq, "new_sfreq")
    frac = Fraction(new / fs).limit_denominator(10_000)
    if abs(frac.numerator / frac.denominator * fs - new) > 1e-9 * new:
        raise ValueError(
            f"cannot resample from {fs:g} Hz to {new:g} Hz: the ratio is not a fraction "
            "with terms below 10000"
        )
    return frac.numerator, frac.denominator


def resample(x, sfreq, new_sfreq) -> np.ndarray:
    """Polyphase resampling with an anti-aliasing FIR (``scipy.signal.resample_poly``).

    Returns an array of ``ceil(samples · new_sfreq / sfreq)`` rows.
    """
    from scipy.signal import resample_poly

    a = as_samples_channels(x)
    up, down = resample_ratio(sfreq, new_sfreq)
    if up == down:
        return a.copy()
    return resample_poly(a, up, down, axis=0)


def _resample_half_length(up: int, down: int) -> int:
    """Half-length, in input samples, of ``resample_poly``'s default filter (10·max(up, down) taps)."""
    return 0 if up == down else math.ceil(10 * max(up, down) / up) + 1


def demean(x) -> np.ndarray:
    """Remove each channel's mean (the only preprocessing of Reed et al.)."""
    a = as_samples_channels(x)
    return a - a.mean(axis=0)


# --------------------------------------------------------------------------- bad channels


@dataclass(frozen=True)
class ChannelStats:
    """Per-channel summary statistics that can be accumulated chunk by chunk.

    Attributes
    ----------
    count : ndarray of int, shape (n,)
        Number of finite samples.
    mean, m2 : ndarray, shape (n,)
        Mean of the finite samples and sum of their squared deviations from it.
    minimum, maximum : ndarray, shape (n,)
        Extremes of the finite samples (±inf when there are none).
    n_nonfinite : ndarray of int, shape (n,)
        Number of NaN or ±inf samples.
    n_steps, n_equal : ndarray of int, shape (n,)
        Successive pairs of finite samples (within chunks), and how many of them are equal.
    min_step : ndarray, shape (n,)
        Smallest non-zero difference between successive samples (inf when none).
    """

    count: np.ndarray
    mean: np.ndarray
    m2: np.ndarray
    minimum: np.ndarray
    maximum: np.ndarray
    n_nonfinite: np.ndarray
    n_steps: np.ndarray | None = None
    n_equal: np.ndarray | None = None
    min_step: np.ndarray | None = None

    @classmethod
    def from_array(cls, x) -> "ChannelStats":
        """Statistics of one chunk ``x`` of shape (samples, channels)."""
        a = as_samples_channels(x, finite=False)
        mean = a.mean(axis=0)
        # a finite sum has no NaN or inf term; a non-finite one may only have overflowed
        ok = None if np.all(np.isfinite(mean)) else np.isfinite(a)
        if ok is None or ok.all():  # the usual case: plain column reductions, no masks
            n, c = a.shape
            d = a - mean
            return cls(np.full(c, n), mean, np.einsum("ij,ij->j", d, d), a.min(axis=0), a.max(axis=0),
                       np.zeros(c, int), *cls._steps_finite(a))
        steps = cls._steps(a, ok)
        count = ok.sum(axis=0)
        z = np.where(ok, a, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(count > 0, z.sum(axis=0) / np.maximum(count, 1), 0.0)
        m2 = (np.where(ok, a - mean, 0.0) ** 2).sum(axis=0)
        minimum = np.where(ok, a, np.inf).min(axis=0)
        maximum = np.where(ok, a, -np.inf).max(axis=0)
        return cls(count, mean, m2, minimum, maximum, a.shape[0] - count, *steps)

    @staticmethod
    def _steps_finite(a):
        """:meth:`_steps` of a chunk without non-finite samples, in three passes instead of ten."""
        d = np.diff(a, axis=0)
        np.abs(d, out=d)
        zero = d == 0
        n_equal = np.count_nonzero(zero, axis=0)
        d[zero] = np.inf
        return (np.full(a.shape[1], a.shape[0] - 1), n_equal,
                d.min(axis=0) if d.shape[0] else np.full(a.shape[1], np.inf))

    @staticmethod
    def _steps(a, ok):
        """``(n_steps, n_equal, min_step)`` of the successive finite pairs of one chunk."""
        both = ok[1:] & ok[:-1]
        with np.errstate(invalid="ignore"):
            d = np.abs(np.diff(a, axis=0))
        d = np.where(both, d, np.nan)
        zero = both & (d == 0)
        nz = np.where(both & (d > 0), d, np.inf)
        return both.sum(axis=0), zero.sum(axis=0), nz.min(axis=0) if nz.shape[0] else np.full(a.shape[1], np.inf)

    def merge(self, other: "ChannelStats") -> "ChannelStats":
        """Combine with the statistics of another chunk (Chan, Golub & LeVeque 1979)."""
        if other.count.shape != self.count.shape:
            raise ValueError(f"cannot merge statistics of {self.count.size} and {other.count.size} channels")
        n = self.count + other.count
        nn = np.maximum(n, 1)
        delta = other.mean - self.mean
        mean = self.mean + delta * other.count / nn
        m2 = self.m2 + other.m2 + delta**2 * self.count * other.count / nn
        steps = (None, None, None) if self.n_steps is None or other.n_steps is None else (
            self.n_steps + other.n_steps, self.n_equal + other.n_equal, np.minimum(self.min_step, other.min_step))
        return ChannelStats(
            n,
            mean,
            m2,
            np.minimum(self.minimum, other.minimum),
            np.maximum(self.maximum, other.maximum),
            self.n_nonfinite + other.n_nonfinite,
            *steps,
        )

    @property
    def sd(self) -> np.ndarray:
        """Population SD of the finite samples (0 where fewer than 2)."""
        return np.sqrt(np.where(self.count > 1, self.m2 / np.maximum(self.count, 1), 0.0))

    @property
    def ptp(self) -> np.ndarray:
        """Peak-to-peak amplitude of the finite samples (0 where there are none)."""
        return np.where(self.count > 0, self.maximum - self.minimum, 0.0)


#: A channel is *step-like* when at least this fraction of its successive samples are equal.
STEP_LIKE_EQUAL = 0.9
#: A channel is *quantised* when its smallest non-zero step is at least this multiple of its SD (the
#: Nihon Kohden DC inputs of the shared EDF: 0.66–0.9; its ECoG channels: about 0.001).
QUANTISED_STEP = 0.1


def _check_thresholds(flat_tol, z_thresh, max_ptp, max_sd_ratio=None):
    if max_sd_ratio is not None and not (np.isfinite(max_sd_ratio) and max_sd_ratio > 1):
        raise ValueError(f"max_sd_ratio must be a number > 1 or None, got {max_sd_ratio!r}")
    if not (np.isfinite(flat_tol) and 0 <= flat_tol < 1):
        raise ValueError(f"flat_tol must lie in [0, 1), got {flat_tol!r}")
    if not (np.isfinite(z_thresh) and z_thresh > 0):
        raise ValueError(f"z_thresh must be positive, got {z_thresh!r}")
    if max_ptp is not None and not (np.isfinite(max_ptp) and max_ptp > 0):
        raise ValueError(f"max_ptp must be positive or None, got {max_ptp!r}")


def classify_channels(
    stats: ChannelStats, names, *, flat_tol: float = 1e-3, z_thresh: float = 5.0, max_ptp: float | None = 1.0,
    max_sd_ratio: float | None = 50.0,
) -> dict[str, str]:
    """Name the bad channels from their statistics (rules in the module docstring).

    Parameters
    ----------
    stats : ChannelStats
    names : sequence of str, length n
    flat_tol : float
        A channel is flat if its SD is 0 or below ``flat_tol`` × the median SD.
    z_thresh : float
        Robust z-score of log SD above which a channel is extreme (needs at
        least 3 channels that are neither flat nor non-finite).
    max_ptp : float or None
        Peak-to-peak limit (data units; volts for recordings); None to disable.
    max_sd_ratio : float or None
        A channel whose SD is at least this multiple of the median SD is
        implausible (a broken or offset channel); None to disable.

    Returns
    -------
    dict
        ``name -> reason``, in channel order; reasons start with
        ``"non-finite"``, ``"flat"``, ``"step-like"``, ``"quantised"``,
        ``"implausible"`` or ``"extreme"``.
    """
    names = [str(n) for n in names]
    if len(names) != stats.count.size:
        raise ValueError(f"{len(names)} names given for {stats.count.size} channels")
    _check_thresholds(flat_tol, z_thresh, max_ptp, max_sd_ratio)
    sd, ptp = stats.sd, stats.ptp
    reasons: dict[int, str] = {}
    for i in np.flatnonzero(stats.n_nonfinite > 0):
        reasons[i] = f"non-finite: {int(stats.n_nonfinite[i])} samples"
    finite = stats.n_nonfinite == 0
    med_sd = float(np.median(sd[finite])) if finite.any() else 0.0
    for i in np.flatnonzero(finite & ((sd == 0) | (sd < flat_tol * med_sd))):
        reasons[i] = f"flat: SD {sd[i]:.3g} < {flat_tol:g} x median SD {med_sd:.3g}"
    ok = np.array([i not in reasons for i in range(sd.size)])
    if ok.sum() >= 3:
        log_sd = np.log(sd[ok])
        med = np.median(log_sd)
        spread = max(_MAD_TO_SD * float(np.median(np.abs(log_sd - med))), MIN_LOG_SD_SPREAD)
        z = np.full(sd.size, -np.inf)
        z[ok] = (log_sd - med) / spread
        for i in np.flatnonzero(z > z_thresh):
            ratio = sd[i] / np.exp(med)
            if max_sd_ratio is not None and ratio >= max_sd_ratio:
                reasons[i] = f"implausible: SD {sd[i]:.3g} is {ratio:.3g} x median (>= {max_sd_ratio:g} x)"
            else:
                reasons[i] = (f"extreme: SD {sd[i]:.3g} is {ratio:.3g} x median "
                              f"(robust z {z[i]:.1f} > {z_thresh:g})")
    if max_ptp is not None:
        for i in np.flatnonzero(finite & (ptp > max_ptp)):
            if not reasons.get(i, "extreme").startswith(("non-finite", "flat", "implausible", "step-like",
                                                          "quantised")):
                reasons[i] = f"implausible: peak-to-peak {ptp[i]:.3g} > {max_ptp:g} (V)"
    if stats.n_steps is not None:  # DC, trigger and other digital channels typed as data (issue 20)
        with np.errstate(divide="ignore", invalid="ignore"):
            equal = stats.n_equal / np.maximum(stats.n_steps, 1)
            step = stats.min_step / sd
        for i in np.flatnonzero(finite & (sd > 0) & (stats.n_steps > 0)):
            if not reasons.get(i, "extreme").startswith("extreme"):  # a worse reason stands
                continue
            if equal[i] >= STEP_LIKE_EQUAL:
                reasons[i] = (f"step-like: {100 * equal[i]:.0f} % of successive samples are equal (>= "
                              f"{100 * STEP_LIKE_EQUAL:.0f} %): a DC, trigger or empty channel")
            elif np.isfinite(step[i]) and step[i] >= QUANTISED_STEP:
                reasons[i] = (f"quantised: its smallest step between samples is {step[i]:.2g} x its SD (>= "
                              f"{QUANTISED_STEP:g}): a DC, trigger or digital channel")
    return {names[i]: reasons[i] for i in sorted(reasons)}


def detect_bad_channels(x, names, *, flat_tol: float = 1e-3, z_thresh: float = 5.0, max_ptp: float | None = 1.0,
                        max_sd_ratio: float | None = 50.0):
    """Flat, non-finite, implausible and extreme channels of ``x`` (samples, channels).

    See :func:`classify_channels` for the parameters and the module docstring
    for the rules.

    Returns
    -------
    dict
        ``name -> reason``, e.g. ``{"G7": "non-finite: 1234 samples"}``.
    """
    return classify_channels(
        ChannelStats.from_array(x), names, flat_tol=flat_tol, z_thresh=z_thresh, max_ptp=max_ptp,
        max_sd_ratio=max_sd_ratio,
    )


def detect_bad_channels_chunked(
    chunks: Iterable, names, *, flat_tol: float = 1e-3, z_thresh: float = 5.0, max_ptp: float | None = 1.0,
    max_sd_ratio: float | None = 50.0,
):
    """:func:`detect_bad_channels` over consecutive chunks (samples, channels) of one signal.

    The result equals that on the concatenated chunks; only one chunk is in
    memory at a time.
    """
    stats = None
    for chunk in chunks:
        s = ChannelStats.from_array(chunk)
        stats = s if stats is None else stats.merge(s)
    if stats is None:
        raise ValueError("no data chunks to check for bad channels")
    return classify_channels(stats, names, flat_tol=flat_tol, z_thresh=z_thresh, max_ptp=max_ptp,
                             max_sd_ratio=max_sd_ratio)


# --------------------------------------------------------------------------- pipeline


def _opt_float(value, name):
    if value is None:
        return None
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"Preprocessing.{name} must be a positive finite number or None, got {value!r}")
    return v


@dataclass(frozen=True)
class Preprocessing:
    """A preprocessing pipeline; every step is optional and recorded.

    The steps run in this order: drop bad channels (non-finite channels are
    always dropped; flat and implausible ones when ``detect_bads``; extreme
    ones are reported, and dropped only with ``drop_extreme``), notch, band-pass,
    common average reference, resampling, and removal of the mean.  The default
    is the Reed-style pipeline: bad-channel detection and demeaning only.

    Parameters
    ----------
    notch : sequence of float or None
        Line-noise frequencies to remove (Hz).
    l_freq, h_freq : float or None
        Band-pass edges (Hz); one of them alone gives a high- or low-pass.
    car : bool
        Common average reference.
    resample_to : float or None
        New sampling rate (Hz).
    detect_bads : bool
        Drop flat and implausible channels (:func:`detect_bad_channels`).
    drop_extreme : bool
        Also drop channels of extreme (but plausible) amplitude; default
        False: on ECoG the onset zone is often the extreme one, so they are
        reported and kept.
    keep_soz : bool
        Never drop a seizure-onset-zone channel by detection (default True);
        a non-finite one is still dropped, and reported as onset zone.
    demean : bool
        Remove each channel's mean (per window when used by
        :func:`ecogsteer.io.windows.iter_windows`).
    flat_tol, z_thresh, max_ptp, max_sd_ratio : float
        Thresholds of :func:`classify_channels` (``max_ptp`` in volts, or None).
    """

    notch: tuple[float, ...] | None = None
    l_freq: float | None = None
    h_freq: float | None = None
    car: bool = False
    resample_to: float | None = None
    detect_bads: bool = True
    demean: bool = True
    flat_tol: float = 1e-3
    z_thresh: float = 5.0
    max_ptp: float | None = 1.0
    drop_extreme: bool = False
    keep_soz: bool = True
    max_sd_ratio: float | None = 50.0

    def __post_init__(self):
        if self.notch is not None:
            f = np.atleast_1d(np.asarray(self.notch, dtype=float))
            if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)) or np.any(f <= 0):
                raise ValueError(f"Preprocessing.notch must be positive frequencies or None, got {self.notch!r}")
            object.__setattr__(self, "notch", tuple(float(v) for v in f))
        object.__setattr__(self, "l_freq", _opt_float(self.l_freq, "l_freq"))
        object.__setattr__(self, "h_freq", _opt_float(self.h_freq, "h_freq"))
        object.__setattr__(self, "resample_to", _opt_float(self.resample_to, "resample_to"))
        if self.l_freq is not None and self.h_freq is not None and self.l_freq >= self.h_freq:
            raise ValueError(f"Preprocessing.l_freq={self.l_freq:g} must be below h_freq={self.h_freq:g}")
        for name in ("car", "detect_bads", "demean", "drop_extreme", "keep_soz"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"Preprocessing.{name} must be a bool, got {getattr(self, name)!r}")
        _check_thresholds(self.flat_tol, self.z_thresh, self.max_ptp, self.max_sd_ratio)

    @property
    def thresholds(self) -> dict:
        """Keyword arguments of :func:`classify_channels`."""
        return dict(flat_tol=float(self.flat_tol), z_thresh=float(self.z_thresh), max_ptp=self.max_ptp,
                    max_sd_ratio=self.max_sd_ratio)

    # ---- description
    def _bads_step(self) -> dict:
        if self.detect_bads:
            return {"step": "detect_bads", **self.thresholds, "drop_extreme": bool(self.drop_extreme),
                    "keep_soz": bool(self.keep_soz)}
        return {"step": "drop_non_finite"}

    def _transform_steps(self) -> list[dict]:
        steps = []
        if self.notch is not None:
            steps.append({"step": "notch", "freqs": list(self.notch)})
        if self.l_freq is not None or self.h_freq is not None:
            steps.append({"step": "bandpass", "l_freq": self.l_freq, "h_freq": self.h_freq})
        if self.car:
            steps.append({"step": "car"})
        if self.resample_to is not None:
            steps.append({"step": "resample", "sfreq": self.resample_to})
        return steps

    def describe(self) -> list[dict]:
        """The configured steps, in order, as plain dicts (JSON-ready)."""
        steps = [self._bads_step(), *self._transform_steps()]
        if self.demean:
            steps.append({"step": "demean"})
        return steps

    def record(self, bad_channels: dict, kept: dict | None = None) -> list[dict]:
        """:meth:`describe`, with the dropped channels (``name -> reason``) in the first step.

        ``kept``: channels that detection found but this pipeline keeps (name -> reason).
        """
        steps = self.describe()
        steps[0]["bad_channels"] = dict(bad_channels)
        if kept:
            steps[0]["kept_channels"] = dict(kept)
        return steps

    def triage(self, found: dict, soz=()) -> tuple[dict[str, str], dict[str, str]]:
        """Split the channels ``found`` by :func:`classify_channels` into dropped and kept.

        Non-finite channels are always dropped (a seizure-onset-zone one with
        that said in its reason); flat and implausible ones if
        ``detect_bads``; extreme ones if ``detect_bads`` and ``drop_extreme``;
        a channel in ``soz`` only if it is non-finite or ``keep_soz`` is false.
        Nothing found is lost: every channel is in one of the two dicts.

        Returns
        -------
        dropped, kept : dict
            ``name -> reason``; a kept channel's reason says why it is kept.
        """
        soz = set(soz or ())
        dropped, kept = {}, {}
        for name, why in found.items():
            in_soz = name in soz
            if why.startswith("non-finite"):
                dropped[name] = why + (" (seizure-onset-zone channel)" if in_soz else "")
                continue
            drop = self.detect_bads and (not why.startswith("extreme") or self.drop_extreme)
            if drop and in_soz and self.keep_soz:
                kept[name] = f"{why} (kept: seizure-onset-zone channel)"
            elif drop:
                dropped[name] = why + (" (seizure-onset-zone channel)" if in_soz else "")
            elif why.startswith("extreme") and self.detect_bads:
                kept[name] = f"{why} (kept: extreme amplitude is reported, not dropped" + \
                    ("; seizure-onset-zone channel)" if in_soz else ")")
            else:
                kept[name] = f"{why} (kept: detection is off" + ("; seizure-onset-zone channel)" if in_soz else ")")
        return dropped, kept

    def select_bads(self, found: dict, soz=()) -> dict[str, str]:
        """Of the bad channels ``found`` by :func:`classify_channels`, those this pipeline drops (:meth:`triage`)."""
        return self.triage(found, soz)[0]

    def find_bads(self, x, names) -> dict[str, str]:
        """The channels this pipeline drops from ``x`` (see :meth:`select_bads`)."""
        return self.select_bads(detect_bad_channels(x, names, **self.thresholds))

    def context_samples(self, sfreq) -> int:
        """Samples of context the filters need on each side of a segment.

        The sum of the half-lengths of the zero-phase FIRs applied one after
        the other (notch, band-pass, the resampling anti-aliasing filter): the
        support of the cascade.  0 when nothing is filtered.  A window
        filtered with this margin on both sides equals the same stretch of the
        filtered continuous signal.
        """
        import mne

        fs = _check_sfreq(sfreq)
        half = 0
        if self.notch is not None:
            _, f, w = _notch_params(fs, self.notch)
            tb = _NOTCH_TRANS_BANDWIDTH / 2
            h = mne.filter.create_filter(
                None, fs, list(f + w / 2 + tb), list(f - w / 2 - tb), "auto", tb, tb, verbose="error", **_FIR
            )
            half += len(h) // 2
        if self.l_freq is not None or self.h_freq is not None:
            _bandpass_params(fs, self.l_freq, self.h_freq)
            h = mne.filter.create_filter(None, fs, self.l_freq, self.h_freq, verbose="error", **_FIR)
            half += len(h) // 2
        if self.resample_to is not None:
            half += _resample_half_length(*resample_ratio(fs, self.resample_to))
        return half

    def transform(self, x, sfreq) -> tuple[np.ndarray, float, list[dict]]:
        """Apply notch, band-pass, CAR and resampling (no channel dropping, no demeaning).

        Returns
        -------
        x_out : ndarray, shape (samples_out, channels)
        sfreq_out : float
        steps : list of dict
        """
        y = as_samples_channels(x)
        fs = _check_sfreq(sfreq)
        if self.notch is not None:
            y = notch(y, fs, self.notch)
        if self.l_freq is not None or self.h_freq is not None:
            y = bandpass(y, fs, self.l_freq, self.h_freq)
        if self.car:
            y = common_average(y)
        if self.resample_to is not None:
            y = resample(y, fs, self.resample_to)
            fs = self.resample_to
        return y, fs, self._transform_steps()

    def apply(self, x, sfreq, names) -> tuple[np.ndarray, float, tuple[str, ...], dict[str, str], list[dict]]:
        """Run the whole pipeline on one array.

        Parameters
        ----------
        x : array_like, shape (samples, channels)
        sfreq : float
        names : sequence of str, length channels

        Returns
        -------
        x_out : ndarray, shape (samples_out, channels_out)
        sfreq_out : float
        names_out : tuple of str
        bad_channels : dict
            ``name -> reason`` of the dropped channels.
        steps : list of dict
            What was done, in order (:meth:`describe` plus the dropped channels).

        Raises
        ------
        ValueError
            If no channel is left, naming the dropped ones.
        """
        a = as_samples_channels(x, finite=False)
        names = tuple(str(n) for n in names)
        if len(names) != a.shape[1]:
            raise ValueError(f"{len(names)} channel names given for data with {a.shape[1]} channels")
        bads, kept = self.triage(detect_bad_channels(a, names, **self.thresholds))
        keep = [i for i, n in enumerate(names) if n not in bads]
        if not keep:
            raise ValueError(f"no channels left after dropping bad channels: {bads}")
        y, fs, _ = self.transform(a[:, keep], sfreq)
        if self.demean:
            y = demean(y)
        return y, fs, tuple(names[i] for i in keep), bads, self.record(bads, kept)
