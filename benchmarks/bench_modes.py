"""Benchmark: the modes of the pt01 window models and of coupled synthetic networks, issue: modes.

For each 1-s window of the pt01 recording (``estimate_recording(path, window=1.0)``, the model of
tests/test_controllability.py): :func:`ecogsteer.core.modes.fractional_modes`, timed (wall and CPU)
on one BLAS thread; it must be complete and its number of unstable zeros must equal the count of
:func:`ecogsteer.core.model.stability_long_memory`.  The default estimator leaves these windows
uncoupled (a diagonal ``A``), which the modes solve channel by channel.  The continuation is timed
on coupled synthetic networks (n = 64, orders uniform in 0.2–1.6, ``A`` a negative diagonal plus
``0.3/√n`` Gaussian coupling, seeds 100–103) against the reference continuation (Newton on
``det N``, a batched inverse per step); the two zero sets must agree to 1e-10 and be complete.

Run ``python benchmarks/bench_modes.py`` (the pt01 rows need ../shared/data or ECOGSTEER_DATA).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import common  # noqa: F401  (before NumPy)
import numpy as np
from common import Row
from threadpoolctl import threadpool_limits

from ecogsteer.core import modes
from ecogsteer.core.model import stability_long_memory
from ecogsteer.pipeline.estimate import estimate_recording

PT01 = "ds003029_pt01_sz1_ezfragility/pt01EcoG.rda"


def _timed(f):
    t0, c0 = time.perf_counter(), time.process_time()
    out = f()
    return out, time.perf_counter() - t0, time.process_time() - c0


def _compare(name, a, A, say):
    """One network: the modes timed against the reference continuation, both complete and equal."""
    md, wall, cpu = _timed(lambda: modes._modes(a, A))
    ref, wall_r, cpu_r = _timed(lambda: modes._modes(a, A, reference=True))
    n_st = int(stability_long_memory(a, A, locate=False).measure)
    D = np.abs(md.zeros[:, None] - ref.zeros[None, :]) if md.zeros.size and ref.zeros.size else np.zeros((1, 1))
    same = md.zeros.size == ref.zeros.size and D.min(axis=1).max() < 1e-10
    ok = md.complete and ref.complete and same and md.n_unstable == n_st
    say(f"[modes] {name} (n = {a.size}, alpha {a.min():.2f}-{a.max():.2f}, {md.method}): {md.zeros.size} zeros "
        f"of {md.expected}, {md.n_unstable} unstable (stability test {n_st}); wall {wall:.1f} s, CPU {cpu:.1f} s; "
        f"reference wall {wall_r:.1f} s, CPU {cpu_r:.1f} s; same zeros: {same}")
    return Row(f"modes of {name} (n = {a.size}, {md.method})", cpu_r, cpu, "complete, = stability count", ok,
               "CPU seconds, one BLAS thread; baseline: the reference continuation"
               + (" (the same diagonal route: A is diagonal)" if md.method == "diagonal" else ""))


def run(say=print):
    rows = []
    with threadpool_limits(1, user_api="blas"):
        for seed in range(100, 104):
            rng = np.random.default_rng(seed)
            n = 64
            a = rng.uniform(0.2, 1.6, n)
            A = np.diag(rng.uniform(-0.9, 0.2, n)) + 0.3 / np.sqrt(n) * rng.standard_normal((n, n))
            rows.append(_compare(f"a coupled network, seed {seed}", a, A, say))
    root = Path(os.environ.get("ECOGSTEER_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
    path = root / PT01
    if not path.exists():
        say(f"[modes] {PT01} not found under {root}: the pt01 rows skipped")
        return rows
    est = estimate_recording(path, window=1.0, progress=False)
    with threadpool_limits(1, user_api="blas"):
        for k in range(est.alpha.shape[0]):
            rows.append(_compare(f"pt01 window {k}", est.alpha[k], est.A[k], say))
    return rows


if __name__ == "__main__":
    from common import table
    print(table(run()))
