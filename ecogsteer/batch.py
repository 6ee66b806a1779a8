"""Per-window estimation at scale: chunks, an on-disk cache, and Dask distributed.

The windows of a recording are cut into chunks of ``chunk_windows``; each
chunk is fitted by :func:`fit_chunk` (which streams its windows from the file
through :func:`ecogsteer.windows.iter_windows` and fits each with
:func:`ecogsteer.estimation.fit_window`).  Chunks run serially or as tasks on
Dask distributed — a ``LocalCluster`` by default, or an existing scheduler —
and every finished chunk is written to ``DIR/.cache/`` under a key that hashes
everything its result depends on (file identity, channels, bad channels,
preprocessing, window grid, estimator settings, ecogsteer version).  A run
that was interrupted or is repeated loads the finished chunks and computes
only the rest; since each chunk is a deterministic function of its inputs,
serial, parallel and resumed runs give identical arrays.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
from pathlib import Path

import numpy as np

from . import __version__
from .atomic import atomic_write_bytes

log = logging.getLogger("ecogsteer.batch")

__all__ = ["WindowJob", "fit_chunk", "estimate_windows", "stack_chunks"]

#: Channels up to which the exact long-memory stability test is run on every window.
MAX_CHANNELS_PER_WINDOW_STABILITY = 16

_FIELDS = ("t_start", "t_stop", "alpha", "A", "A_plus_diag_alpha", "alpha_ci", "alpha_at_bound", "r2",
           "r2_overall", "rel_err_persistence", "rel_err_var1", "rank", "x_end", "reed_radius",
           "long_memory_unstable")


class WindowJob:
    """Everything a chunk needs besides the recording (plain, picklable data)."""

    def __init__(self, *, window, step, history, preprocessing, fit_kwargs, starts, stops, sfreq):
        self.window = float(window)
        self.step = None if step is None else float(step)
        self.history = history
        self.preprocessing = preprocessing
        self.fit_kwargs = dict(fit_kwargs)
        self.starts = np.asarray(starts, int)
        self.stops = np.asarray(stops, int)
        self.sfreq = float(sfreq)

    def chunks(self, size: int):
        W = self.starts.size
        return [(i, min(i + size, W)) for i in range(0, W, size)]


def fit_chunk(recording, job: WindowJob, i0: int, i1: int) -> dict:
    """Fit windows ``i0 … i1−1`` of ``job`` on ``recording``; returns stacked arrays."""
    from threadpoolctl import threadpool_limits

    from .estimation import fit_window
    from .model import stability_long_memory, stability_reed
    from .windows import iter_windows

    fs = job.sfreq
    rows = []
    with threadpool_limits(1):
        wins = iter_windows(recording, window=job.window, step=job.step, history=job.history,
                            preprocessing=job.preprocessing, t_min=job.starts[i0] / fs, t_max=job.stops[i1 - 1] / fs)
        for w in wins:
            fit = fit_window(w.data, history=w.history, **job.fit_kwargs)
            n = fit.n
            lm = (stability_long_memory(fit.alpha, fit.A).measure if n <= MAX_CHANNELS_PER_WINDOW_STABILITY
                  else np.nan)
            rows.append({
                "t_start": w.t_start, "t_stop": w.t_stop, "alpha": fit.alpha, "A": fit.A,
                "A_plus_diag_alpha": fit.A_plus_diag_alpha,
                "alpha_ci": fit.alpha_ci if fit.alpha_ci is not None else np.full((n, 2), np.nan),
                "alpha_at_bound": fit.alpha_at_bound, "r2": fit.r2, "r2_overall": fit.r2_overall,
                "rel_err_persistence": np.nan if fit.rel_err_persistence is None else fit.rel_err_persistence,
                "rel_err_var1": np.nan if fit.rel_err_var1 is None else fit.rel_err_var1,
                "rank": fit.rank, "x_end": w.data[-1], "reed_radius": stability_reed(fit.alpha, fit.A).measure,
                "long_memory_unstable": lm,
            })
    if len(rows) != i1 - i0:
        raise RuntimeError(f"chunk {i0}-{i1} produced {len(rows)} windows, expected {i1 - i0}")
    return {k: np.array([r[k] for r in rows]) for k in _FIELDS}


def stack_chunks(parts: list[dict]) -> dict:
    """Concatenate chunk results (in window order)."""
    return {k: np.concatenate([p[k] for p in parts]) for k in _FIELDS}


def _file_identity(path) -> dict:
    p = Path(path).resolve()
    st = p.stat() if p.is_file() else None
    return {"path": str(p), "size": st.st_size if st else None, "mtime_ns": st.st_mtime_ns if st else None}


def _chunk_key(recording, job: WindowJob, i0: int, i1: int) -> str:
    spec = {
        "version": __version__, "file": _file_identity(recording.path), "channels": list(recording.channels),
        "bads": sorted(recording.bad_channels), "prep": job.preprocessing.describe(),
        "window": job.window, "step": job.step, "history": job.history, "fit": job.fit_kwargs,
        "starts": job.starts[i0:i1].tolist(), "stops": job.stops[i0:i1].tolist(),
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:32]


def _save_chunk(path: Path, arrays: dict):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _load_chunk(path: Path) -> dict | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in _FIELDS}
    except (OSError, KeyError, ValueError):  # a damaged cache entry is recomputed
        log.warning("ignoring damaged cache entry %s", path.name)
        return None


def estimate_windows(recording, job: WindowJob, *, cache_dir=None, chunk_windows: int = 32,
                     parallel: str = "serial", scheduler: str | None = None, workers: int = 2,
                     progress: bool = True, desc: str = "windows") -> dict:
    """Fit every window of ``job`` and return the stacked arrays (see :func:`fit_chunk`).

    Parameters
    ----------
    recording : ecogsteer.io.Recording
        With bad channels already excluded.
    cache_dir : path-like, optional
        Where finished chunks are kept; ``None`` disables the cache.
    parallel : {"serial", "dask"}
    scheduler : str, optional
        Address of an existing Dask scheduler; otherwise a ``LocalCluster`` of
        ``workers`` single-threaded processes is started for this call.
    """
    from tqdm.auto import tqdm

    chunks = job.chunks(int(chunk_windows))
    parts: list = [None] * len(chunks)
    paths = [None] * len(chunks)
    if cache_dir is not None:
        cache_dir = Path(cache_dir)
        for c, (i0, i1) in enumerate(chunks):
            paths[c] = cache_dir / f"{_chunk_key(recording, job, i0, i1)}.npz"
            if paths[c].exists():
                parts[c] = _load_chunk(paths[c])
    todo = [c for c in range(len(chunks)) if parts[c] is None]
    n_cached = len(chunks) - len(todo)
    if n_cached:
        log.info("%s: %d of %d chunks from the cache", desc, n_cached, len(chunks))
    bar = tqdm(total=job.starts.size, desc=desc, unit="win", disable=not progress, leave=False,
               initial=sum(chunks[c][1] - chunks[c][0] for c in range(len(chunks)) if parts[c] is not None))

    def done(c, res):
        parts[c] = res
        if paths[c] is not None:
            _save_chunk(paths[c], res)
        bar.update(chunks[c][1] - chunks[c][0])

    try:
        if todo and parallel == "dask":
            _run_dask(recording, job, chunks, todo, done, scheduler, workers)
        else:
            for c in todo:
                done(c, fit_chunk(recording, job, *chunks[c]))
    finally:
        bar.close()
    return stack_chunks(parts)


def _run_dask(recording, job, chunks, todo, done, scheduler, workers):
    import dask
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    with dask.config.set({"distributed.worker.daemon": False}):
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None, silence_logs=logging.WARNING)
            client = Client(cluster)
        try:
            rec_f, job_f = client.scatter([recording, job], broadcast=True)
            futs = {client.submit(fit_chunk, rec_f, job_f, *chunks[c], pure=False): c for c in todo}
            for fut in as_completed(futs):
                done(futs[fut], fut.result())
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


# --------------------------------------------------------------------------- pipeline glue


def preprocessing_from_spec(spec):
    """A :class:`~ecogsteer.preprocess.Preprocessing` from a pipeline ``[preprocess]`` table."""
    from .preprocess import Preprocessing

    return Preprocessing(notch=spec.notch, l_freq=spec.l_freq, h_freq=spec.h_freq, car=spec.car,
                         resample_to=spec.resample, detect_bads=spec.detect_bads, demean=spec.demean)


def prepare_job(recording, *, window, step, history, preprocessing, fit_kwargs, t_min=None, t_max=None):
    """Exclude bad channels once over the analysed stretch and lay out the window grid.

    Returns ``(recording_without_bads, job, bad_channels_found)``.
    """
    from dataclasses import replace

    from .windows import window_bounds

    fs = recording.sfreq
    lo = 0 if t_min is None else int(round(float(t_min) * fs))
    hi = recording.n_samples if t_max is None else int(round(float(t_max) * fs))
    if not 0 <= lo < hi <= recording.n_samples:
        raise ValueError(f"{recording.name}: t_min={t_min!r}, t_max={t_max!r} s must lie within the "
                         f"recording (0 … {recording.duration:g} s)")
    starts, stops = window_bounds(hi - lo, fs, window, step)
    found = recording.find_bad_channels(lo, hi, **preprocessing.thresholds)
    bads = preprocessing.select_bads(found)
    rec = recording.exclude(bads) if bads else recording
    # the chunks must not rescan and drop channels window by window: bads are settled here
    prep = replace(preprocessing, detect_bads=False) if preprocessing.detect_bads else preprocessing
    job = WindowJob(window=window, step=step, history=history, preprocessing=prep, fit_kwargs=fit_kwargs,
                    starts=starts + lo, stops=stops + lo, sfreq=fs)
    return rec, job, bads


def as_estimation_result(est: dict, recording, job: WindowJob):
    """An :class:`~ecogsteer.workflow.EstimationResult` from stacked chunk arrays."""
    from .workflow import EstimationResult

    has_ci = not np.all(np.isnan(est["alpha_ci"]))
    held = not np.all(np.isnan(est["rel_err_persistence"]))
    settings = {**job.fit_kwargs, "window": job.window, "step": job.step or job.window, "history": job.history}
    return EstimationResult(
        alpha=est["alpha"], A=est["A"], A_plus_diag_alpha=est["A_plus_diag_alpha"],
        alpha_ci=est["alpha_ci"] if has_ci else None, alpha_at_bound=est["alpha_at_bound"], r2=est["r2"],
        r2_overall=est["r2_overall"], rel_err_persistence=est["rel_err_persistence"] if held else None,
        rel_err_var1=est["rel_err_var1"] if held else None, rank=est["rank"], t_start=est["t_start"],
        t_stop=est["t_stop"], x_end=est["x_end"], channels=tuple(recording.channels), sfreq=recording.sfreq,
        bad_channels=dict(recording.bad_channels),
        preprocessing=tuple(job.preprocessing.record(recording.bad_channels)),
        onset=recording.onset, offset=recording.offset, settings=settings, recording=recording.info_summary())


def estimate_pipeline_recordings(p, recordings, out: Path, *, parallel, scheduler, workers, progress,
                                 use_cache, rerun=None) -> dict:
    """The estimate and select stages of a pipeline, for every recording.

    Returns ``{name: {"run", "recording", "estimates", "selected"}}``; writes
    ``estimates.npz``, ``windows.csv`` and ``estimation.json`` to ``out``
    (one recording) or ``out/<name>/`` (a cohort).
    """
    from .selection import select_models
    from .viz import rerun as rrv
    from .workflow import write_estimates

    results = {}
    single = len(recordings) == 1
    prep = preprocessing_from_spec(p.preprocess)
    e = p.estimate
    fit_kwargs = {"estimator": e.estimator, "memory": e.memory, "alpha_max": e.alpha_max,
                  "unknown_inputs": e.unknown_inputs, "ci": e.ci}
    sel = p.select
    pre = tuple(sel.pre_range) if sel.pre_range else sel.pre
    ictal = tuple(sel.ictal_range) if sel.ictal_range else sel.ictal
    for name, spec, recording in recordings:
        rec, job, _ = prepare_job(recording, window=p.windows.length, step=p.windows.step,
                                  history=p.windows.history, preprocessing=prep, fit_kwargs=fit_kwargs,
                                  t_min=spec.t_min, t_max=spec.t_max)
        est = estimate_windows(rec, job, cache_dir=(out / ".cache" / name) if use_cache else None,
                               chunk_windows=p.cohort.chunk_windows, parallel=parallel, scheduler=scheduler,
                               workers=workers, progress=progress, desc=name)
        result = as_estimation_result(est, rec, job)
        files = write_estimates(out if single else out / name, result)
        selected = None
        if rec.onset is not None:
            models = select_models(result, pre=pre, ictal=ictal)
            selected = {}
            for key, m in zip(("pre", "ictal"), models):
                selected[key] = {"alpha": m.alpha, "A": m.A, "t": float(np.mean(m.relative)),
                                 "t_start": m.t_start, "t_stop": m.t_stop, "windows": list(m.windows),
                                 "state": m.x_end * 1e6}  # steering states in µV
        _log_recording(rrv, rerun, rec, est, job)
        estimates = {k: est[k] for k in ("t_start", "t_stop", "alpha", "A", "r2_overall", "reed_radius")}
        estimates.update(channels=list(rec.channels), sfreq=rec.sfreq)
        if result.alpha_ci is not None:
            estimates["alpha_ci"] = result.alpha_ci
        if not np.any(np.isnan(est["long_memory_unstable"])):
            estimates["long_memory_unstable"] = est["long_memory_unstable"]
        info = dict(result.recording, preprocessing=list(result.preprocessing))
        results[name] = {
            "run": {"file": rec.name, "windows": result.n_windows, "channels": list(rec.channels),
                    "bad_channels": dict(rec.bad_channels), "files": [str(f.relative_to(out)) for f in files.values()]},
            "recording": info, "estimates": estimates, "selected": selected,
        }
    return results


def _log_recording(rrv, stream, rec, est, job):
    if stream is None:
        return
    limit = 2_000_000  # samples × channels logged raw; longer recordings are decimated for display
    step = max(1, int(np.ceil(rec.n_samples * rec.n_channels / limit)))
    lo, hi = int(job.starts[0]), int(job.stops[-1])
    data = rec.get_data(lo, hi)[::step]
    rrv.log_signals(stream, data, rec.sfreq / step, list(rec.channels), t0=lo / rec.sfreq)
    rrv.log_estimates(stream, est["t_start"], est["alpha"], est["A"], list(rec.channels), sfreq=rec.sfreq,
                      onset=rec.onset, offset=rec.offset)
    if not np.any(np.isnan(est["long_memory_unstable"])):  # only run per window for small networks
        rrv.log_stability(stream, est["t_start"], est["reed_radius"], est["long_memory_unstable"], sfreq=rec.sfreq)
