"""A synthetic cohort of EDF recordings with faults injected (issue 22, item 2).

:func:`make_cohort` writes ``N`` recordings (8–32 channels, 2–5 min by
default; each a simulated fractional network with a seizure-onset mark in
its EDF+ annotations) and a pipeline that analyses and steers each, and
damages some of them:

``truncated``
    the file is cut before its onset mark (a copy that stopped early); the
    reader accepts the complete records with a warning, the mark is lost.
``lying_rate``
    the header's record duration says 2 s where each record holds 1 s: the
    rate it implies is half the true one.  The EDF+ record start times (the
    first TAL of each record) still step by 1 s, so the reader refuses it.
``sigkill``
    a worker process is killed (SIGKILL) while it fits one chunk of windows.
``full_disk``
    the recording's ``estimates.npz`` cannot be written (the file-size limit
    is lowered to 64 kB while it is written: ``EFBIG``, as a full disk
    fails a write; the rest of the run writes normally).

The last two are run-time faults: :func:`inject` installs them in this
process for the length of a ``with`` block — nothing in ecogsteer itself is
changed or configured.  The kill: ``fit_chunk`` of :mod:`ecogsteer.pipeline.batch`
is wrapped so that a *forked worker* (never the process that started the
run) fitting the target chunk sends itself SIGKILL; for Dask,
:func:`install_kill` does the same in the workers of a cluster
(``client.run``).  :func:`check_outcome` lists what a finished run got
wrong: every recording without a fault published and verified against the
manifest, every fault a row of ``run.json`` ``failures`` with its stage and
reason, nothing of a failed recording left, no staging or temporary files.

Used by ``tests/test_cohort_faults.py`` (10 recordings, 2 faults) and
``benchmarks/bench_faults.py`` (``make bench``: 100 recordings, every fault).
"""

from __future__ import annotations

import json
import os
import signal
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FAULTS = ("truncated", "lying_rate", "sigkill", "full_disk")

#: What each fault must produce: the failures-table stage and a piece of its reason.
EXPECTED = {
    "truncated": ("select", "the file is truncated"),
    "lying_rate": ("data", "the header misstates the sampling rate"),
    "sigkill": ("estimate", "a worker process was killed by SIGKILL"),
    "full_disk": ("estimate", "estimates.npz: the file is larger than allowed (file-size limit)"),
}
#: The reason of a killed Dask worker (the scheduler does not say which signal).
DASK_KILLED = "the Dask workers that fitted windows"

SFREQ = 128.0
WINDOW = 2.0  # s: 256 samples, enough for 32 channels


@dataclass
class Cohort:
    folder: Path
    pipeline: Path
    names: list[str]  # in the order of the pipeline file
    faults: dict[str, str] = field(default_factory=dict)  # fault -> recording
    channels: dict[str, int] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    kill_window: int = 0  # the window whose chunk the killed worker was fitting
    chunk: int = 8  # windows per chunk

    @property
    def unaffected(self) -> list[str]:
        bad = set(self.faults.values())
        return [n for n in self.names if n not in bad]


def write_recording(path, n: int, seconds: float, *, sfreq: float = SFREQ, seed: int = 0,
                    onset: float | None = None) -> Path:
    """An EDF+ of a simulated stable fractional network (µV scale, 1-s records), with a seizure-onset mark."""
    import mne

    from ecogsteer.core.model import DTLFON, simulate

    rng = np.random.default_rng(seed)
    A = -0.3 * np.eye(n) + 0.05 * rng.normal(size=(n, n)) * np.sqrt(3.0 / n)
    net = DTLFON(rng.uniform(0.2, 0.8, n), A)
    x = simulate(net, np.zeros(n), rng.standard_normal((int(seconds * sfreq) - 1, n)), memory=256).T * 50e-6
    raw = mne.io.RawArray(x, mne.create_info([f"C{i}" for i in range(n)], sfreq, "ecog"), verbose="error")
    if onset is not None:
        raw.set_annotations(mne.Annotations([onset], [2.0], ["seizure onset"]))
    mne.export.export_raw(path, raw, verbose="error", overwrite=True)
    return Path(path)


def _layout(path):
    """(header bytes, record bytes) of an EDF written by :func:`write_recording`."""
    b = Path(path).read_bytes()[:256 * 64]
    hdr, ns = int(b[184:192]), int(b[252:256])
    samples = [int(b[256 + ns * 216 + 8 * i:256 + ns * 216 + 8 * (i + 1)]) for i in range(ns)]
    return hdr, 2 * sum(samples)


def truncate(path, keep_seconds: int) -> None:
    """Cut an EDF (1-s records) after ``keep_seconds`` complete records and half of the next."""
    hdr, record = _layout(path)
    with open(path, "r+b") as fh:
        fh.truncate(hdr + keep_seconds * record + record // 2)


def lie_about_rate(path, duration: float = 2.0) -> None:
    """Make the header's record duration ``duration`` s (each record holds 1 s): a false sampling rate."""
    with open(path, "r+b") as fh:
        fh.seek(244)
        fh.write(f"{duration:g}".ljust(8).encode())


def make_cohort(folder, n_recordings: int = 100, *, faults=FAULTS, seconds=(120.0, 300.0), channels=(8, 32),
                seed: int = 0, parallel: str = "processes", workers: int = 2, horizon: int = 10,
                scheduler: str | None = None, chunk: int = 8) -> Cohort:
    """Write ``n_recordings`` EDFs in ``folder`` (durations and channel counts drawn uniformly from the
    ranges, seeded), damage one recording per fault of ``faults``, and write ``cohort.toml``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    names = [f"sub{i:03d}" for i in range(n_recordings)]
    c = Cohort(folder, folder / "cohort.toml", names, chunk=int(chunk))
    # the faulty recordings, spread through the cohort (never the first: it fixes nothing special)
    slots = [int(round((k + 1) * n_recordings / (len(faults) + 1))) for k in range(len(faults))]
    if len(set(slots)) != len(faults) or not all(0 < i < n_recordings for i in slots):
        raise ValueError(f"{n_recordings} recordings are too few for {len(faults)} faults")
    c.faults = {f: names[i] for f, i in zip(faults, slots)}
    for i, name in enumerate(names):
        n = int(rng.integers(channels[0], channels[1] + 1))
        T = float(np.round(rng.uniform(*seconds)))
        if name == c.faults.get("full_disk"):  # its estimates must exceed 64 kB: enough windows
            n = max(n, 16)
        c.channels[name], c.seconds[name] = n, T
        onset = float(np.round(0.6 * T))
        path = write_recording(folder / f"{name}.edf", n, T, seed=seed * 1000 + i, onset=onset)
        if name == c.faults.get("truncated"):
            truncate(path, int(0.4 * T))  # before the onset: its mark is lost with the rest
        elif name == c.faults.get("lying_rate"):
            lie_about_rate(path)
    W = int(c.seconds[c.faults["sigkill"]] // WINDOW) if "sigkill" in c.faults else 0
    # the third chunk: with two workers the first two are fitted before it starts (and cached)
    c.kill_window = 2 * c.chunk if W > 2 * c.chunk else W // 2
    text = "name = 'faults'\n" + "".join(f"[[recordings]]\npath = '{n}.edf'\n" for n in names)
    text += (f"[windows]\nlength = {WINDOW}\n[select]\npre = -6.0\nictal = 4.0\n[sensitivity]\nenabled = false\n"
             f"[estimate]\nci = false\n[[steer]]\nname = 's'\nsource = 'selected'\nhorizon = {horizon}\n"
             f"[output]\nrerun = 'off'\nreport = false\n[cohort]\nparallel = '{parallel}'\nworkers = {workers}\n"
             f"chunk_windows = {c.chunk}\n" + (f"scheduler = '{scheduler}'\n" if scheduler else ""))
    c.pipeline.write_text(text)
    return c


# --------------------------------------------------------------------------- run-time faults


def _killer(fit_chunk, target: str, window: int, parent: int):
    def fit(recording, job, i0, i1):
        if os.getpid() != parent and Path(recording.name).stem == target and i0 <= window < i1:
            os.kill(os.getpid(), signal.SIGKILL)  # a worker killed mid-estimate (never the parent)
        return fit_chunk(recording, job, i0, i1)

    fit.__wrapped__ = fit_chunk
    return fit


def install_kill(target: str, window: int, parent: int) -> None:
    """In this process (e.g. a Dask worker, via ``client.run``): the process fitting ``window`` of
    recording ``target`` kills itself, unless it is ``parent``."""
    from ecogsteer.pipeline import batch

    original = getattr(batch.fit_chunk, "__wrapped__", batch.fit_chunk)
    batch.fit_chunk = _killer(original, target, window, parent)


@contextmanager
def inject(cohort: Cohort, *, kill: bool = True):
    """Install the run-time faults of ``cohort`` (``sigkill``, ``full_disk``) in this process."""
    import resource

    from ecogsteer.pipeline import batch, estimate

    saved = {"fit": batch.fit_chunk, "write": estimate.write_estimates,
             "xfsz": signal.getsignal(signal.SIGXFSZ), "fsize": resource.getrlimit(resource.RLIMIT_FSIZE)}
    full = cohort.faults.get("full_disk")

    def write_estimates(folder, result, *a, **k):
        if Path(folder).name != full:
            return saved["write"](folder, result, *a, **k)
        resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, saved["fsize"][1]))  # EFBIG past 64 kB
        try:
            return saved["write"](folder, result, *a, **k)
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, saved["fsize"])

    try:
        if kill and "sigkill" in cohort.faults:
            batch.fit_chunk = _killer(saved["fit"], cohort.faults["sigkill"], cohort.kill_window, os.getpid())
        if full:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of a signal
            estimate.write_estimates = write_estimates
        yield cohort
    finally:
        batch.fit_chunk, estimate.write_estimates = saved["fit"], saved["write"]
        signal.signal(signal.SIGXFSZ, saved["xfsz"])
        resource.setrlimit(resource.RLIMIT_FSIZE, saved["fsize"])


# --------------------------------------------------------------------------- checks


def check_outcome(cohort: Cohort, out, *, expected=None) -> list[str]:
    """What the run in ``out`` got wrong (empty: every fault reported, every other recording published)."""
    from ecogsteer.atomic import verify_result_set

    out = Path(out)
    expected = dict(EXPECTED, **(expected or {}))
    problems = []
    manifest = json.loads((out / "manifest.json").read_text())
    files = sorted(manifest["files"])
    try:
        verify_result_set(out, files)
    except Exception as exc:  # noqa: BLE001  (reported, not raised: the caller lists every problem)
        problems.append(f"the result set does not verify: {exc}")
    run = json.loads((out / "run.json").read_text())
    rows = {r["recording"]: r for r in run["failures"]}
    for fault, name in cohort.faults.items():
        stage, needle = expected[fault]
        row = rows.get(name)
        if row is None:
            problems.append(f"{fault}: {name} is not a row of the failures table")
        elif row["stage"] != stage or needle not in row["reason"] or "\n" in row["reason"]:
            problems.append(f"{fault}: {name} failed in {row['stage']} with {row['reason']!r}; expected the "
                            f"{stage} stage and {needle!r}")
    if set(rows) - set(cohort.faults.values()):
        problems.append(f"unexpected failures: {sorted(set(rows) - set(cohort.faults.values()))}")
    for name in cohort.unaffected:
        want = {f"{name}/estimates.npz", f"{name}/windows.csv", f"{name}/estimation.json",
                f"{name}_s/steering.npz", f"{name}_s/summary.json"}
        if not want <= set(files):
            problems.append(f"{name}: not published ({sorted(want - set(files))} missing)")
    bad = set(cohort.faults.values())
    left = [str(p.relative_to(out)) for p in out.rglob("*") if ".cache" not in p.parts]
    stray = [p for p in left if p.split("/")[0].split("_s")[0] in bad or ".staging" in p or p.endswith(
        (".tmp", ".partial")) or ".ecogsteer.lock" in p or "/.windows-" in f"/{p}"]
    if stray:
        problems.append(f"left behind: {stray[:10]}")
    s = run.get("summary", {})
    if (s.get("analysed"), s.get("failed")) != (len(cohort.unaffected), len(cohort.faults)):
        problems.append(f"summary {s}")
    return problems
