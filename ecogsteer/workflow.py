"""Recording → per-window DTLFON estimates → files (``ecogsteer estimate``).

:func:`estimate_recording` streams the windows of a recording
(:func:`ecogsteer.windows.iter_windows`: one read per window, never the whole
file), fits each with :func:`ecogsteer.estimation.fit_window` — chunk by
chunk through :mod:`ecogsteer.batch`, serially or on Dask — and stacks the
results in an :class:`EstimationResult`.  :func:`write_estimates` writes them
atomically as ``estimates.npz``, ``windows.csv`` and ``estimation.json``
(the contract of ``contracts.md``).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .atomic import atomic_savez, atomic_write_json, atomic_write_text
from .estimation import DEFAULT_ALPHA_MAX, WAVELET_MEMORY, _frozen
from .io import Recording, read_recording

__all__ = ["EstimationResult", "estimate_recording", "as_estimation_result", "write_estimates"]


@dataclass(frozen=True)
class EstimationResult:
    """Per-window estimates of one recording (``W`` windows, ``n`` channels).

    Attributes
    ----------
    alpha : (W, n)
    A, A_plus_diag_alpha : (W, n, n)
    alpha_ci : (W, n, 2) or None
    alpha_at_bound : (W, n) bool
    r2 : (W, n)
        In-sample one-step R² per channel; ``r2_overall`` (W,) pooled.
    rel_err_persistence, rel_err_var1 : (W,) or None
        Held-out one-step error relative to persistence / VAR(1).
    rank : (W,) int
        Numerical rank of each window's regressors.
    t_start, t_stop : (W,)
        Window bounds, seconds from the first sample of the recording.
    x_end : (W, n)
        Last (preprocessed) sample of every window, e.g. the ``x0`` of a steering problem.
    channels : tuple of str
    sfreq : float
        Sampling rate of the analysed data (after any resampling).
    bad_channels : dict
        Excluded channels, ``name -> reason`` (file marks and detection).
    other_channels : tuple of str
        Channels of the file not used for another reason (type not selected, not asked for).
    preprocessing : tuple of dict
        The preprocessing steps applied, in order.
    onset, offset : float or None
        Seizure marks (s).
    settings : dict
        Estimator and windowing settings.
    recording : dict
        The recording's safe :meth:`~ecogsteer.io.Recording.info_summary`.
    B : (W, n, p) or None
        Input matrices (unknown inputs only); ``u_rms`` (W, p) and
        ``u_nonzero`` (W,) summarise the inputs (the inputs themselves are as
        long as the data and are not kept).
    reed_radius : (W,) or None
        Spectral radius of ``A + diag(α)`` (Reed-style one-step test).
    long_memory_unstable : (W,) or None
        Unstable zeros by the exact long-memory test (computed per window for
        up to :data:`ecogsteer.batch.MAX_CHANNELS_PER_WINDOW_STABILITY` channels, when all α >= 0).
    """

    alpha: np.ndarray
    A: np.ndarray
    A_plus_diag_alpha: np.ndarray
    alpha_ci: np.ndarray | None
    alpha_at_bound: np.ndarray
    r2: np.ndarray
    r2_overall: np.ndarray
    rel_err_persistence: np.ndarray | None
    rel_err_var1: np.ndarray | None
    rank: np.ndarray
    t_start: np.ndarray
    t_stop: np.ndarray
    x_end: np.ndarray
    channels: tuple
    sfreq: float
    bad_channels: dict = field(default_factory=dict)
    other_channels: tuple = ()
    preprocessing: tuple = ()
    onset: float | None = None
    offset: float | None = None
    settings: dict = field(default_factory=dict)
    recording: dict = field(default_factory=dict)
    B: np.ndarray | None = None
    u_rms: np.ndarray | None = None
    u_nonzero: np.ndarray | None = None
    reed_radius: np.ndarray | None = None
    long_memory_unstable: np.ndarray | None = None

    def __post_init__(self):
        W, n = np.shape(self.alpha)
        shapes = {"alpha": (W, n), "A": (W, n, n), "A_plus_diag_alpha": (W, n, n), "alpha_at_bound": (W, n),
                  "r2": (W, n), "r2_overall": (W,), "rank": (W,), "t_start": (W,), "t_stop": (W,),
                  "x_end": (W, n), "alpha_ci": (W, n, 2), "rel_err_persistence": (W,), "rel_err_var1": (W,),
                  "B": (W, n, None), "u_rms": (W, None), "u_nonzero": (W,), "reed_radius": (W,),
                  "long_memory_unstable": (W,)}
        dtypes = {"alpha_at_bound": bool, "rank": int}
        for key, shape in shapes.items():
            val = getattr(self, key)
            if val is None:
                continue
            arr = _frozen(val, dtypes.get(key, float))
            if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
                raise ValueError(f"EstimationResult.{key} must have shape {shape}, got {arr.shape}")
            object.__setattr__(self, key, arr)
        if len(self.channels) != n:
            raise ValueError(f"EstimationResult: {len(self.channels)} channel names for {n} channels")
        object.__setattr__(self, "channels", tuple(str(c) for c in self.channels))
        object.__setattr__(self, "sfreq", float(self.sfreq))

    @property
    def n_windows(self) -> int:
        return self.alpha.shape[0]


def _open(path_or_recording, channels, n_channels, onset, offset, sfreq) -> Recording:
    if isinstance(path_or_recording, Recording):
        if channels is not None or n_channels is not None:
            raise ValueError("channels/n_channels select channels when a file is read; "
                             "pass a path, or a Recording opened with them")
        return path_or_recording
    return read_recording(path_or_recording, channels=channels, n_channels=n_channels, onset=onset,
                          offset=offset, sfreq=sfreq)


def estimate_recording(path_or_recording, *, window: float = 1.0, step: float | None = None,
                       channels=None, n_channels: int | None = None, estimator: str = "profile",
                       memory=None, history=0, preprocessing=None, onset: float | None = None,
                       offset: float | None = None, sfreq: float | None = None,
                       t_min: float | None = None, t_max: float | None = None,
                       alpha_max: float = DEFAULT_ALPHA_MAX, unknown_inputs: bool = False,
                       n_inputs: int | None = None, lam: float = 0.5, ci: bool = True,
                       holdout: float = 0.2, progress: bool = True, parallel: str = "serial",
                       scheduler: str | None = None, workers: int = 2, cache_dir=None,
                       chunk_windows: int = 32) -> EstimationResult:
    """Fit a DTLFON to every window of a recording.

    The windows are streamed from the file (one read per window, never the
    whole file) and fitted chunk by chunk by :mod:`ecogsteer.batch`, serially
    or on Dask distributed, optionally with an on-disk cache of finished chunks.

    Parameters
    ----------
    path_or_recording : str, Path or Recording
        Any format :func:`ecogsteer.io.read_recording` reads.
    window, step : float
        Window length and step (s); ``step`` defaults to ``window``.
    channels, n_channels, sfreq
        Passed to :func:`~ecogsteer.io.read_recording` (file paths only).
    estimator, memory, alpha_max, unknown_inputs, n_inputs, lam, ci, holdout
        Passed to :func:`~ecogsteer.estimation.fit_window`.
    history : float or "window"
        Seconds of samples before each window used as memory (0: zero
        history, as Reed et al.).
    preprocessing : Preprocessing, optional
        Default: bad-channel detection and per-window demeaning.  Bad channels
        are found once over the analysed stretch.
    onset, offset : float, optional
        Seizure marks (s), overriding the file's.
    t_min, t_max : float, optional
        Only windows inside this stretch (s).
    progress : bool
        Show a progress bar (only on a terminal).
    parallel, scheduler, workers, cache_dir, chunk_windows
        See :func:`ecogsteer.batch.estimate_windows`.

    Returns
    -------
    EstimationResult

    Raises
    ------
    RecordingError
        Unreadable file, or a window that cannot be fitted (the message names
        the file, the window, its time and the channel).
    """
    from .batch import estimate_windows, prepare_job
    from .preprocess import Preprocessing

    rec = _open(path_or_recording, channels, n_channels, onset, offset, sfreq)
    if onset is not None or offset is not None:
        rec = replace(rec, onset=rec.onset if onset is None else float(onset),
                      offset=rec.offset if offset is None else float(offset))
    fit_kwargs = {"estimator": estimator, "memory": memory, "alpha_max": alpha_max,
                  "unknown_inputs": unknown_inputs, "n_inputs": n_inputs, "lam": lam, "ci": ci, "holdout": holdout}
    used, job, _ = prepare_job(rec, window=window, step=step, history=history,
                               preprocessing=Preprocessing() if preprocessing is None else preprocessing,
                               fit_kwargs=fit_kwargs, t_min=t_min, t_max=t_max)
    est = estimate_windows(used, job, cache_dir=cache_dir, chunk_windows=chunk_windows, parallel=parallel,
                           scheduler=scheduler, workers=workers, progress=progress, desc=rec.name)
    if memory is None:  # the estimator's default, as fit_window resolves it
        memory = None if estimator == "profile" else WAVELET_MEMORY
    settings = {"estimator": estimator, "memory": None if memory == "full" else memory, "alpha_max": alpha_max,
                "window": float(window),
                "step": float(window if step is None else step), "history": history, "t_min": t_min,
                "t_max": t_max, "unknown_inputs": bool(unknown_inputs),
                "lam": float(lam) if unknown_inputs else None, "ci_level": 0.95 if ci else None,
                "holdout": float(holdout)}
    return as_estimation_result(est, used, job, settings)


def as_estimation_result(est: dict, recording: Recording, job, settings: dict) -> EstimationResult:
    """An :class:`EstimationResult` from the stacked window arrays of :func:`ecogsteer.batch.estimate_windows`."""
    has_ci = not np.all(np.isnan(est["alpha_ci"]))
    held = not np.all(np.isnan(est["rel_err_persistence"]))
    used = set(recording.channels) | set(recording.bad_channels)
    lm = est["long_memory_unstable"]
    return EstimationResult(
        alpha=est["alpha"], A=est["A"], A_plus_diag_alpha=est["A_plus_diag_alpha"],
        alpha_ci=est["alpha_ci"] if has_ci else None, alpha_at_bound=est["alpha_at_bound"], r2=est["r2"],
        r2_overall=est["r2_overall"], rel_err_persistence=est["rel_err_persistence"] if held else None,
        rel_err_var1=est["rel_err_var1"] if held else None, rank=est["rank"], t_start=est["t_start"],
        t_stop=est["t_stop"], x_end=est["x_end"], channels=tuple(recording.channels),
        sfreq=job.sfreq if job.preprocessing.resample_to is None else job.preprocessing.resample_to,
        bad_channels=dict(recording.bad_channels),
        other_channels=tuple(c for c in recording.raw.ch_names if c not in used),
        preprocessing=job.steps, onset=recording.onset, offset=recording.offset, settings=settings,
        recording=recording.info_summary(), B=est.get("B"), u_rms=est.get("u_rms"),
        u_nonzero=est.get("u_nonzero"), reed_radius=est["reed_radius"],
        long_memory_unstable=None if np.any(np.isnan(lm)) else lm)


def _csv(result: EstimationResult) -> str:
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    extra = [k for k in ("rel_err_persistence", "rel_err_var1") if getattr(result, k) is not None]
    wr.writerow(["index", "t_start", "t_stop", *[f"alpha_{c}" for c in result.channels], "r2", *extra])
    for i in range(result.n_windows):
        row = [i, repr(float(result.t_start[i])), repr(float(result.t_stop[i]))]
        row += [repr(float(a)) for a in result.alpha[i]]
        row += [repr(float(result.r2_overall[i]))] + [repr(float(getattr(result, k)[i])) for k in extra]
        wr.writerow(row)
    return buf.getvalue()


def write_estimates(out_dir, result: EstimationResult) -> dict:
    """Write ``estimates.npz``, ``windows.csv`` and ``estimation.json`` into ``out_dir`` (atomically).

    ``estimates.npz`` holds ``alpha (W, n)``, ``A (W, n, n)``, ``t_start``,
    ``t_stop (W,)``, ``channels (n,)`` (fixed-width unicode), ``sfreq``
    (scalar), ``A_plus_diag_alpha``, ``alpha_ci (W, n, 2)`` (if computed),
    ``alpha_at_bound``, ``r2 (W, n)``, ``r2_overall``, ``rank``, ``x_end`` and,
    when known, ``onset``/``offset``, the held-out errors and the input
    matrices.  ``windows.csv`` has one row per window; ``estimation.json``
    the bad channels (name → reason), the preprocessing steps, the seizure
    marks, the settings and the recording's safe summary (no identifiers).

    Returns
    -------
    dict
        ``{"estimates": Path, "windows": Path, "json": Path}``.
    """
    out = Path(out_dir)
    arrays = {"alpha": result.alpha, "A": result.A, "t_start": result.t_start, "t_stop": result.t_stop,
              "channels": np.array(result.channels, dtype=str), "sfreq": np.float64(result.sfreq),
              "A_plus_diag_alpha": result.A_plus_diag_alpha, "alpha_at_bound": result.alpha_at_bound,
              "r2": result.r2, "r2_overall": result.r2_overall, "rank": result.rank, "x_end": result.x_end}
    for key in ("alpha_ci", "rel_err_persistence", "rel_err_var1", "B", "u_rms", "u_nonzero", "reed_radius",
                "long_memory_unstable"):
        if getattr(result, key) is not None:
            arrays[key] = getattr(result, key)
    for key in ("onset", "offset"):
        if getattr(result, key) is not None:
            arrays[key] = np.float64(getattr(result, key))
    summary = {
        "n_windows": result.n_windows, "channels": list(result.channels), "sfreq": result.sfreq,
        "bad_channels": dict(result.bad_channels), "other_channels": list(result.other_channels),
        "preprocessing": list(result.preprocessing), "onset": result.onset, "offset": result.offset,
        "settings": dict(result.settings), "recording": dict(result.recording),
        "alpha_range": [float(result.alpha.min()), float(result.alpha.max())],
        "r2_overall_median": float(np.median(result.r2_overall)),
    }
    for key in ("rel_err_persistence", "rel_err_var1"):
        if getattr(result, key) is not None:
            summary[f"{key}_median"] = float(np.median(getattr(result, key)))
    return {
        "estimates": atomic_savez(out / "estimates.npz", **arrays),
        "windows": atomic_write_text(out / "windows.csv", _csv(result)),
        "json": atomic_write_json(out / "estimation.json", summary),
    }
