"""Benchmark: the double-double verification that runs inside every ``steer`` (issue 9).

Baseline: the NumPy reference engine of :func:`ecogsteer.core.verify.simulate_dd`
(pairwise double-double sums, vectorised over lags and channels) on the same
input; ecogsteer: the compiled kernel (Numba, blocked over time).  Both must
agree to 1e-28 of the state's size.  The whole ``steer`` (design, then the
verification, amplification probes and status) is timed too, since the
design targets (n = p = 128, T = 1000 ≤ 1 s; n = 32, T = 10,000 ≤ 30 s)
include the check.

Run ``python benchmarks/bench_verify.py`` (``--cli``: the ``ecogsteer steer`` process rows only).
"""

from __future__ import annotations

import common  # noqa: F401  (before NumPy)

import time

import numpy as np
from threadpoolctl import threadpool_limits

from bench_steering import stable_network
from common import Row, best_of
from ecogsteer.core.design import steer
from ecogsteer.core.problem import SteeringProblem
from ecogsteer.core.verify import amplification, simulate_dd


def _agree(a, b):
    scale = np.abs(a.x_hi).max()
    return float(np.abs((a.x_hi - b.x_hi) + (a.x_lo - b.x_lo)).max() / scale)


def run(verbose=True):
    say = print if verbose else (lambda *a, **k: None)
    rows = []
    for n, T, T_base, target_s in ((128, 1000, 1000, 1.0), (32, 10_000, 1000, 30.0)):
        net, x0, xd, _ = stable_network(n, n, seed=0 if n == 128 else 1)
        pr = SteeringProblem(net, net.alpha, net.A, x0, xd, T)
        with threadpool_limits(1):
            simulate_dd(net, x0, np.zeros((4, n)))                     # compile / load the kernel
            t_steer, res = best_of(lambda: steer(pr), repeat=2 if n == 128 else 1, warmup=1 if n == 128 else 0)
            u = res.u
            t_dd, fast = best_of(lambda: simulate_dd(net, x0, u), repeat=2, warmup=0)
            t_amp, _ = best_of(lambda: amplification(net, T), repeat=2, warmup=0)
            t0, ref = best_of(lambda: simulate_dd(net, x0, u[:T_base], engine="numpy"), repeat=1, warmup=0)
            short = simulate_dd(net, x0, u[:T_base])
        agree = _agree(short, ref)
        t_base = t0 * (T / T_base) ** 2
        s = res.summary
        extra = "" if T == T_base else f"; baseline EXTRAPOLATED (T²) from T={T_base}"
        say(f"[verify] n = {n}, T = {T}: compiled double-double replay {t_dd:.3f} s, amplification probes "
            f"{t_amp:.3f} s; NumPy reference {t_base:.1f} s{extra}; agree {agree:.1e}; whole steer {t_steer:.2f} s "
            f"(status {s['status']}, verified error {s['final_error_relative']:.1e}, replay accuracy "
            f"{s['verification']['accuracy_relative']:.0e})")
        rows.append(Row(f"double-double verification n=p={n}, T={T:,}", t_base, t_dd, "agree 1e-28", agree <= 1e-28,
                        f"compiled vs NumPy reference, agree {agree:.1e}{extra}; probes {t_amp:.3f} s"))
        rows.append(Row(f"steer incl. verification n=p={n}, T={T:,}", None, t_steer, f"≤ {target_s:g} s",
                        t_steer <= target_s,
                        f"design + double-double replay + probes + status; status {s['status']}, "
                        f"verified error {s['final_error_relative']:.1e}; 1 BLAS thread"))
    rows.extend(cli_steer(say))
    return rows


def cli_steer(say, runs=3):
    """``ecogsteer steer`` on n = p = 128, T = 1000 as a process vs the straightforward recursion (issue 23).

    As a user runs it (no thread variables; the problem's arrays in an
    ``.npz`` beside its TOML, as ``write_problem`` writes problems above 16
    channels): the wall time of ``python -m ecogsteer.cli steer PROBLEM --out
    DIR`` (start-up, imports, reading, design, verification, writing).  The
    baseline is the design by the straightforward recursion of Theorem 4
    (:func:`bench_steering.baseline_blocks`, then the same solve), in this
    process, with its imports already paid and one BLAS thread (its fastest
    setting: with two, its many small products contend): the ratio is
    conservative.  Also
    timed: the same process on the problem written inline (numbers as TOML
    text), ``steer`` in-process, the start-up on a missing file and the bare
    ``python -c pass``.
    """
    import os
    import shutil
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from bench_steering import baseline_blocks
    from ecogsteer.core.problem import write_problem
    from ecogsteer.core.reachability import min_energy_input

    net, x0, xd, _ = stable_network(128, 128, seed=0)
    T = 1000
    pr = SteeringProblem(net, net.alpha, net.A, x0, xd, T)
    tmp = Path(tempfile.mkdtemp(prefix="ecogsteer-bench-steer-"))
    # as a user runs it: no thread variables, and Python's bytecode cache on (this session's
    # PYTHONDONTWRITEBYTECODE=1 would recompile every module of ecogsteer in every process)
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS") and k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    try:
        prob = write_problem(tmp / "problem.toml", pr)                   # arrays in problem.npz
        inline = write_problem(tmp / "inline.toml", pr, arrays=False)   # every number as TOML text

        def proc(args, check=True):
            t = time.perf_counter()
            subprocess.run([sys.executable, *args], check=check, capture_output=True, env=env, cwd=tmp)
            return time.perf_counter() - t

        t_bare = min(proc(["-c", "pass"]) for _ in range(3))
        t_missing = np.array([proc(["-m", "ecogsteer.cli", "steer", str(tmp / "missing.toml"), "--out",
                                    str(tmp / "m")], check=False) for _ in range(5)])
        proc(["-m", "ecogsteer.cli", "steer", str(prob), "--out", str(tmp / "warm")])  # Numba's cache, page cache
        t_cli, t_inline = [], []
        for i in range(runs):  # in turn, so that a drift of the machine's speed hits both
            t_cli.append(proc(["-m", "ecogsteer.cli", "steer", str(prob), "--out", str(tmp / f"o{i}")]))
            t_inline.append(proc(["-m", "ecogsteer.cli", "steer", str(inline), "--out", str(tmp / f"i{i}")]))
        t_cli, t_inline = np.array(t_cli), np.array(t_inline)
        steer(pr)  # warm-up: Numba loads the cached kernels once per process
        t_in = np.array([best_of(lambda: steer(pr), repeat=1, warmup=0)[0] for _ in range(runs)])
        loop = net.loop()
        with threadpool_limits(1):  # the recursion's fastest setting here (many small products: threads only
            t_base = np.array([best_of(lambda: min_energy_input(loop, x0, xd, T, H=baseline_blocks(net, T)),
                                       repeat=1, warmup=0)[0] for _ in range(2)])  # contend), as bench_steering
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    ratio = float(np.median(t_base) / np.median(t_cli))
    load = os.getloadavg()[0]
    say(f"[verify] ecogsteer steer n=p=128, T=1000 as a process: {np.median(t_cli):.2f} s (min {t_cli.min():.2f}, "
        f"max {t_cli.max():.2f}); problem inline as TOML {np.median(t_inline):.2f} s; steer in-process "
        f"{np.median(t_in):.2f} s; straightforward recursion {np.median(t_base):.2f} s (ratio {ratio:.2f}); "
        f"missing file {np.median(t_missing):.3f} s (max {t_missing.max():.3f}); python start-up {t_bare:.3f} s; "
        f"load average {load:.1f}")
    return [
        Row("ecogsteer steer as a process n=p=128, T=1,000", float(np.median(t_base)), float(np.median(t_cli)),
            "≥ 4× the straightforward recursion", ratio >= 4,
            f"median of {runs} (min {t_cli.min():.2f}, max {t_cli.max():.2f} s) after one warm-up run, arrays in "
            f"problem.npz; inline TOML {np.median(t_inline):.2f} s (min {t_inline.min():.2f}, max "
            f"{t_inline.max():.2f}); steer() in-process {np.median(t_in):.2f} s; baseline: the recursion and the "
            f"same solve in this process, 1 BLAS thread, min {t_base.min():.2f} max {t_base.max():.2f} s; steer with "
            f"default threads; "
            f"load average {load:.1f}"),
        Row("ecogsteer steer start-up, missing problem file", None, float(np.median(t_missing)), "≤ 0.15 s",
            float(np.median(t_missing)) <= 0.15,
            f"median of 5 (max {t_missing.max():.3f} s) to the one-line error; python -c pass {t_bare:.3f} s"),
    ]


if __name__ == "__main__":
    import sys

    t = time.perf_counter()
    from common import table
    print(table(cli_steer(print) if "--cli" in sys.argv[1:] else run()))
    print(f"{time.perf_counter() - t:.0f} s")
