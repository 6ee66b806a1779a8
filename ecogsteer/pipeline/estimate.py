"""Recording → per-window DTLFON estimates → files (``ecogsteer estimate``).

:func:`estimate_recording` streams the windows of a recording
(:func:`ecogsteer.io.windows.iter_windows`: one read per window, of the samples the
window before did not read, never the whole file), fits each with :func:`ecogsteer.estimation.window.fit_window` — chunk by
chunk through :mod:`ecogsteer.pipeline.batch`, serially or on Dask — and stacks the
results in an :class:`EstimationResult`.  :func:`write_estimates` writes them
atomically as ``estimates.npz``, ``windows.csv`` and ``estimation.json``
(the contract of ``contracts.md``), plus ``channels.csv`` (one row per
channel: onset-zone label, status, summaries of α and of the quality flags).

What the estimates say and how to read the flags is in ``docs/estimation.md``:
α where the likelihood is two-valued (``alpha_modes``, ``alpha_ambiguous``),
the rule that picks one mode per window (:func:`~ecogsteer.estimation.window.resolve_branches`),
the identifiable quantities (``A_plus_diag_alpha``, ``lag2_weight``) and the
quality flags (:data:`~ecogsteer.estimation.window.QUALITY_FLAGS`).
"""

from __future__ import annotations

import csv
import io
import math
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..atomic import atomic_savez, atomic_write_json, atomic_write_text, npy_file
from ..estimation.coupling import COUPLING_RULES, SKILL_PREDICTORS, SKILL_TIE, check_coupling, skill_losses
from ..estimation.profile import DEFAULT_ALPHA_MAX
from ..estimation.wavelet import WAVELET_MEMORY
from ..estimation.window import (BRANCH_RULES, DEFAULT_LAM_SCALE, QUALITY_FLAGS, QualityThresholds, _frozen,
                                 flag_names, lag2_weight, quality_flags, resolve_branches)
from ..errors import OutputError, RecordingError
from ..io.recording import Recording, read_recording
from ..io.windows import DEFAULT_HISTORY

__all__ = ["EstimationResult", "estimate_recording", "as_estimation_result", "write_estimates", "channel_table",
           "quality_summary", "skill_summary", "sensitivity_of_change", "predictability"]


@dataclass(frozen=True)
class EstimationResult:
    """Per-window estimates of one recording (``W`` windows, ``n`` channels).

    Attributes
    ----------
    alpha : (W, n)
        Orders.  Where the profile has one mode this is the likelihood's
        argmin; in an ambiguous channel-window it is the mode chosen by
        :func:`~ecogsteer.estimation.window.resolve_branches` (continuity with the
        neighbouring windows, ``alpha_rule``).  ``alpha_mle`` keeps the argmin
        and ``alpha_modes`` every mode.
    A, A_plus_diag_alpha : (W, n, n)
        Coupling for ``alpha`` (row ``i`` refitted at channel ``i``'s chosen mode),
        and the lag-1 matrix ``A + diag α`` (identifiable).
    alpha_ci : (W, n, 2) or None
        Hull of the likelihood-ratio set (spans every mode).
    alpha_at_bound : (W, n) bool
    r2 : (W, n)
        In-sample one-step R² per channel (at the likelihood's argmin); ``r2_overall`` (W,) pooled.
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
        The recording's safe :meth:`~ecogsteer.io.recording.Recording.info_summary`.
    B : (W, n, p) or None
        Input matrices (unknown inputs only); ``u_rms`` (W, p) and
        ``u_nonzero`` (W,) summarise the inputs (the inputs themselves are as
        long as the data and are not kept); ``lam`` (W,) is the lasso weight used.
    reed_radius : (W,) or None
        Spectral radius of ``A + diag(α)`` (Reed-style one-step test).
    long_memory_unstable : (W,) or None
        Unstable zeros by the exact long-memory test (computed per window for
        up to :data:`ecogsteer.pipeline.batch.MAX_CHANNELS_PER_WINDOW_STABILITY` channels, when all α >= 0).
    alpha_mle : (W, n) or None
        The likelihood's argmin (``alpha_modes[..., 0]``).
    alpha_modes, alpha_mode_deviance : (W, n, M) or None
        Every mode of the profile in the likelihood-ratio set (NaN-padded, at
        most :data:`ecogsteer.pipeline.batch.MAX_MODES`), by increasing deviance;
        ``n_modes`` (W, n) counts them.
    alpha_ambiguous : (W, n) bool or None
        Two or more modes: α is two-valued in that channel-window.
    alpha_branch, alpha_rule : (W, n) int or None
        Index of the chosen mode, and how it was chosen (index into
        :data:`~ecogsteer.estimation.window.BRANCH_RULES`: unique, continuity, likelihood).
    mode_index, mode_A : (R, 3) int and (R, n), or None
        Row ``i`` of ``A`` at mode ``m`` of channel ``i`` in window ``w`` for
        every other mode (``mode_index`` rows are ``(w, i, m)``): with
        ``A`` these give the coupling at any mode.
    lag2_weight : (W, n) or None
        ``α(1 − α)/2``, the weight of ``x_i[k−1]`` in the prediction of
        ``x_i[k+1]`` (identifiable; equal for the twins ``α`` and ``1 − α``).
    rel_err_persistence_channels : (W, n) or None
        Held-out one-step error per channel relative to persistence.
    hf_score : (W, n) or None
        High-frequency artefact score (:func:`~ecogsteer.estimation.window.hf_score`).
    quality : (W, n) uint8 or None
        Bitmask of :data:`~ecogsteer.estimation.window.QUALITY_FLAGS`; 0 = clean.
    soz_channels : tuple of str
        Seizure-onset-zone labels among :attr:`channels`.
    kept_channels : dict
        Channels bad-channel detection flagged but kept (``name -> reason``).
    penalty, penalty_rel : (W,) or None
        The ridge penalty ``λ`` of each window's coupling (0: least squares,
        ``inf``: uncoupled), absolute and relative to the regressors' mean
        square (``docs/estimation.md`` §11); ``lasso_penalty`` (W,) the lasso
        weight with ``coupling="lasso"``.
    rel_err_linear, rel_err_uncoupled : (W,) or None
        Held-out one-step error relative to linear extrapolation and to the
        uncoupled model (``coupling_gain = 1/rel_err_uncoupled``).
    rel_err_linear_channels, rel_err_uncoupled_channels, rel_err_var1_channels : (W, n) or None
        The same per channel, and against the ridge VAR(1).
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
    alpha_mle: np.ndarray | None = None
    alpha_modes: np.ndarray | None = None
    alpha_mode_deviance: np.ndarray | None = None
    n_modes: np.ndarray | None = None
    alpha_ambiguous: np.ndarray | None = None
    alpha_branch: np.ndarray | None = None
    alpha_rule: np.ndarray | None = None
    mode_index: np.ndarray | None = None
    mode_A: np.ndarray | None = None
    lag2_weight: np.ndarray | None = None
    rel_err_persistence_channels: np.ndarray | None = None
    hf_score: np.ndarray | None = None
    quality: np.ndarray | None = None
    lam: np.ndarray | None = None
    soz_channels: tuple = ()
    kept_channels: dict = field(default_factory=dict)
    penalty: np.ndarray | None = None
    penalty_rel: np.ndarray | None = None
    lasso_penalty: np.ndarray | None = None
    rel_err_linear: np.ndarray | None = None
    rel_err_uncoupled: np.ndarray | None = None
    rel_err_linear_channels: np.ndarray | None = None
    rel_err_uncoupled_channels: np.ndarray | None = None
    rel_err_var1_channels: np.ndarray | None = None

    def __post_init__(self):
        W, n = np.shape(self.alpha)
        M = None if self.alpha_modes is None else np.shape(self.alpha_modes)[-1]
        shapes = {"alpha": (W, n), "A": (W, n, n), "A_plus_diag_alpha": (W, n, n), "alpha_at_bound": (W, n),
                  "r2": (W, n), "r2_overall": (W,), "rank": (W,), "t_start": (W,), "t_stop": (W,),
                  "x_end": (W, n), "alpha_ci": (W, n, 2), "rel_err_persistence": (W,), "rel_err_var1": (W,),
                  "B": (W, n, None), "u_rms": (W, None), "u_nonzero": (W,), "reed_radius": (W,),
                  "long_memory_unstable": (W,), "alpha_mle": (W, n), "alpha_modes": (W, n, M),
                  "alpha_mode_deviance": (W, n, M), "n_modes": (W, n), "alpha_ambiguous": (W, n),
                  "alpha_branch": (W, n), "alpha_rule": (W, n), "mode_index": (None, 3), "mode_A": (None, n),
                  "lag2_weight": (W, n), "rel_err_persistence_channels": (W, n), "hf_score": (W, n),
                  "quality": (W, n), "lam": (W,), "penalty": (W,), "penalty_rel": (W,), "lasso_penalty": (W,),
                  "rel_err_linear": (W,), "rel_err_uncoupled": (W,), "rel_err_linear_channels": (W, n),
                  "rel_err_uncoupled_channels": (W, n), "rel_err_var1_channels": (W, n)}
        dtypes = {"alpha_at_bound": bool, "rank": int, "n_modes": int, "alpha_ambiguous": bool,
                  "alpha_branch": np.int8, "alpha_rule": np.int8, "mode_index": int, "quality": np.uint8}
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
        soz = tuple(str(c) for c in self.soz_channels)
        if set(soz) - set(self.channels):
            raise ValueError(f"EstimationResult: onset-zone channels {sorted(set(soz) - set(self.channels))} "
                             "are not among the channels")
        object.__setattr__(self, "soz_channels", soz)

    @property
    def n_windows(self) -> int:
        return self.alpha.shape[0]

    @property
    def soz_mask(self) -> np.ndarray:
        """(n,) bool: the channel is labelled seizure-onset zone."""
        return np.array([c in self.soz_channels for c in self.channels], bool)

    def flag(self, name: str) -> np.ndarray:
        """(W, n) bool: channel-windows with the quality flag ``name`` (:data:`QUALITY_FLAGS`)."""
        if name not in QUALITY_FLAGS:
            raise ValueError(f"unknown quality flag {name!r}; flags: {', '.join(QUALITY_FLAGS)}")
        q = np.zeros(self.alpha.shape, np.uint8) if self.quality is None else self.quality
        return (q >> QUALITY_FLAGS.index(name) & 1).astype(bool)

    @property
    def flagged(self) -> np.ndarray:
        """(W, n) bool: any quality flag set (mask these to keep the clean estimates)."""
        return np.zeros(self.alpha.shape, bool) if self.quality is None else self.quality != 0

    @property
    def window_ambiguous(self) -> np.ndarray:
        """(W,) bool: some channel of the window has a two-valued α (its stability verdict inherits it)."""
        return np.zeros(self.n_windows, bool) if self.alpha_ambiguous is None else self.alpha_ambiguous.any(axis=1)

    def to_dataframe(self):
        """α(t) and the per-window quantities as a tidy table (:func:`ecogsteer.pipeline.exports.to_dataframe`)."""
        from .exports import to_dataframe

        return to_dataframe(self)

    def to_raw(self, quantity: str = "alpha"):
        """One quantity as an ``mne.io.RawArray``, a channel per electrode (:func:`ecogsteer.pipeline.exports.to_raw`)."""
        from .exports import to_raw

        return to_raw(self, quantity)

    def __repr__(self) -> str:
        span = f"{self.t_start[0]:g} … {self.t_stop[-1]:g} s" if self.n_windows else "-"
        return (f"EstimationResult(n_windows={self.n_windows}, n_channels={len(self.channels)}, "
                f"sfreq={self.sfreq:g}, span={span}, onset={self.onset}, n_bad={len(self.bad_channels)}, "
                f"flagged={int(np.count_nonzero(self.flagged))})")


def _is_raw(obj) -> bool:
    import sys

    mne = sys.modules.get("mne")  # an mne.io.Raw implies mne is imported
    return mne is not None and isinstance(obj, mne.io.BaseRaw)


def _open(path_or_recording, channels, n_channels, onset, offset, sfreq, soz) -> Recording:
    if isinstance(path_or_recording, Recording):
        if channels is not None or n_channels is not None:
            raise ValueError("channels/n_channels select channels when a file is read; "
                             "pass a path, or a Recording opened with them")
        rec = path_or_recording
        if soz is not None:
            rec = replace(rec, soz_channels=tuple(soz), soz_source="user")
        return rec
    if _is_raw(path_or_recording):  # an mne.io.Raw: its bads, types and annotations (Recording.from_raw)
        return Recording.from_raw(path_or_recording, channels=channels, n_channels=n_channels, onset=onset,
                                  offset=offset, soz=soz)
    return read_recording(path_or_recording, channels=channels, n_channels=n_channels, onset=onset,
                          offset=offset, sfreq=sfreq, soz=soz)


def estimate_recording(path_or_recording, *, window: float = 1.0, step: float | None = None,
                       channels=None, n_channels: int | None = None, estimator: str = "profile",
                       memory=None, history=DEFAULT_HISTORY, preprocessing=None, onset: float | None = None,
                       offset: float | None = None, sfreq: float | None = None,
                       t_min: float | None = None, t_max: float | None = None,
                       alpha_max: float = DEFAULT_ALPHA_MAX, unknown_inputs: bool = False,
                       n_inputs: int | None = None, lam: float | None = None,
                       lam_scale: float = DEFAULT_LAM_SCALE, ci: bool = True,
                       holdout: float = 0.2, soz=None, thresholds: QualityThresholds | None = None,
                       progress: bool = True, parallel: str = "serial",
                       scheduler: str | None = None, workers: int = 2, cache_dir=None,
                       chunk_windows: int = 32, spill_dir=None, coupling: str | None = None) -> EstimationResult:
    """Fit a DTLFON to every window of a recording.

    The windows are planned once (:func:`ecogsteer.io.windows.plan_windows`),
    streamed from the file (one read per window, of the samples the window
    before did not read; never the whole file) and
    fitted chunk by chunk by :mod:`ecogsteer.pipeline.batch`, serially or on Dask
    distributed, optionally with an on-disk cache of finished chunks.  Then
    the ambiguous channel-windows are resolved by continuity
    (:func:`~ecogsteer.estimation.window.resolve_branches`) and the quality flags set
    (:func:`~ecogsteer.estimation.window.quality_flags`).

    Parameters
    ----------
    path_or_recording : str, Path, Recording or mne.io.Raw
        Any format :func:`ecogsteer.io.recording.read_recording` reads, or an MNE
        ``Raw`` (:meth:`ecogsteer.io.recording.Recording.from_raw`: its bad channels,
        channel types and annotations are honoured).
    window, step : float
        Window length and step (s); ``step`` defaults to ``window``.
    channels, n_channels, sfreq
        Passed to :func:`~ecogsteer.io.recording.read_recording` (file paths only).
    estimator, memory, alpha_max, unknown_inputs, n_inputs, lam, lam_scale, ci, holdout, coupling
        Passed to :func:`~ecogsteer.estimation.window.fit_window` (``lam=None``: the
        scale-free ``λ = lam_scale · σ̂``; ``lam=0.5`` the published absolute weight;
        ``coupling=None``: ``"auto"`` for the profile estimator, ``"ls"`` for the wavelet one).
    history : float or "window"
        Seconds of samples before each window used as memory; default
        ``"window"`` (as long as the window, where the recording has them).
        0: zero history, as Reed et al.
    preprocessing : Preprocessing, optional
        Default: bad-channel detection (onset-zone and extreme channels kept
        and reported) and per-window demeaning.  Bad channels are found once
        over the stretch the windows read.
    onset, offset : float, optional
        Seizure marks (s), overriding the file's.
    t_min, t_max : float, optional
        Only windows inside this stretch (s).
    soz : sequence of str, optional
        Seizure-onset-zone channels, overriding the file's labels.
    thresholds : QualityThresholds, optional
        Thresholds of the quality flags.
    progress : bool
        Show a progress bar (only on a terminal).
    parallel, scheduler, workers, cache_dir, chunk_windows
        See :func:`ecogsteer.pipeline.batch.estimate_windows`.
    spill_dir : path-like, optional
        For recordings longer than memory: the per-window results are written
        as they are fitted into a new folder ``ecogsteer-spill-*`` inside this
        one (made if needed; one per run, so that runs never share files), and
        the large arrays of the result (``A``, ``A_plus_diag_alpha``, the
        modes, …) are read-only memory maps of files there, valid while it
        exists (remove it when done); :func:`write_estimates` copies them into
        ``estimates.npz`` without reading them into memory.  A run that fails
        removes its folder.  ``ecogsteer estimate`` always does this.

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
    from ..preprocessing.preprocess import Preprocessing

    rec = _open(path_or_recording, channels, n_channels, onset, offset, sfreq, soz)
    if cache_dir is not None and rec.format == "mne" and not Path(rec.path).is_file():
        # the chunk cache is keyed by the file: data held only in memory have none
        raise RecordingError("cache_dir needs a recording read from a file; this mne.io.Raw (or array) is held "
                             "in memory only: estimate without the cache, or save it first (raw.save)")
    if onset is not None or offset is not None:
        rec = replace(rec, onset=rec.onset if onset is None else float(onset),
                      offset=rec.offset if offset is None else float(offset))
    coupling = check_coupling(coupling, estimator)
    fit_kwargs = {"estimator": estimator, "memory": memory, "alpha_max": alpha_max, "coupling": coupling,
                  "unknown_inputs": unknown_inputs, "n_inputs": n_inputs, "lam": lam, "lam_scale": lam_scale,
                  "ci": ci, "holdout": holdout}
    used, job, _ = prepare_job(rec, window=window, step=step, history=history,
                               preprocessing=Preprocessing() if preprocessing is None else preprocessing,
                               fit_kwargs=fit_kwargs, t_min=t_min, t_max=t_max)
    run_dir = _spill_folder(spill_dir)
    try:
        est = estimate_windows(used, job, cache_dir=cache_dir, chunk_windows=chunk_windows, parallel=parallel,
                               scheduler=scheduler, workers=workers, progress=progress, desc=rec.name,
                               spill_dir=run_dir)
        if memory is None:  # the estimator's default, as fit_window resolves it
            memory = None if estimator == "profile" else WAVELET_MEMORY
        th = QualityThresholds() if thresholds is None else thresholds
        settings = {"estimator": estimator, "memory": None if memory == "full" else memory, "alpha_max": alpha_max,
                    "window": float(window),
                    "step": float(window if step is None else step), "history": history,
                    "history_samples": job.plan.n_hist, "t_min": t_min,
                    "t_max": t_max, "unknown_inputs": bool(unknown_inputs),
                    "lam": (None if lam is None else float(lam)) if unknown_inputs else None,
                    "lam_rule": (("absolute" if lam is not None else f"scale-free: {lam_scale:g} x robust residual SD")
                                 if unknown_inputs else None),
                    "lam_scale": float(lam_scale) if unknown_inputs and lam is None else None,
                    "ci_level": 0.95 if ci else None, "mode_level": 0.95, "coupling": coupling,
                    "coupling_rule": COUPLING_RULES[coupling],
                    "holdout": float(holdout), "quality_thresholds": asdict(th),
                    "branch_rule": "continuity: median of up to 2 unambiguous windows on each side within 10 windows"}
        return as_estimation_result(est, used, job, settings, thresholds=th, consume=True,
                                    workers=1 if parallel == "serial" else workers)
    except BaseException:
        if run_dir is not None:  # nothing half-written is left behind
            import shutil

            shutil.rmtree(run_dir, ignore_errors=True)
        raise


def _spill_folder(spill_dir) -> Path | None:
    """A new folder for one run's spilled results inside ``spill_dir`` (made if needed), or None."""
    if spill_dir is None:
        return None
    import tempfile

    base = Path(spill_dir)
    try:
        base.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix="ecogsteer-spill-", dir=base))
    except OSError as exc:
        raise OutputError(f"spill_dir {base}: cannot make a folder there ({exc.strerror or exc})") from None


def _mode_rows(est: dict, choice: np.ndarray):
    """``(w, i, r)``: channel-windows whose chosen mode ``choice[w, i]`` is not the first, and their rows ``r`` of ``mode_A``."""
    w, i = np.nonzero(choice > 0)
    if w.size == 0:
        return w, i, w
    idx = np.asarray(est["mode_index"], int)
    W, n = choice.shape
    M = int(est["alpha_modes"].shape[2])
    keys = (idx[:, 0] * n + idx[:, 1]) * M + idx[:, 2]
    order = np.argsort(keys)
    want = (w * n + i) * M + choice[w, i]
    pos = np.searchsorted(keys[order], want)
    if np.any(pos >= keys.size) or np.any(keys[order][np.minimum(pos, keys.size - 1)] != want):
        raise RuntimeError("a chosen mode has no row of A (inconsistent estimates)")
    return w, i, order[pos]


def _resolved_A(est: dict, choice: np.ndarray, copy: bool = True) -> np.ndarray:
    """``A`` with row ``i`` of window ``w`` at mode ``choice[w, i]`` (from the sparse ``mode_A`` rows).

    ``copy=False`` changes ``est["A"]`` in place (when it is a float array).
    """
    A = np.array(est["A"], dtype=float) if copy else np.asarray(est["A"], dtype=float)
    w, i, r = _mode_rows(est, choice)
    if w.size:
        A[w, i] = np.asarray(est["mode_A"])[r]
    return A


def _npy_rows(a: np.memmap, w0: int, w1: int) -> np.ndarray:
    """Rows ``w0 … w1−1`` of an on-disk array, read (not mapped: the pages stay out of this process)."""
    row = a[:1].nbytes if a.shape[0] else 0
    with open(a.filename, "rb") as fh:
        fh.seek(a.offset + w0 * row)
        return np.fromfile(fh, dtype=a.dtype, count=(w1 - w0) * (row // a.dtype.itemsize)).reshape(
            (w1 - w0, *a.shape[1:]))


#: Bytes of ``A`` resolved at a time when the estimates are on disk.
_DISK_BLOCK = 64 << 20


def _resolve_on_disk(est: dict, choice: np.ndarray, alpha: np.ndarray, verdicts, need: np.ndarray):
    """:func:`_resolved_A` and ``A + diag α`` for estimates on disk, block by block into new files beside them.

    Calls ``verdicts(windows, their resolved A stacked)`` for the windows
    ``need`` (sorted; those with a second mode), block by block.  The
    original ``A`` file is removed (kept, and returned, when no row takes
    another mode: nothing to copy); returns the two results as read-only
    memory maps.
    """
    from .batch import new_npy

    A_in = est["A"]
    W, n = choice.shape
    folder = Path(A_in.filename).parent
    w_all, i_all, r_all = _mode_rows(est, choice)  # sorted by window
    # no row at another mode (e.g. the wavelet estimator): A is already resolved, its file is kept
    keep = w_all.size == 0 and A_in.dtype == np.dtype(float)
    names = ("A_plus_diag_alpha",) if keep else ("A_resolved", "A_plus_diag_alpha")
    files = {name: (folder / f"{name}.npy", new_npy(folder / f"{name}.npy", (W, n, n), np.dtype(float)))
             for name in names}
    block = max(1, _DISK_BLOCK // max(1, n * n * 8))
    with ExitStack() as stack:
        fh = {name: stack.enter_context(open(path, "r+b")) for name, (path, _) in files.items()}
        for name, (_, offset) in files.items():
            fh[name].seek(offset)
        f_a, f_p = fh.get("A_resolved"), fh["A_plus_diag_alpha"]
        for w0 in range(0, W, block):
            w1 = min(W, w0 + block)
            A_b = _npy_rows(A_in, w0, w1)
            lo, hi = np.searchsorted(w_all, [w0, w1])
            if hi > lo:
                A_b[w_all[lo:hi] - w0, i_all[lo:hi]] = est["mode_A"][r_all[lo:hi]]
            lo, hi = np.searchsorted(need, [w0, w1])
            if hi > lo:
                verdicts(need[lo:hi], A_b[need[lo:hi] - w0])
            if f_a is not None:
                f_a.write(memoryview(A_b).cast("B"))  # (C-contiguous: its bytes, without a copy)
            A_b[:, np.arange(n), np.arange(n)] += alpha[w0:w1]
            f_p.write(memoryview(A_b).cast("B"))
    if keep:
        return np.load(A_in.filename, mmap_mode="r"), np.load(files["A_plus_diag_alpha"][0], mmap_mode="r")
    Path(A_in.filename).unlink(missing_ok=True)  # the resolved copy replaces it (the map stays valid)
    return tuple(np.load(files[k][0], mmap_mode="r") for k in ("A_resolved", "A_plus_diag_alpha"))


#: Fewest windows' Reed radii worth a worker process of their own (one eigenvalue problem of n × n each).
_VERDICTS_PER_PROCESS = 16


def _reed_radii(alpha: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``stability_reed(alpha[w], A[w]).measure`` for every window ``w`` of a stack (a worker's share), by
    :func:`~ecogsteer.core._radius.reed_radius` (certified, else the eigenvalues)."""
    from ..core._radius import reed_radius

    return np.array([reed_radius(a, A_w) for a, A_w in zip(alpha, A)], dtype=float)


def as_estimation_result(est: dict, recording: Recording, job, settings: dict,
                         thresholds: QualityThresholds | None = None, consume: bool = False,
                         workers: int = 1) -> EstimationResult:
    """An :class:`EstimationResult` from the stacked window arrays of :func:`ecogsteer.pipeline.batch.estimate_windows`.

    Resolves the ambiguous channel-windows (:func:`~ecogsteer.estimation.window.resolve_branches`),
    refits their rows of ``A`` from the stored mode rows, computes the
    stability indicators of the windows with a second mode (left NaN by
    :func:`~ecogsteer.pipeline.batch.fit_chunk`) for the chosen modes, and sets the quality flags.
    ``consume``: ``est`` is not used afterwards, so its ``A`` is resolved in
    place (one copy of the ``(W, n, n)`` array less).  ``workers``: processes
    for the Reed radii of the windows with a second mode (an eigenvalue
    problem per window, which holds the GIL: threads would not run them side
    by side).
    """
    from .batch import MAX_CHANNELS_PER_WINDOW_STABILITY, can_start_processes, process_pool, two_modes
    from ..core.model import stability_long_memory

    has_ci = not np.all(np.isnan(est["alpha_ci"]))
    held = not np.all(np.isnan(est["rel_err_persistence"]))
    used = set(recording.channels) | set(recording.bad_channels)
    estimator = settings.get("estimator", "profile")
    modes = est["alpha_modes"]
    choice, rule = resolve_branches(modes)
    W, n = choice.shape
    alpha = np.take_along_axis(modes, choice[..., None].astype(int), axis=2)[..., 0]
    reed = np.array(est["reed_radius"], dtype=float)
    lm = np.array(est["long_memory_unstable"], dtype=float)

    from concurrent.futures.process import BrokenProcessPool

    pool = []  # made at the first block large enough to share

    def verdicts(ws, A_ws):  # the stability verdicts of windows ws for their chosen modes
        parts = min(int(workers), len(ws) // _VERDICTS_PER_PROCESS)
        if parts > 1 and can_start_processes():
            if not pool:
                pool.append(process_pool(workers))
            split = np.array_split(np.arange(len(ws)), parts)
            try:
                reed[ws] = np.concatenate(list(pool[0].map(_reed_radii, [alpha[ws[s]] for s in split],
                                                           [A_ws[s] for s in split])))
            except BrokenProcessPool:
                from ..errors import WorkerError

                raise WorkerError(f"{recording.name}: a worker process died abruptly while computing the "
                                  "stability verdicts of its windows with two modes of alpha (the window fits "
                                  "are cached)") from None
        else:
            reed[ws] = _reed_radii(alpha[ws], A_ws)
        for w, A_w in zip(ws, A_ws):
            lm[w] = (stability_long_memory(alpha[w], A_w).measure
                     if n <= MAX_CHANNELS_PER_WINDOW_STABILITY and np.all(alpha[w] >= 0) else np.nan)

    need = np.flatnonzero(two_modes(modes))  # fit_chunk left their verdicts to us
    try:
        if npy_file(est["A"]) is not None:
            A, A_plus = _resolve_on_disk(est, choice, alpha, verdicts, need)
        else:
            A = _resolved_A(est, choice, copy=not consume)
            A_plus = A.copy()  # A + diag α, without a (W, n, n) temporary
            A_plus[:, np.arange(n), np.arange(n)] += alpha
            block = max(1, _DISK_BLOCK // max(1, n * n * 8))  # copies of A[need] a block at a time
            for i in range(0, need.size, block):
                verdicts(need[i : i + block], A[need[i : i + block]])
    finally:
        for p in pool:
            p.shutdown()
    if estimator == "profile":
        at_bound = (alpha <= 0.0) | (alpha >= float(settings.get("alpha_max", DEFAULT_ALPHA_MAX)))
    else:
        at_bound = np.asarray(est["alpha_at_bound"], bool)
    ambiguous = np.asarray(est["alpha_ambiguous"], bool)
    rel_ch = est["rel_err_persistence_channels"] if held else None
    quality = quality_flags(ambiguous=ambiguous, at_bound=at_bound, alpha=alpha, r2=est["r2"],
                            rel_err_persistence=rel_ch, hf=est["hf_score"], estimator=estimator,
                            thresholds=thresholds, rel_err_linear=est["rel_err_linear_channels"] if held else None)
    plan = job.plan
    return EstimationResult(
        alpha=alpha, A=A, A_plus_diag_alpha=A_plus,
        alpha_ci=est["alpha_ci"] if has_ci else None, alpha_at_bound=at_bound, r2=est["r2"],
        r2_overall=est["r2_overall"], rel_err_persistence=est["rel_err_persistence"] if held else None,
        rel_err_var1=est["rel_err_var1"] if held else None, rank=est["rank"], t_start=est["t_start"],
        t_stop=est["t_stop"], x_end=est["x_end"], channels=tuple(recording.channels),
        sfreq=plan.sfreq_out, bad_channels=dict(recording.bad_channels),
        other_channels=tuple(c for c in recording.raw.ch_names if c not in used),
        preprocessing=plan.steps, onset=recording.onset, offset=recording.offset, settings=settings,
        recording=recording.info_summary(), B=est.get("B"), u_rms=est.get("u_rms"),
        u_nonzero=est.get("u_nonzero"), reed_radius=reed,
        long_memory_unstable=None if np.any(np.isnan(lm)) else lm,
        alpha_mle=modes[..., 0], alpha_modes=modes, alpha_mode_deviance=est["alpha_mode_deviance"],
        n_modes=est["n_modes"], alpha_ambiguous=ambiguous, alpha_branch=choice, alpha_rule=rule,
        mode_index=est["mode_index"], mode_A=est["mode_A"], lag2_weight=lag2_weight(alpha),
        rel_err_persistence_channels=rel_ch, hf_score=est["hf_score"], quality=quality, lam=est.get("lam"),
        soz_channels=plan.soz_channels, kept_channels=dict(plan.kept_channels),
        penalty=est["penalty"], penalty_rel=est["penalty_rel"], lasso_penalty=est.get("lasso_penalty"),
        **{k: est[k] if held else None for k in ("rel_err_linear", "rel_err_uncoupled", "rel_err_linear_channels",
                                                 "rel_err_uncoupled_channels", "rel_err_var1_channels")})


def _alt_alpha(result: EstimationResult) -> np.ndarray:
    """(W, n): the best mode *not* chosen (NaN where the window has one mode)."""
    if result.alpha_modes is None:
        return np.full(result.alpha.shape, np.nan)
    m = result.alpha_modes
    other = np.where(result.alpha_branch == 0, 1, 0).astype(int)
    alt = np.take_along_axis(m, other[..., None], axis=2)[..., 0] if m.shape[2] > 1 else np.full(result.alpha.shape, np.nan)
    return np.where(result.n_modes > 1, alt, np.nan) if result.n_modes is not None else alt


#: The pooled held-out errors of ``estimation.json``; the first two follow the contract's ``r2`` in ``windows.csv``.
_POOLED_ERRORS = ("rel_err_persistence", "rel_err_var1", "rel_err_linear", "rel_err_uncoupled")


def _csv_tail(result: EstimationResult) -> dict:
    """The last columns of ``windows.csv`` (issue 20): the other held-out errors, the coupling's gain and penalty."""
    out = {}
    for k in ("rel_err_linear", "rel_err_uncoupled"):
        if getattr(result, k) is not None:
            out[k] = np.asarray(getattr(result, k), float)
    if result.rel_err_uncoupled is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            out["coupling_gain"] = 1.0 / np.asarray(result.rel_err_uncoupled, float)
    if result.penalty_rel is not None:
        out["penalty_rel"] = np.asarray(result.penalty_rel, float)  # inf: no coupling kept
    return out


def _num(v) -> str:
    return repr(float(v)) if np.isfinite(v) else ""


def _csv_head(result: EstimationResult) -> tuple[list[str], list[str]]:
    """The optional error columns present and the header row of ``windows.csv``."""
    extra = [k for k in _POOLED_ERRORS[:2] if getattr(result, k) is not None]
    ch = result.channels
    head = ["index", "t_start", "t_stop", *[f"alpha_{c}" for c in ch], "r2", *extra]
    if result.alpha_ci is not None:
        head += [f"alpha_lo_{c}" for c in ch] + [f"alpha_hi_{c}" for c in ch]
    head += [f"alpha_alt_{c}" for c in ch] + [f"r2_{c}" for c in ch] + [f"flags_{c}" for c in ch] + ["n_flagged"]
    head += list(_csv_tail(result))
    return extra, head


def _csv(result: EstimationResult) -> str:
    """``windows.csv``: the contract's columns first, then per channel the interval, the other mode,
    R² and the flags (empty: clean)."""
    return "".join(_csv_parts(result))


def _csv_parts(result: EstimationResult, block: int = 256):
    """:func:`_csv` as consecutive pieces of ``block`` windows (for writing without the whole text in memory)."""
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    extra, head = _csv_head(result)
    wr.writerow(head)
    q_all = result.quality if result.quality is not None else np.zeros(result.alpha.shape, np.uint8)
    # the same text as _csv_reference, faster: Python floats from tolist() (repr of a Python float
    # is the repr of the float64), the flag names once per distinct bitmask
    flags = {int(v): "|".join(flag_names(v)) for v in np.unique(q_all)}

    def nums(arr):  # _num of every value
        return [repr(v) if math.isfinite(v) else "" for v in arr.tolist()]

    def reprs(arr):  # repr(float(v)) of every value
        return [repr(v) for v in np.asarray(arr, float).tolist()]

    alt_all = _alt_alpha(result)
    tail = _csv_tail(result)

    def tail_cells(key, arr):  # errors: empty where not finite; the penalty as written (inf: no coupling)
        return [repr(v) if (math.isfinite(v) or key == "penalty_rel") else "" for v in arr.tolist()]

    for b0 in range(0, result.n_windows, block):
        b1 = min(result.n_windows, b0 + block)
        q, alt, alpha, r2 = q_all[b0:b1], alt_all[b0:b1], np.asarray(result.alpha[b0:b1]), np.asarray(result.r2[b0:b1])
        ci = None if result.alpha_ci is None else np.asarray(result.alpha_ci[b0:b1])
        n_flagged = np.count_nonzero(q, axis=1).tolist()
        t0, t1, r2o = reprs(result.t_start[b0:b1]), reprs(result.t_stop[b0:b1]), reprs(result.r2_overall[b0:b1])
        ex = [reprs(getattr(result, k)[b0:b1]) for k in extra]
        tl = [tail_cells(key, arr[b0:b1]) for key, arr in tail.items()]
        for j in range(b1 - b0):
            row = [b0 + j, t0[j], t1[j], *reprs(alpha[j]), r2o[j], *(e[j] for e in ex)]
            if ci is not None:
                row += nums(ci[j, :, 0]) + nums(ci[j, :, 1])
            row += nums(alt[j]) + reprs(r2[j])
            row += [flags[v] for v in q[j].tolist()] + [n_flagged[j]]
            row += [t[j] for t in tl]
            wr.writerow(row)
        yield buf.getvalue()
        buf.seek(0)
        buf.truncate()
    if result.n_windows == 0:
        yield buf.getvalue()


def _csv_reference(result: EstimationResult) -> str:
    """:func:`_csv` written plainly, value by value (the reference of its comparison test)."""
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    extra, head = _csv_head(result)
    alt = _alt_alpha(result)
    wr.writerow(head)
    q = result.quality if result.quality is not None else np.zeros(result.alpha.shape, np.uint8)
    for i in range(result.n_windows):
        row = [i, repr(float(result.t_start[i])), repr(float(result.t_stop[i]))]
        row += [repr(float(a)) for a in result.alpha[i]]
        row += [repr(float(result.r2_overall[i]))] + [repr(float(getattr(result, k)[i])) for k in extra]
        if result.alpha_ci is not None:
            row += [_num(v) for v in result.alpha_ci[i, :, 0]] + [_num(v) for v in result.alpha_ci[i, :, 1]]
        row += [_num(v) for v in alt[i]] + [repr(float(v)) for v in result.r2[i]]
        row += ["|".join(flag_names(v)) for v in q[i]] + [int(np.count_nonzero(q[i]))]
        row += [repr(float(v[i])) if key == "penalty_rel" else _num(v[i]) for key, v in _csv_tail(result).items()]
        wr.writerow(row)
    return buf.getvalue()


def channel_table(result: EstimationResult) -> list[dict]:
    """One row per channel of the file that was considered: onset-zone label, status and summaries.

    Analysed channels carry the median and quartiles of α, the fraction of
    windows with each quality flag, the median R² and held-out errors relative
    to persistence, linear extrapolation, the uncoupled model and the ridge
    VAR(1); dropped channels (bad by the file or by detection: flat,
    step-like, quantised, …) and excluded ones (their type, or a name that
    says DC input, trigger, EKG, empty slot …) carry their reason.
    """
    rows = []
    soz = set(result.soz_channels) | set(result.recording.get("soz_channels", ()))
    q = result.quality if result.quality is not None else np.zeros(result.alpha.shape, np.uint8)
    for j, c in enumerate(result.channels):
        a = result.alpha[:, j]
        row = {"channel": c, "status": "analysed", "soz": c in soz,
               "detection": result.kept_channels.get(c, ""),
               "alpha_median": float(np.median(a)), "alpha_q25": float(np.percentile(a, 25)),
               "alpha_q75": float(np.percentile(a, 75)),
               "alpha_median_clean": float(np.median(a[q[:, j] == 0])) if np.any(q[:, j] == 0) else float("nan"),
               "windows_flagged": float(np.mean(q[:, j] != 0))}
        for k, name in enumerate(QUALITY_FLAGS):
            row[f"frac_{name}"] = float(np.mean(q[:, j] >> k & 1))
        row["r2_median"] = float(np.median(result.r2[:, j]))
        for key in ("persistence", "linear", "uncoupled", "var1"):
            rel = getattr(result, f"rel_err_{key}_channels")
            row[f"rel_err_{key}_median"] = float(np.nanmedian(rel[:, j])) if rel is not None and \
                np.any(np.isfinite(rel[:, j])) else float("nan")
        rows.append(row)
    for c, why in result.bad_channels.items():
        rows.append({"channel": c, "status": "dropped", "soz": c in soz, "detection": why})
    for c, why in (result.recording.get("excluded_channels") or {}).items():  # by type or name: never analysed
        rows.append({"channel": c, "status": "excluded", "soz": c in soz, "detection": why})
    return rows


def _channels_csv(result: EstimationResult) -> str:
    rows = channel_table(result)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(keys)
    for r in rows:
        out = []
        for k in keys:
            v = r.get(k, "")
            if isinstance(v, bool):
                v = "yes" if v else "no"
            elif isinstance(v, float):
                v = _num(v)
            out.append(v)
        wr.writerow(out)
    return buf.getvalue()


_PREDICTORS = {k: name for k, name, _ in SKILL_PREDICTORS}


def _finite_median(v) -> float | None:
    """The median of the finite values (None without any): penalties are ``inf`` where no coupling was kept."""
    if v is None:
        return None
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def skill_summary(result: EstimationResult) -> dict | None:
    """Which predictor wins on the held-out samples, and whether the data support the coupling (JSON-ready).

    ``median_rel_err[p]`` is the median over windows of the model's held-out
    one-step error relative to predictor ``p`` (< 1: the model predicts
    better); ``best`` is the predictor (``"model"`` included) with the least
    error; ``loses_to`` lists the predictors that beat the model, those
    without parameters (persistence, linear extrapolation) first;
    ``coupling_gain_median`` is the median of uncoupled error ÷ model error,
    and ``windows_uncoupled`` the fraction of windows whose penalty chose no
    coupling; ``penalty_rel_median`` the median ``ρ`` of the others.
    ``verdict`` says it in one sentence.  None without held-out errors.

    Examples
    --------
    >>> import mne, numpy as np
    >>> from ecogsteer.core.model import DTLFON, simulate
    >>> x = simulate(DTLFON([1.4, 1.2], [[-0.3, 0.05], [0.05, -0.3]]), np.zeros(2),
    ...              np.random.default_rng(0).standard_normal((3999, 2)))
    >>> raw = mne.io.RawArray(1e-6 * x.T, mne.create_info(["E1", "E2"], 200.0, "ecog"), verbose="error")
    >>> s = skill_summary(estimate_recording(raw, window=2.0, progress=False))
    >>> sorted(s["median_rel_err"]), s["median_rel_err"]["persistence"] < 1
    (['linear', 'persistence', 'uncoupled', 'var1'], True)
    """
    if result.rel_err_persistence is None:
        return None
    med = {}
    for key in _PREDICTORS:
        v = getattr(result, f"rel_err_{key}")
        if v is not None and np.any(np.isfinite(v)):
            med[key] = float(np.nanmedian(v))
    errors = {"model": 1.0, **{k: 1.0 / v for k, v in med.items() if v > 0}}  # in units of the model's error
    best = min(errors, key=errors.get)
    if errors[best] >= 1.0 / (1.0 + SKILL_TIE):  # within the tie tolerance of the model's own error
        best = "model"
    free, fitted = skill_losses(med)
    loses = free + fitted
    gain = 1.0 / med["uncoupled"] if med.get("uncoupled", 0) > 0 else None
    unc = None if result.penalty is None else float(np.mean(~np.isfinite(result.penalty)))
    coupling = result.settings.get("coupling")
    parts = [f"{_PREDICTORS[k]} {v:.3g}×" for k, v in med.items()]
    if not loses:
        verdict = "The models predict held-out samples at least as well as every predictor without coupling"
    else:
        verdict = "The models predict held-out samples worse than " + " and ".join(_PREDICTORS[k] for k in loses)
    verdict += f" (model error relative to {', '.join(parts)}; medians over windows)."
    if gain is not None:
        if gain > 1.0 and (unc is None or unc < 0.5):
            verdict += f" The coupling improves on the uncoupled model by a factor {gain:.3g}."
        else:
            verdict += (f" The data support little coupling: the coupling's gain over the uncoupled model is {gain:.3g}"
                        + (f" and the validated penalty chose no coupling in {100 * unc:.0f} % of windows." if unc
                           is not None else "."))
    return {"median_rel_err": med, "best": best, "loses_to": loses, "coupling_gain_median": gain,
            "windows_uncoupled": unc, "coupling": coupling,
            "penalty_rel_median": _finite_median(result.penalty_rel),
            "verdict": verdict}


def quality_summary(result: EstimationResult) -> dict:
    """Counts of channel-windows per quality flag and per branch rule (JSON-ready)."""
    total = int(result.alpha.size)
    q = result.quality if result.quality is not None else np.zeros(result.alpha.shape, np.uint8)
    out = {"channel_windows": total, "flagged": int(np.count_nonzero(q)),
           "per_flag": {name: int(np.count_nonzero(q >> k & 1)) for k, name in enumerate(QUALITY_FLAGS)}}
    if result.alpha_rule is not None:
        out["branch_rule"] = {name: int(np.count_nonzero(result.alpha_rule == k)) for k, name in enumerate(BRANCH_RULES)}
        out["branch_changed"] = int(np.count_nonzero(result.alpha_branch))
    return out


def write_estimates(out_dir, result: EstimationResult, concurrent: bool = True) -> dict:
    """Write ``estimates.npz``, ``windows.csv``, ``channels.csv`` and ``estimation.json`` into ``out_dir`` (atomically).

    ``estimates.npz`` holds ``alpha (W, n)``, ``A (W, n, n)``, ``t_start``,
    ``t_stop (W,)``, ``channels (n,)`` (fixed-width unicode), ``sfreq``
    (scalar), ``A_plus_diag_alpha``, ``alpha_ci (W, n, 2)`` (if computed),
    ``alpha_at_bound``, ``r2 (W, n)``, ``r2_overall``, ``rank``, ``x_end`` and,
    when known, ``onset``/``offset``, the held-out errors and the input
    matrices; and the fields of issue 10 (``docs/estimation.md``):
    ``alpha_mle``, ``alpha_modes``/``alpha_mode_deviance``/``n_modes``,
    ``alpha_ambiguous``, ``alpha_branch``/``alpha_rule``,
    ``mode_index``/``mode_A``, ``lag2_weight``, ``hf_score``,
    ``rel_err_persistence_channels``, ``quality`` (bitmask) with
    ``quality_flags`` (the bit names), ``window_ambiguous (W,)`` (the
    window's stability verdicts rest on a two-valued α), ``soz (n,)`` bool
    and ``lam``.
    ``windows.csv`` has one row per window (per channel: α, its interval,
    the other mode, R², the flags); ``channels.csv`` one row per channel;
    ``estimation.json`` the bad and kept channels (name → reason), the
    onset-zone labels, the preprocessing steps, the seizure marks, the
    settings, a quality summary and the recording's safe summary (no identifiers).

    ``concurrent``: ``estimates.npz`` is written in a thread while the text
    files are made (the same files; ``False``: one after the other).

    Returns
    -------
    dict
        ``{"estimates": Path, "windows": Path, "channels": Path, "json": Path}``.
    """
    out = Path(out_dir)
    arrays = {"alpha": result.alpha, "A": result.A, "t_start": result.t_start, "t_stop": result.t_stop,
              "channels": np.array(result.channels, dtype=str), "sfreq": np.float64(result.sfreq),
              "A_plus_diag_alpha": result.A_plus_diag_alpha, "alpha_at_bound": result.alpha_at_bound,
              "r2": result.r2, "r2_overall": result.r2_overall, "rank": result.rank, "x_end": result.x_end,
              "soz": result.soz_mask, "quality_flags": np.array(QUALITY_FLAGS, dtype=str),
              "window_ambiguous": result.window_ambiguous}
    for key in ("alpha_ci", "rel_err_persistence", "rel_err_var1", "B", "u_rms", "u_nonzero", "reed_radius",
                "long_memory_unstable", "alpha_mle", "alpha_modes", "alpha_mode_deviance", "n_modes",
                "alpha_ambiguous", "alpha_branch", "alpha_rule", "mode_index", "mode_A", "lag2_weight",
                "rel_err_persistence_channels", "hf_score", "quality", "lam", "penalty", "penalty_rel",
                "lasso_penalty", "rel_err_linear", "rel_err_uncoupled", "rel_err_linear_channels",
                "rel_err_uncoupled_channels", "rel_err_var1_channels"):
        if getattr(result, key) is not None:
            arrays[key] = getattr(result, key)
    for key in ("onset", "offset"):
        if getattr(result, key) is not None:
            arrays[key] = np.float64(getattr(result, key))
    summary = {
        "n_windows": result.n_windows, "channels": list(result.channels), "sfreq": result.sfreq,
        "bad_channels": dict(result.bad_channels), "kept_channels": dict(result.kept_channels),
        "soz_channels": list(result.soz_channels), "soz_source": result.recording.get("soz_source"),
        "other_channels": list(result.other_channels),
        "preprocessing": list(result.preprocessing), "onset": result.onset, "offset": result.offset,
        "settings": dict(result.settings), "recording": dict(result.recording),
        "alpha_range": [float(result.alpha.min()), float(result.alpha.max())],
        "r2_overall_median": float(np.median(result.r2_overall)),
        "quality": quality_summary(result),
    }
    for key in _POOLED_ERRORS:
        if getattr(result, key) is not None:
            summary[f"{key}_median"] = float(np.nanmedian(getattr(result, key)))
    summary["skill"] = skill_summary(result)
    def texts():
        return {"windows": atomic_write_text(out / "windows.csv", _csv_parts(result)),
                "channels": atomic_write_text(out / "channels.csv", _channels_csv(result)),
                "json": atomic_write_json(out / "estimation.json", summary)}

    if not concurrent:  # one file after the other (the reference)
        return {"estimates": atomic_savez(out / "estimates.npz", **arrays), **texts()}
    from concurrent.futures import ThreadPoolExecutor

    # the archive (file copies and CRCs, which release the GIL) in a thread while the text is made here
    with ThreadPoolExecutor(1, thread_name_prefix="ecogsteer-savez") as ex:
        npz = ex.submit(atomic_savez, out / "estimates.npz", **arrays)
        try:
            files = texts()
        finally:
            estimates = npz.result()  # (its error first: it started first)
    return {"estimates": estimates, **files}


def _band_label(band) -> str:
    return "none" if band is None else f"{band[0]:g}–{band[1]:g} Hz"


def sensitivity_of_change(recording: Recording, *, window: float, step: float | None = None,
                          history=DEFAULT_HISTORY, estimator: str = "profile", preprocessing=None,
                          pre=None, ictal=None, how: str = "median", estimators=("profile", "wavelet"),
                          bands=(None, (1.0, 40.0)), windows=None, base: EstimationResult | None = None,
                          onset: float | None = None, offset: float | None = None,
                          **fit_kwargs) -> list[dict]:
    """How the pre-ictal → ictal change of α depends on the estimator, the band-pass and the window length.

    One setting is varied at a time around the run's own (the *baseline*):
    every other estimator in ``estimators``, every band in ``bands`` (``None``:
    no band-pass, ``(l, h)`` in Hz; bands reaching the Nyquist frequency are
    skipped and say so), every window length in ``windows`` (default half and
    twice ``window``).  For each, only the windows of the pre-ictal and ictal
    ranges (or points) are estimated, and the models are selected as the run's
    (:func:`ecogsteer.estimation.selection.select_model`, unflagged medians).  A reader
    sees whether the direction of the change holds.

    Parameters
    ----------
    recording : Recording
    window, step, history, estimator, preprocessing
        The baseline settings.
    pre, ictal, how
        As :func:`ecogsteer.estimation.selection.select_models` (None: the default ranges).
    estimators, bands, windows
        The variants.
    base : EstimationResult, optional
        The run's own estimates, used for the baseline row instead of re-estimating.
    onset, offset : float, optional
        Default the recording's.
    fit_kwargs
        Further :func:`estimate_recording` settings (``memory``, ``alpha_max``, ``ci``, ``holdout``, ``lam`` …).

    Returns
    -------
    list of dict
        One row per variant: ``variant``, ``estimator``, ``band``,
        ``window``, ``alpha_pre``, ``alpha_ictal``, ``delta`` (per channel),
        ``same_direction`` (per channel, against the baseline; None for it),
        ``flagged`` (fraction of the channel-windows used that are flagged),
        ``pre``/``ictal`` (the models' descriptions), or ``skipped`` (why).
    """
    from dataclasses import replace as _replace

    from ..preprocessing.preprocess import Preprocessing
    from ..estimation.selection import ICTAL_RANGE, PRE_ICTAL_RANGE, SelectionError, select_model

    prep = Preprocessing() if preprocessing is None else preprocessing
    onset = recording.onset if onset is None else float(onset)
    offset = recording.offset if offset is None else offset
    if onset is None:
        raise ValueError(f"{recording.name}: the sensitivity of the pre-ictal → ictal change needs a seizure onset")
    nyq = recording.sfreq / 2
    base_band = None if prep.l_freq is None and prep.h_freq is None else (prep.l_freq, prep.h_freq)
    variants = [("baseline", estimator, base_band, float(window))]
    variants += [(f"estimator: {e}", e, base_band, float(window)) for e in estimators if e != estimator]
    variants += [(f"band-pass: {_band_label(b)}", estimator, b, float(window)) for b in bands if b != base_band]
    wins = [window / 2, window * 2] if windows is None else list(windows)
    variants += [(f"window: {w:g} s", estimator, base_band, float(w)) for w in wins if abs(w - window) > 1e-12]
    specs = {"pre": (PRE_ICTAL_RANGE if pre is None else pre, pre is None),
             "ictal": (ICTAL_RANGE if ictal is None else ictal, ictal is None)}
    rows, base_delta = [], None
    for name, est, band, win in variants:
        row = {"variant": name, "estimator": est, "band": _band_label(band), "window": win}
        if band is not None and band[1] is not None and band[1] >= nyq:
            rows.append({**row, "skipped": f"the band reaches the Nyquist frequency ({nyq:g} Hz)"})
            continue
        p = prep if band == base_band else _replace(prep, l_freq=band[0] if band else None,
                                                     h_freq=band[1] if band else None)
        models, flagged = {}, []
        try:
            for key, (at, clip) in specs.items():
                if name == "baseline" and base is not None:
                    res = base
                else:
                    if np.ndim(at) == 0:
                        lo_t, hi_t = onset + float(at) - win, onset + float(at) + win
                    else:
                        lo_t, hi_t = onset + at[0], onset + at[1]
                        if key == "ictal" and clip and offset is not None:
                            hi_t = min(hi_t, float(offset))
                    lo_t, hi_t = max(0.0, lo_t), min(recording.duration, hi_t)
                    res = estimate_recording(recording, window=win, step=step if win == window else None,
                                             history=history, estimator=est, preprocessing=p, t_min=lo_t,
                                             t_max=hi_t, onset=onset, offset=offset, progress=False,
                                             **fit_kwargs)
                m = select_model(res.t_start, res.t_stop, res.alpha, res.A, onset=onset, at=at, how=how,
                                 quality=res.quality, alpha_ambiguous=res.alpha_ambiguous, offset=offset,
                                 clip=clip, label=key, channels=res.channels)
                models[key] = m
                flagged.append(res.flagged[list(m.windows)].mean())
        except (SelectionError, ValueError) as exc:
            rows.append({**row, "skipped": str(exc).splitlines()[0]})
            continue
        chans = models["pre"].channels
        if models["ictal"].channels != chans or (rows and "channels" in rows[0] and rows[0]["channels"] != chans):
            rows.append({**row, "skipped": "other channels were dropped under this setting"})
            continue
        row["channels"] = chans
        delta = models["ictal"].alpha - models["pre"].alpha
        if base_delta is None and name == "baseline":
            base_delta = delta
        rows.append({**row, "alpha_pre": models["pre"].alpha.tolist(), "alpha_ictal": models["ictal"].alpha.tolist(),
                     "delta": delta.tolist(),
                     "same_direction": None if name == "baseline" or base_delta is None
                     else (np.sign(delta) == np.sign(base_delta)).tolist(),
                     "flagged": float(np.mean(flagged)), "pre": models["pre"].description,
                     "ictal": models["ictal"].description})
    return rows


def predictability(recording, result: EstimationResult, windows, horizon: int, *, preprocessing=None) -> dict:
    """Multi-step skill of the windows' models and their predictability horizon, for sets of windows.

    From the end of every window ``w`` of a set, the window's model
    ``(α_w, A_w)`` runs free for ``horizon`` steps, its memory the recorded
    past (the window and its history; :func:`ecogsteer.core.model.forecast`),
    and is compared with the recorded continuation, as are persistence
    (``x̂[k] = x[0]``) and the uncoupled model of the same window (the same
    estimator, diagonal ``A``, :func:`~ecogsteer.estimation.window.fit_window`
    with ``coupling="uncoupled"``).  The windows are read again with the run's
    plan (the same preprocessing; each window's data are centred by the
    window's own mean, as for the fit), extended by ``horizon`` samples.

    The error at lead ``h`` is pooled over the windows,
    ``r(h) = sqrt(Σ_w ‖x̂_w[h] − x_w[h]‖² / Σ_w ‖x̃_w[h] − x_w[h]‖²)`` for a
    reference ``x̃``; the **predictability horizon** is the last lead before
    the first at which the model loses: ``r(h) ≥ 1`` against persistence, or
    ``r(h) > 1 + SKILL_TIE`` against the uncoupled model (a tie, where the
    penalty chose no coupling, is not a loss); ``beyond``: no loss within ``horizon``.
    ``horizon_persistence`` is the same against persistence alone.

    Parameters
    ----------
    recording : Recording
        The recording the result was estimated from.
    result : EstimationResult
    windows : dict
        ``label -> indices`` of the windows of each set (e.g. ``{"pre": …,
        "ictal": …}``, the selected models'); the run's windows are planned once
        for all of them.
    horizon : int
        Leads forecast, in steps (samples after resampling).
    preprocessing : Preprocessing, optional
        The run's (default: :class:`~ecogsteer.preprocessing.preprocess.Preprocessing`).

    Returns
    -------
    dict
        ``label ->`` a JSON-ready dict: ``leads`` (1 … H), ``seconds``, ``rel_err_persistence``
        and ``rel_err_uncoupled`` per lead, ``windows`` (used), ``horizon``
        and ``horizon_seconds`` (None with no windows), ``beyond``,
        ``horizon_persistence`` (``_seconds``, ``beyond_persistence``), ``label``.

    Examples
    --------
    >>> import mne, numpy as np
    >>> from ecogsteer.core.model import DTLFON, simulate
    >>> from ecogsteer.io.recording import Recording
    >>> x = simulate(DTLFON([1.4, 1.2], [[-0.3, 0.05], [0.05, -0.3]]), np.zeros(2),
    ...              np.random.default_rng(0).standard_normal((3999, 2)))
    >>> rec = Recording.from_raw(mne.io.RawArray(1e-6 * x.T, mne.create_info(["E1", "E2"], 200.0, "ecog"),
    ...                                          verbose="error"))
    >>> p = predictability(rec, estimate_recording(rec, window=2.0, progress=False), {"pre": range(3, 8)}, 40)
    >>> p["pre"]["leads"][:3], p["pre"]["windows"], 0 <= p["pre"]["horizon"] <= 40
    ([1, 2, 3], [3, 4, 5, 6, 7], True)
    """
    from .batch import prepare_job
    from ..preprocessing.preprocess import Preprocessing

    H = int(horizon)
    if H < 1 or H != horizon:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    s = result.settings
    prep = Preprocessing() if preprocessing is None else preprocessing
    src, job, _ = prepare_job(recording, window=s["window"], step=s["step"], history=s["history"],
                              preprocessing=prep, fit_kwargs={}, t_min=s.get("t_min"), t_max=s.get("t_max"))
    plan = job.plan
    if tuple(plan.channels) != tuple(result.channels) or plan.n_windows != result.n_windows:
        raise ValueError(f"{recording.name}: the windows planned again ({plan.n_windows}, {len(plan.channels)} "
                         f"channels) are not the result's ({result.n_windows}, {len(result.channels)}): were the "
                         "settings changed?")
    fit_kw = {k: s[k] for k in ("estimator", "alpha_max") if k in s}
    if s.get("memory") is not None:
        fit_kw["memory"] = s["memory"]
    return {label: _skill_curves(src, plan, result, idx, H, fit_kw, label) for label, idx in windows.items()}


def _skill_curves(src, plan, result, windows, H, fit_kw, label) -> dict:
    """:func:`predictability` of one set of windows, on the run's plan ``plan`` of the source ``src``."""
    from ..core.model import forecast
    from ..estimation.window import fit_window
    from ..io.windows import _generate

    idx = np.unique(np.asarray(list(windows), int))
    up, down = plan.ratio
    ext = replace(plan, starts=plan.starts[idx], stops=np.minimum(plan.stops[idx] + -(-H * down // up), plan.n_samples),
                  preprocessing=replace(plan.preprocessing, demean=False))
    sq = {k: np.zeros(H) for k in ("model", "persistence", "uncoupled")}
    count = np.zeros(H, int)
    used = []
    for j, w in enumerate(_generate(src, ext, 0, idx.size)):
        wi = int(idx[j])
        K = int((plan.stops[wi] - plan.starts[wi]) * up // down)
        data = w.data
        mu = data[:K].mean(axis=0)
        x = data - mu
        hist = None if w.history is None else w.history - mu
        past = x[:K] if hist is None else np.vstack([hist, x[:K]])
        h = min(H, x.shape[0] - K)
        if h < 1:
            continue
        truth = x[K : K + h]
        unc = fit_window(x[:K], history=hist, coupling="uncoupled", ci=False, holdout=0, **fit_kw)
        for key, pred in (("model", forecast((result.alpha[wi], result.A[wi]), past, h)[1:]),
                          ("persistence", np.broadcast_to(past[-1], truth.shape)),
                          ("uncoupled", forecast((unc.alpha, unc.A), past, h)[1:])):
            sq[key][:h] += np.einsum("kj,kj->k", pred - truth, pred - truth)
        count[:h] += 1
        used.append(wi)
    leads = np.arange(1, H + 1)
    ok = count > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = {k: np.where(ok, np.sqrt(sq["model"] / sq[k]), np.nan) for k in ("persistence", "uncoupled")}
    last = int(np.flatnonzero(ok)[-1]) + 1 if ok.any() else 0

    def first_loss(lose):  # the predictability horizon: the last lead before the first loss
        f = np.flatnonzero(ok & lose)
        return (int(f[0]) if f.size else last), not f.size

    with np.errstate(invalid="ignore"):
        bad_p = (rel["persistence"] >= 1) | ~np.isfinite(rel["persistence"])
        # a tie with the uncoupled model (the penalty chose no coupling: the same forecast) is not a loss
        bad_u = (rel["uncoupled"] > 1 + SKILL_TIE) | ~np.isfinite(rel["uncoupled"])
    hz, beyond = first_loss(bad_p | bad_u)
    hp, beyond_p = first_loss(bad_p)
    fs = float(plan.sfreq_out)
    some = bool(used)
    return {"label": label, "windows": used, "leads": leads[ok].tolist(), "seconds": (leads[ok] / fs).tolist(),
            "rel_err_persistence": rel["persistence"][ok].tolist(), "rel_err_uncoupled": rel["uncoupled"][ok].tolist(),
            "horizon": hz if some else None, "horizon_seconds": hz / fs if some else None,
            "beyond": some and beyond, "horizon_persistence": hp if some else None,
            "horizon_persistence_seconds": hp / fs if some else None, "beyond_persistence": some and beyond_p,
            "max_lead": last, "sfreq": fs}
