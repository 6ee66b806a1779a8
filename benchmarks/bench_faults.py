"""Faults at scale (issue 22, item 2): a synthetic cohort with every fault of :mod:`cohort_faults` injected, run
by ``ecogsteer run`` on local worker processes and on an existing Dask cluster (``--scheduler``).

Reports the throughput in recordings per minute (wall time of the run, from reading the pipeline file to
``manifest.json``; no report, no Rerun log) and the peak memory: the largest sum of the RSS of this process
and all its children (the worker processes, the Dask workers), sampled every 0.2 s.  A row is met when every
recording without a fault is published (verified against the manifest), each fault is a row of the failures
table with its stage and reason, nothing of a failed recording is left and the exit status is 3.

``python benchmarks/bench_faults.py [N]`` runs it alone (N recordings, default 100; the Dask run gets
``ECOGSTEER_BENCH_FAULTS_DASK`` recordings, default 20) and writes ``benchmarks/faults.md``, which
``run_all.py`` copies into ``results.md``.
"""

from __future__ import annotations

import common  # noqa: F401  (before NumPy)

import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

from common import Row

import cohort_faults as cf

HERE = Path(__file__).resolve().parent
N_RECORDINGS = int(os.environ.get("ECOGSTEER_BENCH_FAULTS", "100"))
N_DASK = int(os.environ.get("ECOGSTEER_BENCH_FAULTS_DASK", "20"))


class PeakRSS:
    """The largest RSS of this process plus all its descendants while the block runs (sampled)."""

    def __init__(self, every: float = 0.2):
        self.every, self.peak, self._stop = every, 0, threading.Event()

    def _sample(self):
        import psutil

        me = psutil.Process()
        while not self._stop.is_set():
            total = 0
            for p in [me, *me.children(recursive=True)]:
                try:
                    total += p.memory_info().rss
                except psutil.Error:  # a worker that just ended
                    pass
            self.peak = max(self.peak, total)
            self._stop.wait(self.every)

    def __enter__(self):
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def _run(cohort, out, extra=()) -> tuple[int, float, int, list[str]]:
    from ecogsteer.cli import main

    with PeakRSS() as mem:
        t = time.perf_counter()
        rc = main(["run", str(cohort.pipeline), "--out", str(out), "--no-progress", *extra])
        seconds = time.perf_counter() - t
    return rc, seconds, mem.peak, cf.check_outcome(cohort, out, expected=None if not extra else
                                                    {"sigkill": ("estimate", cf.DASK_KILLED)})


def _row(name, cohort, out, rc, seconds, peak, problems) -> tuple[Row, str]:
    rows = json.loads((Path(out) / "run.json").read_text())["failures"]
    n = len(cohort.names)
    rate = n / (seconds / 60.0)
    met = rc == 3 and not problems
    note = (f"{n} recordings ({sum(cohort.channels.values())} channels, {sum(cohort.seconds.values()) / 60:.0f} min "
            f"of signal), {len(cohort.faults)} faults: {rate:.1f} recordings/min, peak RSS of the process tree "
            f"{peak / 2**20:.0f} MiB, exit status {rc}" + (f"; PROBLEMS: {'; '.join(problems)}" if problems else ""))
    md = [f"### {name}", "", note, "", "| fault | recording | stage | reason |", "|---|---|---|---|"]
    fault_of = {v: k for k, v in cohort.faults.items()}
    md += [f"| {fault_of.get(r['recording'], '(none)')} | {r['recording']} | {r['stage']} | "
           f"{r['reason'].replace('|', '/')} |" for r in rows]
    return Row(name, None, seconds, "every fault a row, the rest published", met, note), "\n".join(md)


def run(n: int = N_RECORDINGS, n_dask: int = N_DASK) -> list[Row]:
    import dask
    import distributed

    out_rows, md = [], []
    with tempfile.TemporaryDirectory(prefix="ecogsteer-faults-") as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        cohort = cf.make_cohort(tmp / "cohort", n, workers=2)
        print(f"  wrote {n} recordings in {time.perf_counter() - t:.0f} s", flush=True)
        with cf.inject(cohort):
            res = _run(cohort, tmp / "out")
        row, text = _row(f"faults at scale: {n} recordings, 2 local worker processes", cohort, tmp / "out", *res)
        out_rows.append(row)
        md.append(text)
        print(f"  {row.note}", flush=True)
        if n_dask:
            small = cf.make_cohort(tmp / "dask", n_dask, parallel="serial")
            # the scheduler retries no task (allowed-failures = 0): the first worker killed fails the recording
            with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
                    distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                             dashboard_address=None) as cluster, \
                    distributed.Client(cluster) as client, cf.inject(small, kill=False):
                client.run(cf.install_kill, small.faults["sigkill"], small.kill_window, os.getpid())
                res = _run(small, tmp / "dask-out", ["--parallel", "dask", "--scheduler", cluster.scheduler_address])
            row, text = _row(f"faults at scale: {n_dask} recordings, an existing Dask cluster of 2 workers "
                             "(--scheduler)", small, tmp / "dask-out", *res)
            out_rows.append(row)
            md.append(text)
            print(f"  {row.note}", flush=True)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    (HERE / "faults.md").write_text(
        "# Faults at scale\n\n" + __doc__.split("\n\n")[1].replace("\n", " ") + f" Load average at the end: {load}."
        + "\n\n" + "\n\n".join(md) + "\n")
    return out_rows


if __name__ == "__main__":
    from common import table

    rows = run(int(sys.argv[1]) if len(sys.argv) > 1 else N_RECORDINGS)
    print(table(rows))
