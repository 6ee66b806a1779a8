"""Benchmark: DTLFON estimation (issue 5, targets 1–3; issue 14).

Every in-process row is timed twice: **pinned** (``threadpool_limits(1)``)
and **as a user runs it** (no limit, no environment variable: the machine's
default BLAS/FFT threads; the entry points choose their own thread counts).

1. **Unknown inputs** (one pass of the published estimator: Haar α, 20-term
   GL difference, least squares, heuristic ``B``, per-time-step lasso ADMM
   λ = 0.5, refit of ``A``).  Baseline: ``reed_gupta_baseline.reed_gupta_fit``
   (the published per-time-step loop of ``fracOrdUU``); ecogsteer:
   ``fit_window(x, estimator="wavelet", unknown_inputs=True, lam=0.5, ci=False,
   holdout=0)``.  Same data, same process; α, A and u must agree to 1e-9.
   Target ≥ 100× for n = 6, K = 512 and n = 64, K = 2048.
2. **Profile estimator**, one window n = 64, K = 2048: ``profile_alpha``
   (with its likelihood interval and modes/ambiguity flags); target ≤ 25 ms
   on one thread (issue 14), and the same answer as the reference path
   (``_reduced(method="qr")``: Householder triangles): same grid argmin, α
   within the search tolerance, same intervals (within their tolerance), same
   ambiguity flags.  No published profile estimator: no baseline.
   **The default estimator** (issues 20 and 23), one window n = 128, K = 512
   with 512 samples of history, one thread: ``fit_window`` with its defaults
   (coupling ``"auto"``, holdout and skill) ≤ 50 ms, and its ratio to least
   squares; the wavelet estimator's time on the same window is reported.
3. **A whole recording, end to end**: a synthetic 128-channel EDF at 512 Hz,
   1 hour, written once to the temporary directory (minute by minute, reused
   by later runs), is estimated by the command line,
   ``ecogsteer estimate EDF --out DIR --no-progress`` (1-s windows, defaults:
   bad-channel scan, demeaning, intervals, holdout, flags; one worker
   process per CPU from 256 windows on), as a process: wall time, peak memory
   of the process tree (the sum of its PSS, sampled every 0.2 s), the fits (``fit_window`` on a
   sample of the recording's windows with their history, one thread, in one
   process per CPU side by side as the workers run them, scaled to all
   windows on the workers; also in one process alone) and the part outside
   the fits.
   Profile: ≤ 100 s, peak < 2 GB, outside ≤ 15 %; wavelet: ≤ 25 s (issue 23).  A
   10-minute run of each gives the duration curve (``bench_scaling``); with
   ``ECOGSTEER_BENCH_LONG=1`` a 4-hour run too (streaming: the ratio 4 h / 1 h
   and the peak memory).

Run ``python benchmarks/bench_estimation.py [--quick]``.  ``--quick`` (or
``ECOGSTEER_BENCH_QUICK=1``) uses 10 minutes instead of the hour.
"""

from __future__ import annotations

import common  # noqa: F401  (before NumPy)

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from common import Row, best_of, run_times

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from reed_gupta_baseline import reed_gupta_fit  # noqa: E402

from ecogsteer.estimation.profile import profile_alpha  # noqa: E402
from ecogsteer.estimation.window import fit_window  # noqa: E402

#: Synthetic recording: channels, sampling rate (Hz), duration (s) of the full and the quick run.
N_CHANNELS, SFREQ, FULL_S, QUICK_S = 128, 512.0, 3600, 600
#: Targets: the whole hour (issue 23: 100 s profile, 25 s wavelet, on 2 cores), bytes, share outside the fits,
#: one profile window n = 64, K = 2048 (issue 14), one default-estimator window n = 128, K = 512 (issue 23).
PROFILE_TARGET_S, WAVELET_TARGET_S, PEAK_TARGET_B, OUTSIDE_TARGET, WINDOW_TARGET_S = 100.0, 25.0, 2 * 1024**3, 0.15, 0.025
DEFAULT_WINDOW_TARGET_S = 0.050
#: Results of the recording runs, by (estimator, seconds), for bench_scaling's duration curve.
RECORDING_RUNS: dict = {}


def _data(n, K, seed=0):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.standard_normal((K, n)), axis=0) * 0.1 + rng.standard_normal((K, n))


def _max_diff(fit, base):
    a0, A0, u0 = base
    return max(np.abs(fit.alpha - a0).max(), np.abs(fit.A - A0).max(), np.abs(fit.u - u0).max())


# --------------------------------------------------------------------------- target 1


def _pinned_and_default(fn, repeat, warmup=1):
    """Best time of ``fn`` on one pinned BLAS thread and with the machine's defaults (both results)."""
    with threadpool_limits(1):
        t1, r1 = best_of(fn, repeat=repeat, warmup=warmup)
    td, rd = best_of(fn, repeat=repeat, warmup=warmup)
    return t1, td, r1, rd


def _fmt_spread(t):
    return f"min {t.min() * 1e3:.1f} / median {np.median(t) * 1e3:.1f} / max {t.max() * 1e3:.1f} ms"


def bench_unknown_inputs(say):
    rows = []
    for n, K, reps in ((6, 512, 5), (64, 2048, 2)):
        x = _data(n, K)

        def ours():
            return fit_window(x, estimator="wavelet", unknown_inputs=True, ci=False, holdout=0, lam=0.5)

        with threadpool_limits(1):
            t_base, base = best_of(lambda: reed_gupta_fit(x), repeat=reps, warmup=0)
        t_eco, t_def, fit, fit_d = _pinned_and_default(ours, repeat=20, warmup=2)  # warm-up: Numba
        err = max(_max_diff(fit, base), _max_diff(fit_d, base))
        ratio = t_base / t_eco
        say(f"[estimation] unknown inputs n={n}, K={K}: baseline {t_base:.3f} s, ecogsteer "
            f"{t_eco * 1e3:.2f} ms pinned, {t_def * 1e3:.2f} ms default threads, {ratio:.0f}×; "
            f"max |Δα|, |ΔA|, |Δu| = {err:.1e}")
        rows.append(Row(f"unknown inputs (wavelet + lasso) n={n}, K={K}", t_base, t_eco,
                        "≥ 100×, agree 1e-9, default threads ≤ pinned",
                        ratio >= 100 and err <= 1e-9 and t_def <= 1.1 * t_eco + 2e-4,
                        f"max |Δα|,|ΔA|,|Δu| {err:.1e}; baseline best of {reps} (1 thread), ecogsteer best of 20: "
                        f"pinned 1 thread {t_eco * 1e3:.2f} ms, default threads {t_def * 1e3:.2f} ms "
                        f"(ratio {t_base / t_def:.0f}×)"))
    return rows


def _same_as_reference(x):
    """The profile of the fast path vs the reference path (Householder triangles) on one window."""
    from ecogsteer.estimation import profile as E
    from ecogsteer.estimation._basis import _Design

    d = _Design(x, None, None)
    args = (2.5, E._GRID_STEP, E._XTOL, True, 0.95, E._CI_XTOL)
    pf = E._profile(E._reduced(d, 2.5)[0], *args)[0]
    pr = E._profile(E._reduced(d, 2.5, method="qr")[0], *args)[0]
    same_grid = bool(np.array_equal(np.argmin(pf.rss_grid, 0), np.argmin(pr.rss_grid, 0)))
    da = float(np.abs(pf.alpha - pr.alpha).max())
    dci = float(np.abs(pf.ci - pr.ci).max())
    same_flags = bool(np.array_equal(pf.ambiguous, pr.ambiguous) and np.array_equal(pf.at_bound, pr.at_bound))
    ok = same_grid and da <= 2 * E._XTOL and dci <= E._CI_XTOL and same_flags
    return ok, f"grid argmin same: {same_grid}, |Δα| {da:.1e}, |Δci| {dci:.1e}, ambiguity/bound flags same: {same_flags}"


def bench_profile(say):
    x = _data(64, 2048, seed=1)
    from ecogsteer.estimation import profile as estimation

    with threadpool_limits(1):
        estimation._kernel_basis.cache_clear()
        estimation._kernel_basis_fft.cache_clear()
        t = time.perf_counter()
        profile_alpha(x)
        cold = time.perf_counter() - t  # includes the GL kernel basis (cached afterwards)
        spread = np.array(run_times(lambda: profile_alpha(x), runs=9))
        t_fit, _ = best_of(lambda: fit_window(x, holdout=0), repeat=5, warmup=1)
        ok_ref, ref_note = _same_as_reference(x)
    t_prof, t_def, res, res_d = _pinned_and_default(lambda: profile_alpha(x), repeat=7)
    t_prof = min(t_prof, spread.min())
    same = bool(np.array_equal(res.alpha, res_d.alpha) and np.array_equal(res.ci, res_d.ci))
    say(f"[estimation] profile n=64, K=2048: profile_alpha (interval, modes) {t_prof * 1e3:.1f} ms pinned "
        f"({_fmt_spread(spread)}), {t_def * 1e3:.1f} ms default threads (same α: {same}); first call "
        f"{cold * 1e3:.1f} ms; fit_window(holdout=0) {t_fit * 1e3:.1f} ms; vs reference: {ref_note}")
    ok = t_prof <= WINDOW_TARGET_S and ok_ref and same and t_def <= 1.1 * t_prof + 1e-3
    return [Row("profile estimator, one window n=64, K=2048", None, t_prof,
                "≤ 25 ms (1 thread), = reference, default ≤ pinned", ok,
                f"profile_alpha with interval and modes; pinned 1 thread {_fmt_spread(spread)} (9 runs); "
                f"default threads {t_def * 1e3:.0f} ms (same α and intervals: {same}); vs reference path: "
                f"{ref_note}; first call {cold * 1e3:.0f} ms; fit_window(holdout=0) {t_fit * 1e3:.0f} ms (1 thread); "
                f"load average {os.getloadavg()[0]:.1f}")]


def bench_coupling(say):
    """Issue 20: the default estimator with the new coupling against least squares, n = 128, K = 512, 1 thread.

    Interleaved runs of the two on the same window (512 samples and 512 of history): the default
    (``coupling="auto"``: the uncoupled profile, the forward validation of the ridge path, α profiled under
    the penalty, the held-out skill against four predictors) and least squares (``coupling="ls"``) with the same
    held-out skill; and the same pair without the held-out part (the coupling's own cost).
    """
    x = np.random.default_rng(7).standard_normal((1024, 128)).cumsum(axis=0)
    hist, win = x[:512], x[512:]
    times = {k: [] for k in ("auto", "ls", "auto0", "ls0", "wavelet")}
    kw = {"auto": dict(coupling="auto"), "ls": dict(coupling="ls"),
          "auto0": dict(coupling="auto", holdout=0), "ls0": dict(coupling="ls", holdout=0),
          "wavelet": dict(estimator="wavelet")}
    with threadpool_limits(1):
        for k in kw:
            fit_window(win, history=hist, **kw[k])  # warm-up
        for _ in range(9):
            for k in kw:
                t = time.perf_counter()
                fit_window(win, history=hist, **kw[k])
                times[k].append(time.perf_counter() - t)
    med = {k: float(np.median(v)) for k, v in times.items()}
    r, r0 = med["auto"] / med["ls"], med["auto0"] / med["ls0"]
    say(f"[estimation] default estimator n=128, K=512 (1 thread): auto {med['auto'] * 1e3:.1f} ms, least squares "
        f"{med['ls'] * 1e3:.1f} ms ({r:.2f}x); without the held-out skill {med['auto0'] * 1e3:.1f} vs "
        f"{med['ls0'] * 1e3:.1f} ms ({r0:.2f}x)")
    return [Row("default estimator with the new coupling, n=128, K=512 (issue 20)", med["ls"], med["auto"],
                "≤ 1.3 × the least-squares profile fit", r <= 1.3,
                f"medians of 9 interleaved runs, 1 thread: auto {_fmt_spread(np.array(times['auto']))}, least squares "
                f"{_fmt_spread(np.array(times['ls']))} (both with the held-out skill against persistence, linear "
                f"extrapolation, the uncoupled model and a ridge VAR(1)); without the held-out part "
                f"{med['auto0'] * 1e3:.0f} vs {med['ls0'] * 1e3:.0f} ms ({r0:.2f}x); load average "
                f"{os.getloadavg()[0]:.1f}"),
            Row("default estimator, one window n=128, K=512 (issue 23)", None, med["auto"],
                f"≤ {DEFAULT_WINDOW_TARGET_S * 1e3:.0f} ms (1 thread)", med["auto"] <= DEFAULT_WINDOW_TARGET_S,
                f"fit_window defaults (profile orders with interval and modes, coupling auto, holdout 0.2 with the "
                f"skill against four predictors), 512 samples of history; median of 9 interleaved runs, 1 thread "
                f"({_fmt_spread(np.array(times['auto']))}); the wavelet estimator with its defaults on the same window "
                f"{med['wavelet'] * 1e3:.1f} ms ({_fmt_spread(np.array(times['wavelet']))}); load average "
                f"{os.getloadavg()[0]:.1f}")]


# --------------------------------------------------------------------------- target 3


def _synthetic_minutes(seconds, n_channels, sfreq, seed):
    """The synthetic signal of :func:`synthetic_edf`, one minute at a time (float32, µV, channel-major)."""
    from scipy.signal import lfilter

    K = int(seconds * sfreq)
    rng = np.random.default_rng(seed)
    mix = np.eye(n_channels) + 0.1 * rng.standard_normal((n_channels, n_channels)) / np.sqrt(n_channels)
    freq = rng.uniform(0.3, 3.0, (n_channels, 3, 1))
    phase = rng.uniform(0, 2 * np.pi, (n_channels, 3, 1))
    amp = rng.uniform(100.0, 300.0, (n_channels, 3, 1))
    step = int(60 * sfreq)
    zi = np.zeros((n_channels, 2))
    r = 0.999
    for k0 in range(0, K, step):  # one minute at a time
        m = min(step, K - k0)
        e = rng.standard_normal((2, n_channels, m))
        slow, zi = lfilter([1.0], [1.0, -2 * r, r * r], e[0], axis=1, zi=zi)
        t = (k0 + np.arange(m)) / sfreq
        waves = (amp * np.sin(2 * np.pi * freq * t + phase)).sum(axis=1)
        yield (mix @ (0.05 * slow + waves + 3.0 * e[1])).astype(np.float32)  # µV


def _edf_field(values, width):
    out = b""
    for v in values:
        s = v if isinstance(v, str) else (f"{v:.6g}" if isinstance(v, float) else str(v))
        if len(s) > width:
            raise ValueError(f"EDF field {s!r} wider than {width}")
        out += s.ljust(width).encode("ascii")
    return out


def synthetic_edf(seconds: int, n_channels: int = N_CHANNELS, sfreq: float = SFREQ, seed: int = 0) -> Path:
    """A synthetic ECoG-like EDF in the temporary directory (written once, then reused).

    Every channel is a slow second-order autoregression (double root 0.999:
    like an integrated random walk within a 1-s window), plus three slow
    sinusoids (0.3–3 Hz, random phases) and white noise, mixed across channels
    by ``I + 0.1 G/√n`` (``G`` Gaussian), in µV.  The slow components keep the
    published Haar orders of every window positive: on windows without them
    they are occasionally negative, which the per-window stability test of
    ``ecogsteer.pipeline.batch`` rejects.  Written as plain EDF (16-bit, 1-s records)
    one minute at a time, so that a recording longer than memory can be made:
    a first pass finds each channel's physical range, a second (same seed)
    writes; renamed into place when complete.
    """
    folder = Path(tempfile.gettempdir()) / "ecogsteer-bench"
    folder.mkdir(exist_ok=True)
    path = folder / f"synthetic_v4_{n_channels}ch_{int(sfreq)}Hz_{seconds}s_seed{seed}.edf"
    if path.exists():
        return path
    spr = int(sfreq)  # samples per 1-s record
    if spr != sfreq or seconds != int(seconds):
        raise ValueError("synthetic_edf: whole seconds and an integer sampling rate")
    lim = np.zeros(n_channels)
    for block in _synthetic_minutes(seconds, n_channels, sfreq, seed):
        lim = np.maximum(lim, np.abs(block).max(axis=1))
    lim = np.ceil(lim * 1.01 + 1.0)
    ns = n_channels
    head = (_edf_field(["0"], 8) + _edf_field(["X X X X"], 80) + _edf_field(["Startdate X X X X"], 80)
            + _edf_field(["01.01.25", "00.00.00", str(256 * (ns + 1))], 8) + _edf_field([""], 44)
            + _edf_field([str(int(seconds)), "1"], 8) + _edf_field([str(ns)], 4))
    sig = (_edf_field([f"ECOG{c + 1:03d}" for c in range(ns)], 16) + _edf_field([""] * ns, 80)
           + _edf_field(["uV"] * ns, 8) + _edf_field([f"{-v:.0f}" for v in lim], 8)
           + _edf_field([f"{v:.0f}" for v in lim], 8) + _edf_field(["-32768"] * ns, 8)
           + _edf_field(["32767"] * ns, 8) + _edf_field([""] * ns, 80) + _edf_field([str(spr)] * ns, 8)
           + _edf_field([""] * ns, 32))
    tmp = path.with_suffix(".part.edf")
    scale = 65535.0 / (2 * lim[:, None])
    with open(tmp, "wb") as f:
        f.write(head + sig)
        for block in _synthetic_minutes(seconds, n_channels, sfreq, seed):
            d = np.clip(np.round((block + lim[:, None]) * scale - 32768.0), -32768, 32767).astype("<i2")
            n_rec = d.shape[1] // spr
            f.write(d.reshape(ns, n_rec, spr).transpose(1, 0, 2).tobytes())
    os.replace(tmp, path)
    return path


def _smaps_rollup(pid: int) -> dict | None:
    """``/proc/PID/smaps_rollup`` in bytes (Linux ≥ 4.14), or None."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            return {k: int(v.split()[0]) * 1024 for k, v in (ln.split(":", 1) for ln in fh if ":" in ln and
                                                             ln.split(":", 1)[1].strip().endswith("kB"))}
    except (OSError, ValueError):
        return None


def _tree_memory(proc) -> tuple[int, int, int]:
    """Memory of the process tree: ``(Σ PSS, Σ PSS of anonymous pages, Σ RSS)`` in bytes.

    PSS (proportional set size) counts a page shared by k processes as 1/k
    in each, so the sum is the memory the tree holds: forked workers share
    their parent's pages copy-on-write, and a sum of RSS would count those
    once per process.  "Anonymous" leaves out the file-backed pages (the
    memory-mapped result files and the page cache of the recording, which
    the kernel may drop at any time).  Without ``smaps_rollup``: RSS and
    ``rss − shared`` per process.
    """
    total = anon = rss = 0
    for p in [proc, *proc.children(recursive=True)]:
        try:
            m = p.memory_info()
        except Exception:  # the process ended meanwhile
            continue
        r = _smaps_rollup(p.pid)
        rss += m.rss
        if r is not None and "Pss" in r and "Pss_Anon" in r:
            total += r["Pss"]
            anon += r["Pss_Anon"]
        else:
            total += m.rss
            anon += m.rss - getattr(m, "shared", 0)
    return total, anon, rss


def cli_estimate(path, estimator, extra=()):
    """``ecogsteer estimate`` on ``path`` as a process (no thread variables set): seconds, peak bytes, windows."""
    import shutil

    import psutil

    out = Path(tempfile.mkdtemp(prefix="ecogsteer-bench-est-"))
    cmd = [sys.executable, "-m", "ecogsteer.cli", "estimate", str(path), "--out", str(out / "res"),
           "--estimator", estimator, "--no-progress", *extra]
    # as a user runs it: no thread variables, and Python's bytecode cache on (this session's
    # PYTHONDONTWRITEBYTECODE=1 would recompile every module of ecogsteer in every process)
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS") and k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(HERE.parent) + os.pathsep + env.get("PYTHONPATH", "")
    t = time.perf_counter()
    proc = psutil.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    peak = peak_anon = peak_rss = 0
    while proc.poll() is None:
        pss, anon, rss = _tree_memory(proc)
        peak, peak_anon, peak_rss = max(peak, pss), max(peak_anon, anon), max(peak_rss, rss)
        time.sleep(0.2)
    dt = time.perf_counter() - t
    err = proc.stderr.read().decode(errors="replace")
    load = os.getloadavg()[0]
    windows = None
    try:
        if proc.returncode == 0:
            with np.load(out / "res" / "estimates.npz") as z:
                windows = int(z["alpha"].shape[0])
                finite = bool(np.all(np.isfinite(z["alpha"])))
    finally:
        shutil.rmtree(out, ignore_errors=True)
    if proc.returncode != 0:
        raise RuntimeError(f"ecogsteer estimate ({estimator}) failed:\n{err[-3000:]}")
    return {"seconds": dt, "peak_bytes": peak, "peak_anon_bytes": peak_anon, "peak_rss_bytes": peak_rss,
            "windows": windows, "finite": finite, "load_average": load}


def fits_alone(path, estimator, n_windows=48, unknown_inputs=False, first=0, start_at=None):
    """Mean seconds of ``fit_window`` per window, on the recording's own windows and history (1 thread).

    Windows ``first … first + n_windows − 1`` of the recording's first minutes
    (the first of them is a warm-up, not counted); with ``start_at`` (a
    ``time.time()``), the counted fits wait for that moment.
    """
    from ecogsteer.pipeline.batch import prepare_job
    from ecogsteer.io.recording import read_recording
    from ecogsteer.preprocessing.preprocess import Preprocessing
    from ecogsteer.io.windows import iter_plan

    rec = read_recording(path)
    kw = {"estimator": estimator, "unknown_inputs": unknown_inputs}
    used, job, _ = prepare_job(rec, window=1.0, step=None, history="window", preprocessing=Preprocessing(),
                               fit_kwargs=kw, t_min=None, t_max=float(first + n_windows + 2))
    times = []
    with threadpool_limits(1):
        for w in iter_plan(used, job.plan, first, min(first + n_windows, job.starts.size)):
            t = time.perf_counter()
            fit_window(w.data, history=w.history, **kw)
            times.append(time.perf_counter() - t)
            if start_at is not None and len(times) == 1:
                time.sleep(max(0.0, start_at - time.time()))
    return float(np.mean(times[1:]))  # the first includes the kernel basis


def fits_side_by_side(path, estimator, workers, n_windows=48):
    """Mean seconds of ``fit_window`` per window with ``workers`` processes fitting at once (1 thread each).

    The fits as the command line runs them: one worker process per CPU, side
    by side, sharing the memory bandwidth and caches (each process fits its
    the same ``n_windows`` windows as :func:`fits_alone`).  The mean over
    the processes of their per-window means.
    """
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing as mp

    start_at = time.time() + 10.0  # every process started, its windows read and its first fit done
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        futs = [pool.submit(fits_alone, path, estimator, n_windows, False, 0, start_at) for _ in range(workers)]
        return float(np.mean([f.result() for f in futs]))


def fits_per_window(path, estimator, workers, repeats=3):
    """Per-window fit times alone and side by side, ``repeats`` of each interleaved: medians and (min, max).

    Interleaved, so that a slow spell of the shared machine does not fall on one of the two only.
    """
    alone, sbs = [], []
    for _ in range(repeats):
        alone.append(fits_alone(path, estimator))
        sbs.append(fits_side_by_side(path, estimator, workers) if workers > 1 else alone[-1])
    return (float(np.median(alone)), float(np.median(sbs)), (min(alone), max(alone)), (min(sbs), max(sbs)))


def reference_on_recording(path, n_windows=20):
    """Fast vs reference profile path on the recording's first windows (with their history)."""
    from ecogsteer.estimation import profile as E
    from ecogsteer.estimation._basis import _Design
    from ecogsteer.pipeline.batch import prepare_job
    from ecogsteer.io.recording import read_recording
    from ecogsteer.preprocessing.preprocess import Preprocessing
    from ecogsteer.io.windows import iter_plan

    rec = read_recording(path)
    used, job, _ = prepare_job(rec, window=1.0, step=None, history="window", preprocessing=Preprocessing(),
                               fit_kwargs={}, t_min=None, t_max=float(n_windows + 2))
    args = (2.5, E._GRID_STEP, E._XTOL, True, 0.95, E._CI_XTOL)
    tot = grid = d_alpha = d_ci = d_flags = 0
    max_da = 0.0
    with threadpool_limits(1):
        for w in iter_plan(used, job.plan, 0, n_windows):
            d = _Design(w.data, w.history, None)
            pf = E._profile(E._reduced(d, 2.5)[0], *args)[0]
            pr = E._profile(E._reduced(d, 2.5, method="qr")[0], *args)[0]
            tot += d.n
            grid += int((np.argmin(pf.rss_grid, 0) != np.argmin(pr.rss_grid, 0)).sum())
            da = np.abs(pf.alpha - pr.alpha)
            max_da = max(max_da, float(da.max()))
            d_alpha += int((da > 2 * E._XTOL).sum())
            d_ci += int((np.abs(pf.ci - pr.ci) > E._CI_XTOL).any(axis=1).sum())
            d_flags += int((pf.ambiguous != pr.ambiguous).sum() + (pf.at_bound != pr.at_bound).sum())
    ok = d_alpha == 0 and d_ci == 0 and d_flags == 0
    return ok, (f"fast vs reference path on {tot} channel-windows of the recording: α differs (> 2·xtol) in "
                f"{d_alpha} (max |Δα| {max_da:.1e}), intervals in {d_ci}, ambiguity/bound flags in {d_flags}; "
                f"grid argmin differs in {grid} (grid points tied to rounding; the refined α is the same)")


def bench_recording(say, quick: bool):
    seconds = QUICK_S if quick else FULL_S
    long_run = os.environ.get("ECOGSTEER_BENCH_LONG", "") not in ("", "0")
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    durations = sorted({QUICK_S, seconds} | ({4 * FULL_S} if long_run else set()))
    rows = []
    per_win, per_win_sbs = {}, {}
    for est in ("profile", "wavelet"):
        per_win[est] = None
        for dur in durations:
            t = time.perf_counter()
            path = synthetic_edf(dur)
            say(f"[estimation] synthetic EDF {N_CHANNELS} ch × {int(dur * SFREQ):,} samples at {SFREQ:g} Hz "
                f"({path.stat().st_size / 1e6:.0f} MB, {time.perf_counter() - t:.0f} s to write or find)")
            if per_win[est] is None:
                per_win[est], per_win_sbs[est], sp_alone, sp_sbs = fits_per_window(path, est, cpus)
                say(f"[estimation] fits {est}, 3 interleaved runs of 47 windows: alone {per_win[est] * 1e3:.1f} ms "
                    f"(min {sp_alone[0] * 1e3:.1f}, max {sp_alone[1] * 1e3:.1f}), side by side on {cpus} processes "
                    f"{per_win_sbs[est] * 1e3:.1f} ms (min {sp_sbs[0] * 1e3:.1f}, max {sp_sbs[1] * 1e3:.1f})")
                if est == "profile":
                    ref_ok, ref_note = reference_on_recording(path)
                    say(f"[estimation] {ref_note}")
            r = cli_estimate(path, est)
            # the fits as the workers run them: one process per CPU side by side (they share the memory
            # bandwidth and the caches, so each is slower than one alone)
            fits = per_win_sbs[est] * r["windows"] / cpus
            r["fits_s"], r["outside"] = fits, max(0.0, 1.0 - fits / r["seconds"])
            r["outside_alone"] = max(0.0, 1.0 - per_win[est] * r["windows"] / cpus / r["seconds"])
            RECORDING_RUNS[est, dur] = r
            say(f"[estimation] recording {dur / 60:g} min, {est}: {r['windows']} windows in {r['seconds']:.1f} s "
                f"(ecogsteer estimate, {cpus} CPUs); peak {r['peak_bytes'] / 1e9:.2f} GB (process tree, PSS; "
                f"{r['peak_anon_bytes'] / 1e9:.2f} GB not file-backed; Σ RSS {r['peak_rss_bytes'] / 1e9:.2f} GB); "
                f"fits {per_win_sbs[est] * 1e3:.1f} ms/window "
                f"side by side on {cpus} processes ({per_win[est] * 1e3:.1f} ms alone) → {fits:.1f} s, outside the "
                f"fits {100 * r['outside']:.0f} % ({100 * r['outside_alone']:.0f} % against one process alone); "
                f"load average {r['load_average']:.1f}")
        r = RECORDING_RUNS[est, seconds]
        target = PROFILE_TARGET_S if est == "profile" else WAVELET_TARGET_S
        scale = FULL_S / seconds
        t_hour = r["seconds"] * scale
        ok = (t_hour <= target and r["peak_bytes"] < PEAK_TARGET_B and r["finite"]
              and (est != "profile" or (r["outside"] <= OUTSIDE_TARGET and ref_ok)))
        what = "1 h" if not quick else f"{seconds // 60} min ×{scale:g}"
        note = (f"{r['windows']} windows of 1 s, {N_CHANNELS} ch, `ecogsteer estimate` as a process ({cpus} CPUs, "
                f"default threads); peak {r['peak_bytes'] / 1e9:.2f} GB (PSS of the process tree; Σ RSS "
                f"{r['peak_rss_bytes'] / 1e9:.2f} GB); fits {per_win_sbs[est] * 1e3:.1f} ms per window side by "
                f"side on {cpus} processes (1 thread each, median of 3; {per_win[est] * 1e3:.1f} ms alone) → "
                f"{r['fits_s']:.0f} s; outside the fits {100 * r['outside']:.0f} % ("
                f"{100 * r['outside_alone']:.0f} % against one process alone); "
                f"{'measured' if not quick else f'EXTRAPOLATED ×{scale:g}'}; load average {r['load_average']:.1f}")
        if est == "profile":
            note += "; " + ref_note
        if long_run and (est, 4 * FULL_S) in RECORDING_RUNS:
            r4 = RECORDING_RUNS[est, 4 * FULL_S]
            note += (f"; 4 h: {r4['seconds']:.0f} s, ratio 4 h / 1 h {r4['seconds'] / r['seconds']:.2f} "
                     f"(linear: 4), peak {r4['peak_bytes'] / 1e9:.2f} GB (1 h: {r['peak_bytes'] / 1e9:.2f} GB)")
        tgt = (f"≤ {target:g} s, peak < 2 GB" + (", outside fits ≤ 15 %" if est == "profile" else ""))
        rows.append(Row(f"recording 128 ch × 1 h ({what}), {est}, end to end", None, t_hour, tgt, ok, note))
        if long_run and (est, 4 * FULL_S) in RECORDING_RUNS and not quick:
            r4 = RECORDING_RUNS[est, 4 * FULL_S]
            ratio = r4["seconds"] / r["seconds"]
            rows.append(Row(f"streaming 128 ch × 4 h vs 1 h, {est}", None, r4["seconds"],
                            "peak < 2 GB, cost linear (4 h / 1 h ≤ 4.4)",
                            r4["peak_bytes"] < PEAK_TARGET_B and ratio <= 4.4 and r4["finite"],
                            f"ratio 4 h / 1 h {ratio:.2f}; peak 1 h {r['peak_bytes'] / 1e9:.2f} GB, 4 h "
                            f"{r4['peak_bytes'] / 1e9:.2f} GB (not file-backed: {r['peak_anon_bytes'] / 1e9:.2f}, "
                            f"{r4['peak_anon_bytes'] / 1e9:.2f} GB); load average {r4['load_average']:.1f}"))
    return rows


def run(verbose=True, quick=None):
    if quick is None:
        quick = "--quick" in sys.argv or os.environ.get("ECOGSTEER_BENCH_QUICK", "") not in ("", "0")
    say = print if verbose else (lambda *a, **k: None)
    return bench_unknown_inputs(say) + bench_profile(say) + bench_coupling(say) + bench_recording(say, quick)


if __name__ == "__main__":
    from common import table

    rows = run()
    print(table(rows))
    print("\n".join(f"- {r.name}: {r.note}" for r in rows if r.note))
