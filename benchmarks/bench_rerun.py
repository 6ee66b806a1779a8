"""Benchmark: the memory of ``--rerun save`` on a long recording (issue 22, item 4).

A 64-channel time series is logged to a saved Rerun stream with
:func:`ecogsteer.viz.rerun.log_signals`, one block of ``SAMPLES`` samples per
call, as a long run logs its recordings one after the other.  Each
measurement runs in a fresh process (Rerun's buffers are Rust memory, which
``tracemalloc`` does not see): the peak resident set (``VmHWM`` of
``/proc/self/status``) after a first block has warmed up the stream is
compared with the peak at the end, once the file is published, and with the
size of the ``.rrd``.

``ecogsteer`` is :func:`~ecogsteer.viz.rerun.open_stream` /
:func:`~ecogsteer.viz.rerun.close_stream` (the file written as it goes);
``baseline`` is the stream kept in memory and written at the end
(``RecordingStream.memory_recording``, what ``open_stream`` did before),
timed and measured the same way.

Run ``python benchmarks/bench_rerun.py [MB]`` (default 1000 MB of recording);
``tests/test_rerun.py`` runs :func:`measure` on a smaller one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CHANNELS = 64
SAMPLES = 8192  # samples per block (4 MiB of float64)
SFREQ = 1000.0


def _peak() -> int:
    """Peak resident set of this process, bytes (``VmHWM``)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmHWM in /proc/self/status")


def _child(path: str, blocks: int, how: str) -> dict:
    import numpy as np
    import rerun as rr

    from ecogsteer.atomic import atomic_write_bytes
    from ecogsteer.viz import rerun as ev

    X = np.random.default_rng(0).standard_normal((SAMPLES, CHANNELS))
    names = [f"c{i}" for i in range(CHANNELS)]
    if how == "stream":
        rec = ev.open_stream("save", path=path, recording_id="bench")
    else:  # the buffered reference: the whole stream in memory, written at the end
        rec = rr.RecordingStream("ecogsteer", recording_id="bench")
        memory = rec.memory_recording()
    ev.log_signals(rec, X, SFREQ, names)  # the first block: threads, buffers and imports warmed up
    rec.flush()
    base = _peak()
    t = time.perf_counter()
    for b in range(1, blocks):
        ev.log_signals(rec, X, SFREQ, names, t0=b * SAMPLES / SFREQ)
    if how == "stream":
        ev.close_stream(rec, path)
    else:
        rec.flush()
        atomic_write_bytes(path, memory.drain_as_bytes())
        rec.disconnect()
    return {"seconds": time.perf_counter() - t, "peak_growth": _peak() - base, "rrd_bytes": os.path.getsize(path),
            "samples": blocks * SAMPLES}


def measure(path, blocks: int, how: str = "stream", timeout: float = 600.0) -> dict:
    """Log ``blocks`` blocks in a new process; returns ``seconds``, ``peak_growth`` and ``rrd_bytes``.

    ``how``: ``"stream"`` (ecogsteer) or ``"buffered"`` (the in-memory reference).
    """
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(path), str(blocks), how],
                          capture_output=True, text=True, timeout=timeout, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"bench_rerun child failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run(say=print, megabytes: float = 1000.0):
    from common import Row

    blocks = max(2, round(megabytes * 1e6 / (SAMPLES * CHANNELS * 8 * 1.06)))  # the .rrd is ~6 % over the data
    with tempfile.TemporaryDirectory(prefix="bench-rerun-") as tmp:
        new = measure(Path(tmp) / "stream.rrd", blocks, "stream")
        (Path(tmp) / "stream.rrd").unlink()
        old = measure(Path(tmp) / "buffered.rrd", blocks, "buffered")
    mb = 1e6
    say(f"[rerun] {new['samples']} samples × {CHANNELS} channels: .rrd {new['rrd_bytes'] / mb:.0f} MB; peak RSS "
        f"growth {new['peak_growth'] / mb:.1f} MB streamed ({new['seconds']:.2f} s), "
        f"{old['peak_growth'] / mb:.0f} MB buffered ({old['seconds']:.2f} s)")
    met = new["peak_growth"] < 0.05 * new["rrd_bytes"]
    return [Row(f"rerun save: {new['rrd_bytes'] / mb:.0f} MB .rrd of 64 channels", old["seconds"], new["seconds"],
                "peak RSS growth < 5 % of the .rrd", met,
                f"peak RSS growth while logging {new['peak_growth'] / mb:.1f} MB, written as it goes, against "
                f"{old['peak_growth'] / mb:.0f} MB for the stream kept in memory (the baseline) — for a "
                f"{new['rrd_bytes'] / mb:.0f} MB recording")]


if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        print(json.dumps(_child(sys.argv[2], int(sys.argv[3]), sys.argv[4])))
    else:
        sys.path.insert(0, str(HERE))
        import common  # noqa: F401

        rows = run(megabytes=float(sys.argv[1]) if len(sys.argv) > 1 else 1000.0)
        from common import table

        print(table(rows))
