"""Per-window estimation at scale: chunks, an on-disk cache, and Dask distributed.

The windows of a recording are cut into chunks of ``chunk_windows``; each
chunk is fitted by :func:`fit_chunk` (which streams its windows from the file
through :func:`ecogsteer.io.windows.iter_windows` and fits each with
:func:`ecogsteer.estimation.window.fit_window`).  Chunks run serially or as tasks on
Dask distributed — a ``LocalCluster`` by default, or an existing scheduler —
and every finished chunk is written to ``DIR/.cache/`` under a key that hashes
everything its result depends on (file identity, channels, bad channels,
preprocessing, window grid, estimator settings, ecogsteer version).  A run
that was interrupted or is repeated loads the finished chunks and computes
only the rest; since each chunk is a deterministic function of its inputs,
serial, parallel and resumed runs give identical arrays.

A worker that dies while it fits a chunk (a local worker process killed by a
signal, a Dask task whose workers died, a Dask scheduler left without
workers) raises :class:`~ecogsteer.errors.WorkerError` naming the recording,
how it died and the windows not fitted; the chunks finished before are cached.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import shutil
import stat
from pathlib import Path

import numpy as np

from .. import __version__
from ..atomic import atomic_write_bytes
from ..errors import OutputError

log = logging.getLogger("ecogsteer.pipeline.batch")

__all__ = ["WindowJob", "fit_chunk", "estimate_windows", "stack_chunks", "prepare_job"]

#: Channels up to which the exact long-memory stability test is run on every window (when all α >= 0).
MAX_CHANNELS_PER_WINDOW_STABILITY = 16

# (no A + diag α: the result forms it from the resolved α and A; 1 GB less per hour of 128 channels)
_FIELDS = ("t_start", "t_stop", "alpha", "A", "alpha_ci", "alpha_at_bound", "r2",
           "r2_overall", "rel_err_persistence", "rel_err_var1", "rank", "x_end", "reed_radius",
           "long_memory_unstable", "alpha_modes", "alpha_mode_deviance", "n_modes", "alpha_ambiguous",
           "rel_err_persistence_channels", "hf_score", "mode_index", "mode_A", "penalty", "penalty_rel",
           "rel_err_linear", "rel_err_uncoupled", "rel_err_linear_channels", "rel_err_uncoupled_channels",
           "rel_err_var1_channels")

#: Fields of a chunk present only with some settings (unknown inputs: ``B``, the input summaries, ``λ``).
_OPTIONAL = ("B", "u_rms", "u_nonzero", "lam", "lasso_penalty")

#: Modes of the profile kept per channel-window (``n_modes`` counts them all).
MAX_MODES = 4


class WindowJob:
    """Everything a chunk needs besides the recording (plain, picklable data).

    ``plan`` is the run's :class:`~ecogsteer.io.windows.WindowPlan`: the chunks
    read their windows from it (:func:`~ecogsteer.io.windows.iter_plan`), so the
    batch and streaming paths share the window bounds, margins and channels.
    """

    def __init__(self, *, window, step, history, plan, fit_kwargs):
        self.window = float(window)
        self.step = None if step is None else float(step)
        self.history = history
        self.plan = plan
        self.fit_kwargs = dict(fit_kwargs)

    @property
    def starts(self) -> np.ndarray:
        return self.plan.starts

    @property
    def stops(self) -> np.ndarray:
        return self.plan.stops

    @property
    def sfreq(self) -> float:
        return self.plan.sfreq

    @property
    def preprocessing(self):
        return self.plan.preprocessing

    @property
    def steps(self) -> tuple:
        return self.plan.steps  # the preprocessing as applied, bad and kept channels included

    def chunks(self, size: int):
        W = self.starts.size
        return [(i, min(i + size, W)) for i in range(0, W, size)]


def two_modes(alpha_modes) -> np.ndarray:
    """Whether a window has a channel with a second mode (``alpha_modes`` ``(…, n, M)`` → ``(…)`` bool).

    Only such a window can take another mode when the branches are resolved
    (:func:`~ecogsteer.estimation.window.resolve_branches`).
    """
    m = np.asarray(alpha_modes, dtype=float)
    if m.shape[-1] < 2:
        return np.zeros(m.shape[:-2], bool)
    return np.isfinite(m[..., 1]).any(axis=-1)


def fit_chunk(recording, job: WindowJob, i0: int, i1: int) -> dict:
    """Fit windows ``i0 … i1−1`` of ``job`` on ``recording``; returns stacked arrays.

    ``reed_radius`` and ``long_memory_unstable`` are NaN for windows with a
    second mode (:func:`two_modes`): they are computed after the branches are resolved.
    """
    from threadpoolctl import threadpool_limits

    from ..errors import EstimationError
    from ..estimation.window import fit_window
    from ..io.recording import RecordingError
    from ..core._radius import reed_radius
    from ..core.model import stability_long_memory
    from ..io.windows import iter_plan

    rows, mode_index, mode_A = [], [], []
    with threadpool_limits(1):
        for w in iter_plan(recording, job.plan, i0, i1):
            try:
                fit = fit_window(w.data, history=w.history, **job.fit_kwargs)
            except EstimationError as exc:
                msg = str(exc)
                if exc.channels:
                    msg += f" (channel(s) {[w.channels[c] for c in exc.channels]})"
                raise RecordingError(f"{recording.name}: window {w.index} ({w.t_start:g} – {w.t_stop:g} s): "
                                     f"{msg}") from None
            n = fit.n
            modes = np.full((n, MAX_MODES), np.nan)
            dev = np.full((n, MAX_MODES), np.nan)
            if fit.alpha_modes is None:  # wavelet: one value
                modes[:, 0], dev[:, 0], n_modes = fit.alpha, 0.0, np.ones(n, int)
            else:
                m = min(MAX_MODES, fit.alpha_modes.shape[1])
                modes[:, :m], dev[:, :m] = fit.alpha_modes[:, :m], fit.alpha_mode_deviance[:, :m]
                n_modes = np.isfinite(fit.alpha_modes).sum(axis=1)
                ch, k = np.nonzero(np.isfinite(fit.alpha_modes[:, 1:m]))
                if ch.size:  # rows of A at the other modes, kept sparse (only ambiguous channels)
                    mode_index.append(np.column_stack([np.full(ch.size, w.index), ch, k + 1]))
                    mode_A.append(fit.alpha_mode_A[ch, k + 1])
            # the exact test needs α >= 0 ((1 − z⁻¹)^α has a pole at z = 1 otherwise); the published
            # wavelet estimate is occasionally negative.  A window with a second mode may take it when
            # the branches are resolved: its verdicts are then computed once, for the chosen modes
            # (pipeline.estimate.as_estimation_result), not here
            two = bool(two_modes(modes))
            lm = (stability_long_memory(fit.alpha, fit.A, locate=False).measure
                  if not two and n <= MAX_CHANNELS_PER_WINDOW_STABILITY and np.all(fit.alpha >= 0) else np.nan)
            reed = np.nan if two else reed_radius(fit.alpha, fit.A)  # (certified, else eigvals)
            rows.append({
                "t_start": w.t_start, "t_stop": w.t_stop, "alpha": fit.alpha, "A": fit.A,
                "alpha_ci": fit.alpha_ci if fit.alpha_ci is not None else np.full((n, 2), np.nan),
                "alpha_at_bound": fit.alpha_at_bound, "r2": fit.r2, "r2_overall": fit.r2_overall,
                "rel_err_persistence": np.nan if fit.rel_err_persistence is None else fit.rel_err_persistence,
                "rel_err_var1": np.nan if fit.rel_err_var1 is None else fit.rel_err_var1,
                "rank": fit.rank, "x_end": w.data[-1], "reed_radius": reed,
                "long_memory_unstable": lm, "alpha_modes": modes, "alpha_mode_deviance": dev,
                "n_modes": n_modes, "alpha_ambiguous": fit.alpha_ambiguous,
                "rel_err_persistence_channels": (np.full(n, np.nan) if fit.rel_err_persistence_channels is None
                                                 else fit.rel_err_persistence_channels),
                "hf_score": fit.hf_score, "penalty": fit.penalty, "penalty_rel": fit.penalty_rel,
                "rel_err_linear": np.nan if fit.rel_err_linear is None else fit.rel_err_linear,
                "rel_err_uncoupled": np.nan if fit.rel_err_uncoupled is None else fit.rel_err_uncoupled,
                **{k: np.full(n, np.nan) if getattr(fit, k) is None else getattr(fit, k)
                   for k in ("rel_err_linear_channels", "rel_err_uncoupled_channels", "rel_err_var1_channels")},
            })
            if fit.lasso_penalty is not None:
                rows[-1]["lasso_penalty"] = fit.lasso_penalty
            if fit.lam is not None:
                rows[-1]["lam"] = fit.lam
            if fit.u is not None:  # unknown inputs: keep B and summaries, not u (as long as the data)
                rows[-1].update(B=fit.B, u_rms=np.sqrt(np.mean(fit.u ** 2, axis=0)),
                                u_nonzero=np.count_nonzero(fit.u) / fit.u.size)
    if len(rows) != i1 - i0:
        raise RuntimeError(f"chunk {i0}-{i1} produced {len(rows)} windows, expected {i1 - i0}")
    out = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    n = out["alpha"].shape[1]
    out["mode_index"] = np.concatenate(mode_index) if mode_index else np.zeros((0, 3), int)
    out["mode_A"] = np.concatenate(mode_A) if mode_A else np.zeros((0, n))
    return out


def stack_chunks(parts: list[dict], consume: bool = False) -> dict:
    """Concatenate chunk results (in window order).

    ``consume``: drop every field from the parts once it is stacked, so that
    the peak memory is the result plus one field, not twice the result.
    """
    out = {}
    for k in list(parts[0]):
        out[k] = np.concatenate([p[k] for p in parts])
        if consume:
            for p in parts:
                del p[k]
    return out


def new_npy(path, shape, dtype) -> int:
    """Create the ``.npy`` file ``path`` for an array of ``shape`` and ``dtype``, its data not yet written.

    The file has its final size (a sparse file: no blocks are written);
    returns the offset of the data.  Fill it with ``seek`` and ``write``.
    """
    dtype = np.dtype(dtype)
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, {"descr": np.lib.format.dtype_to_descr(dtype),
                                                  "fortran_order": False, "shape": tuple(int(s) for s in shape)})
        offset = fh.tell()
        fh.truncate(offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize)
    return offset


class _Spill:
    """Chunk results kept on disk instead of in memory: one ``.npy`` file per field, in window order.

    A field indexed by window (every field but :data:`_SPARSE`) gets its file
    when the first chunk arrives (its header then knows the shape
    ``(W, …)``), and every chunk's rows are written at their offset as the
    chunk finishes, in any order.  The sparse fields (rows of ``A`` at the
    other modes, as many as ambiguous channel-windows) are kept per chunk and
    concatenated in chunk order by :meth:`finish`.  Memory: one chunk.
    """

    def __init__(self, folder, chunks):
        self.folder = Path(folder)
        (self.folder / "sparse").mkdir(parents=True, exist_ok=True)
        self.chunks, self.W = chunks, chunks[-1][1] if chunks else 0
        self.files: dict = {}  # field -> (path, data offset, row shape, dtype)
        self.sparse: dict = {}  # chunk -> {field: (shape, dtype)}

    def add(self, c: int, res: dict) -> None:
        try:
            self._add(c, res)
        except OSError as exc:  # a full disk while the run lasts: one line, as every other write says it
            raise self._error(exc) from None

    def _error(self, exc: OSError):
        from ..atomic import _cause
        from ..errors import OutputError

        return OutputError(f"cannot write the windows' results to {self.folder} (kept on disk while the run "
                           f"lasts): {_cause(exc)}")

    def _add(self, c: int, res: dict) -> None:
        i0, i1 = self.chunks[c]
        if not self.files:
            for k, v in res.items():
                if k not in _SPARSE:
                    self.files[k] = self._create(k, (self.W, *np.shape(v)[1:]), np.asarray(v).dtype)
        if set(res) - set(_SPARSE) != set(self.files):
            raise RuntimeError(f"chunk {i0}-{i1} has fields {sorted(res)}, the first had {sorted(self.files)}")
        for k, (path, offset, row, dtype) in self.files.items():
            v = np.ascontiguousarray(res[k], dtype=dtype)
            if v.shape != (i1 - i0, *row):
                raise RuntimeError(f"chunk {i0}-{i1}: {k} has shape {v.shape}, expected {(i1 - i0, *row)}")
            with open(path, "r+b") as fh:
                fh.seek(offset + i0 * v[:1].nbytes)
                fh.write(v.tobytes())
        np.savez(self.folder / "sparse" / f"{c:06d}.npz", **{k: res[k] for k in _SPARSE})
        self.sparse[c] = {k: (np.shape(res[k]), np.asarray(res[k]).dtype) for k in _SPARSE}

    def _create(self, key, shape, dtype):
        path = self.folder / f"{key}.npy"
        return path, new_npy(path, shape, dtype), tuple(shape[1:]), dtype

    def finish(self) -> dict:
        """The fields as read-only memory maps (:func:`numpy.load` ``mmap_mode="r"``) of their files."""
        try:
            return self._finish()
        except OSError as exc:
            raise self._error(exc) from None

    def _finish(self) -> dict:
        if len(self.sparse) != len(self.chunks):
            raise RuntimeError(f"{len(self.chunks) - len(self.sparse)} chunks never arrived")
        out = {k: np.load(path, mmap_mode="r") for k, (path, *_) in self.files.items()}
        for k in _SPARSE:
            meta = [self.sparse[c][k] for c in range(len(self.chunks))]
            shape, dtype = (sum(m[0][0] for m in meta), *meta[0][0][1:]), meta[0][1]
            path, offset, *_ = self._create(k, shape, dtype)
            with open(path, "r+b") as fh:
                fh.seek(offset)
                for c in range(len(self.chunks)):
                    with np.load(self.folder / "sparse" / f"{c:06d}.npz") as z:
                        fh.write(np.ascontiguousarray(z[k], dtype=dtype).tobytes())
            out[k] = np.load(path, mmap_mode="r")
        shutil.rmtree(self.folder / "sparse", ignore_errors=True)
        return out


def _file_identity(path) -> dict:
    p = Path(path).resolve()
    st = p.stat() if p.is_file() else None
    return {"path": str(p), "size": st.st_size if st else None, "mtime_ns": st.st_mtime_ns if st else None}


def _chunk_key(recording, job: WindowJob, i0: int, i1: int) -> str:
    spec = {
        "version": __version__, "file": _file_identity(recording.path), "channels": list(recording.channels),
        "bads": sorted(recording.bad_channels), "prep": job.preprocessing.describe(), "plan": job.plan.describe(),
        "window": job.window, "step": job.step, "history": job.history, "fit": job.fit_kwargs,
        "starts": job.starts[i0:i1].tolist(), "stops": job.stops[i0:i1].tolist(),
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:32]


_CHECK = "__check__"
# fields every fitted window has finite (others hold NaN by design: no CI, no held-out error …)
_FINITE = ("t_start", "t_stop", "alpha", "A", "x_end")


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).view(np.uint8).tobytes()).hexdigest()


def _save_chunk(path: Path, arrays: dict, key: str | None = None) -> bool:
    """Write a cache entry with its content check (key, and dtype, shape and SHA-256 of every array).

    The cache only saves time: an entry that cannot be written is skipped
    with a warning and the run goes on (returns False).
    """
    key = path.stem if key is None else key
    check = {"key": key, "arrays": {k: [np.asarray(v).dtype.str, list(np.shape(v)), _digest(np.asarray(v))]
                                    for k, v in arrays.items()}}
    buf = io.BytesIO()
    np.savez(buf, **arrays, **{_CHECK: np.frombuffer(json.dumps(check).encode(), np.uint8)})
    try:
        atomic_write_bytes(path, buf.getvalue())
    except OutputError as exc:
        log.warning("cache entry not saved (%s); the run goes on without it", exc)
        return False
    return True


def _expected_shapes(W: int, n: int) -> dict:
    return {"t_start": (W,), "t_stop": (W,), "alpha": (W, n), "A": (W, n, n),
            "alpha_ci": (W, n, 2), "alpha_at_bound": (W, n), "r2": (W, n), "r2_overall": (W,),
            "rel_err_persistence": (W,), "rel_err_var1": (W,), "rank": (W,), "x_end": (W, n),
            "reed_radius": (W,), "long_memory_unstable": (W,), "alpha_modes": (W, n, MAX_MODES),
            "alpha_mode_deviance": (W, n, MAX_MODES), "n_modes": (W, n), "alpha_ambiguous": (W, n),
            "rel_err_persistence_channels": (W, n), "hf_score": (W, n), "penalty": (W,), "penalty_rel": (W,),
            "rel_err_linear": (W,), "rel_err_uncoupled": (W,), "rel_err_linear_channels": (W, n),
            "rel_err_uncoupled_channels": (W, n), "rel_err_var1_channels": (W, n)}


#: Cache arrays not indexed by window (one row per ambiguous channel-window).
_SPARSE = ("mode_index", "mode_A")


def _load_chunk(path: Path, key: str | None = None, windows: int | None = None,
                n: int | None = None) -> tuple[dict | None, str | None]:
    """Read and verify a cache entry: ``(arrays, None)``, or ``(None, why it is not used)``.

    The entry is opened without blocking and must be a regular file of a
    plausible size; its stored key must be ``key``; every array must have the
    recorded dtype, shape and SHA-256, the shapes of ``windows`` windows of
    ``n`` channels, and finite values where a fit always has them.  A missing
    entry gives ``(None, None)``.
    """
    key = path.stem if key is None else key
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"cannot be opened ({exc.strerror})"
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        return None, "not a regular file"
    with os.fdopen(fd, "rb") as fh:
        limit = (1 << 20) + (0 if windows is None or n is None else 64 * windows * (n * n + 8 * n + 16))
        if windows is not None and n is not None and st.st_size > limit:
            return None, "larger than such an entry can be"
        data = fh.read(limit + 1 if windows is not None and n is not None else -1)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except Exception:  # BadZipFile, EOFError, zlib and format errors: a damaged file  # noqa: BLE001
        return None, "unreadable (truncated or damaged)"
    try:
        check = json.loads(out.pop(_CHECK).tobytes())
        recorded = check["arrays"]
        stored_key = check["key"]
    except Exception:  # noqa: BLE001
        return None, "no content check (written by an older version)"
    if stored_key != key:
        return None, "written for other windows or settings (key mismatch)"
    if set(recorded) != set(out) or set(_FIELDS) - set(out):
        return None, "arrays missing"
    for k, v in out.items():
        dtype, shape, digest = recorded[k]
        if v.dtype.str != dtype or list(v.shape) != list(shape) or _digest(v) != digest:
            return None, "checksum mismatch (altered)"
    if windows is not None and n is not None:
        for k, shape in _expected_shapes(windows, n).items():
            if out[k].shape != shape:
                return None, "wrong shapes"
        sparse = {k: out[k] for k in _SPARSE}  # rows of A at the other modes: as many as ambiguous channels
        if (sparse["mode_index"].ndim != 2 or sparse["mode_index"].shape[1] != 3
                or sparse["mode_A"].shape != (sparse["mode_index"].shape[0], n)):
            return None, "wrong shapes"
        if any(v.ndim == 0 or v.dtype.kind not in "biuf" or (k not in _SPARSE and v.shape[0] != windows)
               for k, v in out.items()):
            return None, "wrong shapes"
    if not all(np.all(np.isfinite(out[k])) for k in _FINITE):
        return None, "non-finite values"
    # (entries of older versions held A + diag α)
    return {k: v for k, v in out.items() if k in _FIELDS or k in _OPTIONAL}, None


#: Fewest windows for which ``parallel="auto"`` starts worker processes.
AUTO_DASK_WINDOWS = 256


def estimate_windows(recording, job: WindowJob, *, cache_dir=None, chunk_windows: int = 32,
                     parallel: str = "serial", scheduler: str | None = None, workers: int = 2,
                     progress: bool = True, desc: str = "windows", spill_dir=None) -> dict:
    """Fit every window of ``job`` and return the stacked arrays (see :func:`fit_chunk`).

    Parameters
    ----------
    recording : ecogsteer.io.recording.Recording
        With bad channels already excluded.
    cache_dir : path-like, optional
        Where finished chunks are kept; ``None`` disables the cache.
    parallel : {"serial", "dask", "processes", "auto"}
        ``"processes"``: ``workers`` forked processes (:func:`_run_processes`).
        ``"auto"``: Dask on ``scheduler`` if one is given; else processes when
        ``workers > 1``, at least :data:`AUTO_DASK_WINDOWS` windows remain
        to be fitted and this process may start processes (it is not a
        daemonic pool worker); else serial.
    scheduler : str, optional
        Address of an existing Dask scheduler; otherwise a ``LocalCluster`` of
        ``workers`` single-threaded processes is started for this call.
    spill_dir : path-like, optional
        Keep the results on disk in this folder (created) instead of in
        memory, each chunk written as it finishes (:class:`_Spill`): the
        arrays returned are then read-only memory maps of files there, valid
        while the folder exists.  Memory stays that of a few chunks, however
        long the recording.
    """
    import sys

    from tqdm.auto import tqdm

    from ..safety import check_memory, window_memory

    if job.starts.size:  # before any window is read: one window and its memory must fit
        K = int(np.max(job.stops - job.starts))
        K += K if job.history == "window" else int(round(float(job.history or 0) * job.sfreq))
        check_memory(window_memory(K, recording.n_channels),
                     f"{recording.name}: fitting windows of {K} samples × {recording.n_channels} channels")
    chunks = job.chunks(int(chunk_windows))
    spill = None if spill_dir is None or not chunks else _Spill(spill_dir, chunks)
    parts: list = [None] * len(chunks)
    paths = [None] * len(chunks)
    keys = [None] * len(chunks)
    rejected: dict[str, int] = {}
    if cache_dir is not None:
        cache_dir = Path(cache_dir)
        for c, (i0, i1) in enumerate(chunks):
            keys[c] = _chunk_key(recording, job, i0, i1)
            paths[c] = cache_dir / f"{keys[c]}.npz"
            parts[c], why = _load_chunk(paths[c], keys[c], i1 - i0, recording.n_channels)
            if spill is not None and parts[c] is not None:
                spill.add(c, parts[c])
                parts[c] = True
            if why is not None:
                rejected[why] = rejected.get(why, 0) + 1
    if rejected:
        log.warning("%s: recomputing %d of %d cached chunks that failed their check (%s)", desc,
                    sum(rejected.values()), len(chunks), ", ".join(f"{k}: {v}" for k, v in sorted(rejected.items())))
    todo = [c for c in range(len(chunks)) if parts[c] is None]
    n_cached = len(chunks) - len(todo)
    if n_cached:
        log.info("%s: %d of %d chunks from the cache", desc, n_cached, len(chunks))
    bar = tqdm(total=job.starts.size, desc=desc, unit="window", disable=not (progress and sys.stderr.isatty()),
               leave=False,
               initial=sum(chunks[c][1] - chunks[c][0] for c in range(len(chunks)) if parts[c] is not None))

    def done(c, res):
        if paths[c] is not None:
            _save_chunk(paths[c], res, keys[c])
        if spill is not None:
            spill.add(c, res)
            res = True
        parts[c] = res
        bar.update(chunks[c][1] - chunks[c][0])

    if parallel not in ("serial", "dask", "processes", "auto"):
        raise ValueError(f'parallel must be "serial", "dask", "processes" or "auto", got {parallel!r}')
    if parallel == "auto":
        n_todo = sum(chunks[c][1] - chunks[c][0] for c in todo)
        parallel = ("dask" if scheduler else "processes" if (int(workers) > 1 and n_todo >= AUTO_DASK_WINDOWS
                                                             and can_start_processes()) else "serial")
    try:
        if todo and parallel == "dask":
            _run_dask(recording, job, chunks, todo, done, scheduler, workers)
        elif todo and parallel == "processes":
            _run_processes(recording, job, chunks, todo, done, workers)
        else:
            for c in todo:
                done(c, fit_chunk(recording, job, *chunks[c]))
    finally:
        bar.close()
    return spill.finish() if spill is not None else stack_chunks(parts, consume=True)


_WORKER_STATE: dict = {}


def _process_init(recording, job):
    _WORKER_STATE["args"] = (recording, job)


def _process_chunk(i0, i1):
    recording, job = _WORKER_STATE["args"]
    return fit_chunk(recording, job, i0, i1)


def can_start_processes() -> bool:
    """Whether this process may start worker processes (a daemonic one, e.g. a pool's worker, may not)."""
    import multiprocessing as mp

    return not mp.current_process().daemon


def process_pool(workers: int, initializer=None, initargs=()):
    """A ``ProcessPoolExecutor`` of ``workers`` processes forked from this one (spawned where fork is unavailable).

    Forked workers start with this process's imports and open files; ``initializer(*initargs)`` runs in
    each.  A worker dies on SIGTERM whatever handler this process has (:func:`_worker_start`).
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    return ProcessPoolExecutor(int(workers), mp_context=ctx, initializer=_worker_start,
                               initargs=(initializer, tuple(initargs)))


def _worker_start(initializer, initargs):
    """The start of a pool worker: SIGTERM back to its default action, then ``initializer``.

    The command line's SIGTERM handler raises an exception in the main thread (for its cleanup); in a
    forked worker the pool's loop would catch it and try to send it back, and a worker blocked sending a
    large result then never ends: the pool, broken by another worker's death (SIGKILL), stops the rest
    with SIGTERM and waits for them for ever.
    """
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if initializer is not None:
        initializer(*initargs)


def _run_processes(recording, job, chunks, todo, done, workers):
    """The chunks on ``workers`` forked processes (``concurrent.futures``), results in completion order.

    Forked from this process, the workers start with its imports and its
    opened recording (no pickling, no start-up of a Dask cluster: that took
    longer than the fits of a 10-minute wavelet run); where ``fork`` is not
    available, ``spawn`` (the recording and job pickled once per worker).

    A worker that dies (SIGKILL, the out-of-memory killer) breaks the pool:
    the other workers are stopped, the chunks finished so far stay cached and
    :class:`~ecogsteer.errors.WorkerError` names the recording and the signal.
    """
    from concurrent.futures import as_completed
    from concurrent.futures.process import BrokenProcessPool

    from ..errors import WorkerError

    futs, procs = {}, {}
    try:
        with process_pool(workers, initializer=_process_init, initargs=(recording, job)) as pool:
            futs = {pool.submit(_process_chunk, *chunks[c]): c for c in todo}
            procs = getattr(pool, "_processes", None) or {}  # (private; only to say how a worker died)
            for fut in as_completed(futs):
                res = fut.result()  # (before the pop: a broken one stays among the unfinished)
                done(futs.pop(fut), res)  # popped: a finished future holds its result
    except BrokenProcessPool:
        how = _how_died([getattr(p, "exitcode", None) for p in list(procs.values())])
        raise WorkerError(f"{recording.name}: a worker process {how} while fitting its windows; "
                          f"{_unfinished(chunks, futs.values())}") from None


def _how_died(exitcodes) -> str:
    """``was killed by SIGKILL`` from the exit codes of a broken pool's workers (the others were stopped by
    SIGTERM after the first died)."""
    import signal

    codes = [c for c in exitcodes if c not in (None, 0)]
    first = next((c for c in codes if c != -signal.SIGTERM), codes[0] if codes else None)
    if first is None:
        return "died abruptly"
    if first < 0:
        try:
            return f"was killed by {signal.Signals(-first).name}"
        except ValueError:
            return f"was killed by signal {-first}"
    return f"exited with status {first}"


def _unfinished(chunks, left) -> str:
    """``3 of 10 chunks, windows 32-95, were not fitted (the finished ones are cached)``."""
    left = sorted(left)
    return (f"{len(left)} of {len(chunks)} chunks, windows {chunks[left[0]][0]}-{chunks[left[-1]][1] - 1}, were "
            "not fitted (the finished ones are cached)") if left else "every chunk was fitted"


#: Seconds an existing Dask scheduler may have no worker before the recording's estimate is abandoned
#: (a killed worker without a nanny is not restarted: its tasks would wait for ever).
DASK_NO_WORKER_SECONDS = 60.0
#: Seconds to wait, once a task has failed, for the other tasks a dead worker held to fail too.
DASK_SETTLE_SECONDS = 2.0


def _run_dask(recording, job, chunks, todo, done, scheduler, workers):
    """The chunks as tasks on Dask distributed: a ``LocalCluster`` of ``workers`` processes started for
    this call, or the existing scheduler at ``scheduler``.

    A task whose workers died (``distributed.KilledWorker``: the scheduler gives up after
    ``distributed.scheduler.allowed-failures`` deaths, 3 by default, each time on another worker), or a
    scheduler left without workers for :data:`DASK_NO_WORKER_SECONDS`, raises
    :class:`~ecogsteer.errors.WorkerError` naming the recording and the windows; finished chunks stay cached.
    """
    import time

    import dask
    from distributed import Client, KilledWorker, LocalCluster, wait

    from ..errors import WorkerError

    cluster = None
    with dask.config.set({"distributed.worker.daemon": False}):
        if scheduler:
            try:
                client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise WorkerError(f"{recording.name}: cannot reach the Dask scheduler {scheduler} ({exc})") from None
        else:
            cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None, silence_logs=logging.WARNING)
            client = Client(cluster)
        try:
            where = scheduler or cluster.scheduler_address
            try:
                rec_f, job_f = client.scatter([recording, job], broadcast=True, timeout=DASK_NO_WORKER_SECONDS)
            except TimeoutError:  # ("No valid workers found")
                raise WorkerError(f"{recording.name}: the Dask scheduler {where} has had no worker for "
                                  f"{DASK_NO_WORKER_SECONDS:g} s; none of its windows was fitted") from None
            futs = {client.submit(fit_chunk, rec_f, job_f, *chunks[c], pure=False): c for c in todo}
            alone = None  # since when the scheduler has had no worker
            while futs:
                try:
                    with client.as_current():  # (wait uses the current client: ours, not another in this process)
                        finished = wait(list(futs), timeout=5.0, return_when="FIRST_COMPLETED").done
                except TimeoutError:
                    finished = ()
                if any(f.status == "error" for f in finished):
                    # a dead worker fails every task it held at once: wait for those to arrive too, so that
                    # all of them are named (not whichever came first)
                    try:
                        with client.as_current():
                            wait(list(futs), timeout=DASK_SETTLE_SECONDS, return_when="ALL_COMPLETED")
                    except TimeoutError:
                        pass   # the others are still running: they are not the dead worker's
                    finished = [f for f in futs if f.done()]
                killed = []
                for fut in sorted(finished, key=futs.get):  # in chunk order
                    c = futs.pop(fut)
                    try:
                        res = fut.result()
                    except KilledWorker:
                        killed.append(c)
                        continue
                    done(c, res)  # popped: a finished future holds its result
                    fut.release()
                if killed:
                    spans = ", ".join(f"{chunks[c][0]}-{chunks[c][1] - 1}" for c in killed)
                    raise WorkerError(
                        f"{recording.name}: the Dask workers that fitted windows {spans} died (killed, "
                        "e.g. by SIGKILL or for memory; the scheduler stopped retrying the task after its "
                        f"allowed failures); {_unfinished(chunks, [*killed, *futs.values()])}")
                if not finished:
                    n_workers = len(client.scheduler_info().get("workers", {}))
                    alone = None if n_workers else (alone or time.monotonic())
                    if alone is not None and time.monotonic() - alone > DASK_NO_WORKER_SECONDS:
                        raise WorkerError(
                            f"{recording.name}: the Dask scheduler {where} has had no worker for "
                            f"{DASK_NO_WORKER_SECONDS:g} s; {_unfinished(chunks, futs.values())}")
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


# --------------------------------------------------------------------------- planning


def prepare_job(recording, *, window, step, history, preprocessing, fit_kwargs, t_min=None, t_max=None,
                soz=None):
    """Plan the windows once (:func:`ecogsteer.io.windows.plan_windows`) and wrap the plan as a job.

    The plan is the streaming path's: the same window bounds, history,
    margins, scan range and bad channels (dropped once, for all chunks).

    Returns ``(recording_without_bads, job, bad_channels_dropped)``.
    """
    from ..io.windows import _plan

    plan, rec = _plan(recording, None, None, window=window, step=step, history=history,
                      preprocessing=preprocessing, t_min=t_min, t_max=t_max, soz=soz)
    job = WindowJob(window=window, step=step, history=history, plan=plan, fit_kwargs=fit_kwargs)
    return rec, job, dict(plan.bad_channels)
