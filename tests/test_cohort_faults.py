"""Faults at scale, small (issue 22, item 2): a synthetic cohort (benchmarks/cohort_faults.py) in which a worker
process is killed with SIGKILL mid-estimate, a header lies about the sampling rate, a file is truncated and a
disk fills while one recording's results are written.  Each fault is a row of the failures table with its stage
and one-line reason, every other recording is published, nothing is half-written.  The same on an existing Dask
cluster (``--scheduler``).  The 100-recording version is ``make bench`` (benchmarks/bench_faults.py)."""

import json
import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import cohort_faults as cf  # noqa: E402
from reliability_data import cli  # noqa: E402

TIMEOUT = 120  # each test takes 10-30 s on one core; the limit only catches a hang


def rows(out):
    return {r["recording"]: r for r in json.loads((Path(out) / "run.json").read_text())["failures"]}


@pytest.mark.timeout(TIMEOUT)
def test_ten_recordings_a_killed_worker_and_a_lying_header(tmp_path, capsys):
    c = cf.make_cohort(tmp_path, 10, faults=("sigkill", "lying_rate"), seconds=(20, 40), channels=(8, 12), seed=1,
                       chunk=3)
    out = tmp_path / "out"
    with cf.inject(c):
        rc, err, stdout = cli(["run", c.pipeline, "--out", out, "--no-progress", "--workers", "2"], capsys)
    assert rc == 3, err
    assert stdout.strip().splitlines()[-1] == "8 of 10 recordings analysed; 2 failed (see run.json)"
    assert cf.check_outcome(c, out) == []
    killed, lying = rows(out)[c.faults["sigkill"]], rows(out)[c.faults["lying_rate"]]
    W = int(c.seconds[c.faults["sigkill"]] // cf.WINDOW)
    k0 = c.kill_window // c.chunk * c.chunk  # the chunk of the killed window, and every one after it, unfitted
    assert (killed["stage"], killed["error"]) == ("estimate", "WorkerError")
    assert killed["reason"].startswith(f"{c.faults['sigkill']}.edf: a worker process was killed by SIGKILL while "
                                       "fitting its windows; ")
    m = re.search(r"; (\d+) of (\d+) chunks, windows (\d+)-(\d+), were not fitted \(the finished ones are "
                  r"cached\)$", killed["reason"])
    assert m, killed["reason"]
    assert int(m[2]) == -(-W // c.chunk) and int(m[3]) <= k0 and int(m[4]) >= min(k0 + c.chunk, W) - 1
    assert (lying["stage"], lying["error"]) == ("data", "RecordingError")
    assert lying["reason"] == (f"{c.faults['lying_rate']}.edf: the header's record duration (2 s, so 64 Hz) "
                               f"contradicts the start times of its {int(c.seconds[c.faults['lying_rate']])} records "
                               "in its EDF+ annotations (1 s apart, so 128 Hz): the header misstates the sampling "
                               "rate")
    # the killed recording's finished chunks were cached; a re-run without the fault fits only the rest
    cache = out / ".cache" / c.faults["sigkill"]
    before = {p: p.stat().st_mtime_ns for p in cache.glob("*.npz")}
    assert 0 < len(before) < -(-W // c.chunk)
    rc, err, stdout = cli(["run", c.pipeline, "--out", out, "--no-progress", "--workers", "2"], capsys)
    assert rc == 3 and stdout.strip().splitlines()[-1] == "9 of 10 recordings analysed; 1 failed (see run.json)"
    assert list(rows(out)) == [c.faults["lying_rate"]]
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert len(list(cache.glob("*.npz"))) == -(-W // c.chunk)
    assert f"{c.faults['sigkill']}_s/steering.npz" in json.loads((out / "manifest.json").read_text())["files"]


@pytest.mark.timeout(TIMEOUT)
def test_a_truncated_file_and_a_full_disk(tmp_path, capsys):
    c = cf.make_cohort(tmp_path, 4, faults=("truncated", "full_disk"), seconds=(20, 30), channels=(8, 10),
                       seed=2, parallel="serial")
    out = tmp_path / "out"
    with cf.inject(c):
        rc, err, stdout = cli(["run", c.pipeline, "--out", out, "--no-progress"], capsys)
    assert rc == 3, err
    assert cf.check_outcome(c, out) == []
    r = rows(out)
    full = r[c.faults["full_disk"]]
    assert (full["stage"], full["error"]) == ("estimate", "OutputError")
    assert full["reason"] == (f"cannot write {out}/{c.faults['full_disk']}/estimates.npz: the file is larger than "
                              "allowed (file-size limit)")
    cut = r[c.faults["truncated"]]
    assert (cut["stage"], cut["error"]) == ("select", "PipelineError")
    assert "has none (no annotation or BIDS event)" in cut["reason"] and "the file is truncated" in cut["reason"]


@pytest.mark.timeout(TIMEOUT)
def test_a_worker_killed_on_an_existing_dask_cluster(tmp_path, capsys):
    """``--scheduler ADDRESS`` of a running cluster (a LocalCluster of 2 worker processes whose scheduler
    retries no task: allowed-failures = 0); a worker killed while it fits a chunk of one recording makes that
    recording a failure row, the others finish on the workers the nanny restarts."""
    import dask  # a dependency (dask[distributed] in pyproject.toml): its absence is an error, not a skip
    import distributed

    c = cf.make_cohort(tmp_path, 3, faults=("sigkill",), seconds=(20, 24), channels=(8, 8), seed=3, parallel="serial")
    out = tmp_path / "out"
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                     dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        import os

        client.run(cf.install_kill, c.faults["sigkill"], c.kill_window, os.getpid())
        rc, err, stdout = cli(["run", c.pipeline, "--out", out, "--no-progress", "--parallel", "dask",
                               "--scheduler", cluster.scheduler_address], capsys)
    assert rc == 3, err
    assert stdout.strip().splitlines()[-1] == "2 of 3 recordings analysed; 1 failed (see run.json)"
    assert cf.check_outcome(c, out, expected={"sigkill": ("estimate", cf.DASK_KILLED)}) == []
    row = rows(out)[c.faults["sigkill"]]
    k0 = c.kill_window // c.chunk * c.chunk
    head = f"{c.faults['sigkill']}.edf: the Dask workers that fitted windows "
    assert row["error"] == "WorkerError" and row["reason"].startswith(head), row["reason"]
    # every chunk the dead worker held is named (it may have held the next one too), the killed one among them
    assert f"{k0}-{k0 + c.chunk - 1}" in row["reason"][len(head):].split(" died (killed")[0].split(", ")


class _Terminated(BaseException):
    pass


def _raise_terminated(signum, frame):
    raise _Terminated()


def _fake_fit_chunk(recording, job, i0, i1):
    import os
    import signal
    import time

    import numpy as np

    if i0 == 0:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.3)
    return {"x": np.zeros(1 << 18)}  # 2 MB: more than a pipe holds, the sender blocks until it is read


@pytest.mark.timeout(60)
def test_a_killed_worker_stops_the_pool_under_a_sigterm_handler_that_raises(monkeypatch):
    """The command line's SIGTERM handler raises in the main thread (for its cleanup).  A forked worker that
    inherited it would absorb the SIGTERM with which a broken pool stops the survivors, take the next queued
    chunk and block for ever sending its large result: the pool never finished shutting down."""
    import signal
    from types import SimpleNamespace

    from ecogsteer.errors import WorkerError
    from ecogsteer.pipeline import batch

    monkeypatch.setattr(batch, "fit_chunk", _fake_fit_chunk)
    chunks = [(i, i + 1) for i in range(8)]
    got = []
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        with pytest.raises(WorkerError) as e:
            batch._run_processes(SimpleNamespace(name="r.edf"), None, chunks, list(range(8)),
                                 lambda c, r: got.append(c), 2)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert str(e.value).startswith("r.edf: a worker process was killed by SIGKILL while fitting its windows; ")
    assert 0 not in got and str(e.value).endswith("were not fitted (the finished ones are cached)")


@pytest.mark.timeout(TIMEOUT)
def test_a_dask_scheduler_without_workers_fails_the_recordings_instead_of_hanging(tmp_path, capsys, monkeypatch):
    """An existing scheduler whose workers are gone (killed without a nanny to restart them): each recording
    waits DASK_NO_WORKER_SECONDS (here 2 s), then is a failure row; with all of them failed, nothing is
    published (status 2)."""
    import distributed
    from ecogsteer.pipeline import batch

    monkeypatch.setattr(batch, "DASK_NO_WORKER_SECONDS", 2.0)
    c = cf.make_cohort(tmp_path, 2, faults=(), seconds=(12, 12), channels=(8, 8), seed=4, parallel="serial")
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=None) as cluster:
        rc, err, _ = cli(["run", c.pipeline, "--out", out, "--no-progress", "--scheduler", cluster.scheduler_address],
                         capsys)
    assert rc == 2
    last = [ln for ln in err if ln.startswith("ecogsteer: error:")]
    assert len(last) == 1 and "none of the 2 recordings could be analysed" in last[0]
    for name in c.names:
        assert (f"{name} (estimate: {name}.edf: the Dask scheduler {cluster.scheduler_address} has had no worker "
                "for 2 s; none of its windows was fitted)") in last[0]
    assert not out.exists() or not [p for p in out.rglob("*") if ".cache" not in p.parts]


@pytest.mark.timeout(TIMEOUT)
def test_a_plain_edf_that_lies_about_its_rate_is_analysed_at_the_stated_rate(tmp_path, capsys):
    """Plain EDF has no record times: a record duration of 2 s for records of 1 s cannot be told from the file.
    The honest outcome: it is analysed at the stated 64 Hz (twice as long), its onset mark where it was
    written, and nothing crashes (documented in docs/contracts.md, "Faults a cohort survives")."""
    c = cf.make_cohort(tmp_path, 2, faults=(), seconds=(16, 16), channels=(8, 8), seed=5, parallel="serial")
    path = tmp_path / f"{c.names[1]}.edf"
    cf.lie_about_rate(path)
    with open(path, "r+b") as fh:  # the reserved field: "EDF+C" -> blank, a plain EDF
        fh.seek(192)
        fh.write(b" " * 44)
    out = tmp_path / "out"
    rc, err, _ = cli(["run", c.pipeline, "--out", out, "--no-progress"], capsys)
    assert rc == 0, err
    true, lied = (json.loads((out / n / "estimation.json").read_text())["recording"] for n in c.names)
    assert (true["sfreq"], true["duration"]) == (128.0, 16.0)
    assert (lied["sfreq"], lied["duration"]) == (64.0, 32.0)
