"""Recordings longer than memory: per-window results kept on disk (``spill_dir``) give the in-memory result."""

import os
import signal
import zipfile

import numpy as np
import pytest

from ecogsteer import DTLFON, simulate_seizure
from ecogsteer.atomic import atomic_savez
from ecogsteer.core.model import stability_long_memory
from ecogsteer.pipeline import estimate as E
from ecogsteer.pipeline.batch import new_npy
from ecogsteer.pipeline.estimate import estimate_recording, write_estimates

SFREQ = 128.0


@pytest.fixture(scope="module")
def raw():
    import mne

    # orders near 1: two-valued likelihoods, so that some channel-windows take their second mode
    pre = DTLFON([0.95, 1.0, 1.05], [[-0.2, 0.05, 0.0], [0.05, -0.25, 0.05], [0.0, 0.05, -0.2]])
    ictal = DTLFON([0.97, 1.02, 1.08], [[-0.05, 0.03, 0.0], [0.03, -0.05, 0.03], [0.0, 0.03, -0.06]])
    x, onset = simulate_seizure(pre, ictal, pre_seconds=30.0, ictal_seconds=10.0, sfreq=SFREQ, seed=3)
    info = mne.create_info(["E1", "E2", "E3"], SFREQ, "ecog")
    r = mne.io.RawArray(x.T, info, verbose="error")
    r.set_annotations(mne.Annotations([onset], [0.0], ["seizure onset"]))
    return r


def _fields(result):
    from dataclasses import fields

    return {f.name: getattr(result, f.name) for f in fields(result)}


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    return a == b


def test_spilled_run_equals_the_in_memory_run(raw, tmp_path):
    # least squares: on these data its windows change branch (the default's have fewer anchors)
    kw = dict(window=0.5, chunk_windows=7, progress=False, history=0.5, coupling="ls")
    mem = estimate_recording(raw, **kw)
    disk = estimate_recording(raw, spill_dir=tmp_path / "spill", **kw)
    # the large arrays are memory maps of files in the folder, not copies in memory
    for key in ("A", "A_plus_diag_alpha", "alpha_modes", "alpha_mode_deviance", "x_end"):
        arr = getattr(disk, key)
        assert isinstance(arr, np.memmap) and not arr.flags.writeable, key
        assert str(tmp_path / "spill") in str(arr.filename), key
    assert np.count_nonzero(mem.alpha_branch) > 0  # the on-disk branch resolution is exercised
    a, b = _fields(mem), _fields(disk)
    assert a.keys() == b.keys()
    for key in a:
        assert _same(a[key], b[key]), key
    # and the files written are the same, byte for byte
    pm, pd = write_estimates(tmp_path / "mem", mem), write_estimates(tmp_path / "disk", disk)
    with np.load(pm["estimates"]) as zm, np.load(pd["estimates"]) as zd:
        assert zm.files == zd.files
        for key in zm.files:
            assert _same(zm[key], zd[key]), key
    for key in ("windows", "channels"):
        assert pm[key].read_bytes() == pd[key].read_bytes()


def test_resolution_on_disk_block_by_block_equals_in_memory(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    W, n, M = 23, 4, 3
    A = rng.standard_normal((W, n, n))
    alpha_modes = np.full((W, n, M), np.nan)
    alpha_modes[..., 0] = rng.uniform(0.5, 1.5, (W, n))
    amb = rng.random((W, n)) < 0.4
    alpha_modes[..., 1] = np.where(amb, rng.uniform(0, 0.5, (W, n)), np.nan)
    w, i = np.nonzero(amb)
    mode_index = np.column_stack([w, i, np.ones_like(w)])[::-1].copy()  # any order
    mode_A = rng.standard_normal((w.size, n))[::-1].copy()
    choice = np.where(amb & (rng.random((W, n)) < 0.5), 1, 0).astype(np.int8)
    alpha = np.take_along_axis(alpha_modes, choice[..., None].astype(int), axis=2)[..., 0]
    ref = E._resolved_A({"A": A, "mode_index": mode_index, "mode_A": mode_A, "alpha_modes": alpha_modes}, choice)
    assert not np.array_equal(ref, A)
    offset = new_npy(tmp_path / "A.npy", A.shape, A.dtype)
    with open(tmp_path / "A.npy", "r+b") as fh:
        fh.seek(offset)
        fh.write(A.tobytes())
    monkeypatch.setattr(E, "_DISK_BLOCK", 5 * n * n * 8)  # five windows per block
    seen = []
    est = {"A": np.load(tmp_path / "A.npy", mmap_mode="r"), "mode_index": mode_index, "mode_A": mode_A,
           "alpha_modes": alpha_modes}
    need = np.flatnonzero(amb.any(axis=1))  # the windows with a second mode
    assert (choice > 0).any(axis=1).sum() < need.size  # some keep their first mode everywhere
    got_A, got_plus = E._resolve_on_disk(est, choice, alpha,
                                         lambda ws, A_ws: seen.extend((w_, a.copy()) for w_, a in zip(ws, A_ws)),
                                         need)
    np.testing.assert_array_equal(got_A, ref)
    np.testing.assert_array_equal(got_plus, ref + alpha[:, :, None] * np.eye(n))
    assert [s[0] for s in seen] == need.tolist()
    for w_, A_w in seen:
        np.testing.assert_array_equal(A_w, ref[w_])
    assert not (tmp_path / "A.npy").exists()  # replaced by the resolved copy


def test_savez_copies_on_disk_arrays_into_the_same_archive(tmp_path):
    a = np.arange(60.0).reshape(5, 3, 4)
    offset = new_npy(tmp_path / "a.npy", a.shape, a.dtype)
    with open(tmp_path / "a.npy", "r+b") as fh:
        fh.seek(offset)
        fh.write(a.tobytes())
    m = np.load(tmp_path / "a.npy", mmap_mode="r")
    arrays = {"A": m, "view": m[1:, ::2], "names": np.array(["x", "yy"]), "s": np.float64(3.0)}
    atomic_savez(tmp_path / "ours.npz", **arrays)
    np.savez(tmp_path / "numpy.npz", **{k: np.asarray(v) for k, v in arrays.items()})
    with np.load(tmp_path / "ours.npz") as z1, np.load(tmp_path / "numpy.npz") as z2:
        assert z1.files == z2.files
        for k in z1.files:
            assert _same(z1[k], z2[k]), k
    with zipfile.ZipFile(tmp_path / "ours.npz") as zf:  # the member is the file itself
        assert zf.read("A.npy") == (tmp_path / "a.npy").read_bytes()


def test_cli_estimate_spills_and_leaves_no_working_files(raw, tmp_path):
    from ecogsteer.cli import main

    path = tmp_path / "rec_raw.fif"
    raw.save(path, verbose="error")
    out = tmp_path / "out"
    assert main(["estimate", str(path), "--out", str(out), "--window", "0.5", "--no-progress"]) == 0
    assert not [p for p in out.rglob("*") if p.name.startswith(".windows-")]
    mem = estimate_recording(path, window=0.5, progress=False)
    with np.load(out / "estimates.npz") as z:
        np.testing.assert_array_equal(z["A"], mem.A)
        np.testing.assert_array_equal(z["alpha"], mem.alpha)


def test_cached_chunks_keep_the_unknown_input_fields(raw, tmp_path):
    path = tmp_path / "rec_raw.fif"
    raw.save(path, verbose="error")
    kw = dict(window=0.5, chunk_windows=16, progress=False, unknown_inputs=True, t_max=20.0)
    first = estimate_recording(path, cache_dir=tmp_path / "cache", **kw)
    again = estimate_recording(path, cache_dir=tmp_path / "cache", **kw)  # every chunk from the cache
    assert first.B is not None and first.lam is not None
    for key in ("B", "u_rms", "u_nonzero", "lam", "A", "alpha"):
        assert _same(getattr(first, key), getattr(again, key)), key


@pytest.mark.parametrize("spill", [False, True])
def test_reed_radii_of_resolved_windows_on_worker_processes(raw, tmp_path, monkeypatch, spill):
    # every window whose branch changed gets its Reed radius from a worker process
    from ecogsteer.pipeline import batch

    monkeypatch.setattr(E, "_VERDICTS_PER_PROCESS", 1)
    monkeypatch.setattr(E, "_DISK_BLOCK", 5 * 3 * 3 * 8)  # five windows of 3 channels per block
    pools = []
    make = batch.process_pool
    monkeypatch.setattr(batch, "process_pool", lambda workers, **k: pools.append(workers) or make(workers, **k))
    kw = dict(window=0.5, chunk_windows=7, progress=False, history=0.5, coupling="ls")
    res = estimate_recording(raw, spill_dir=tmp_path / "spill" if spill else None, parallel="auto", workers=2, **kw)
    assert pools == [2]  # the verdicts' pool (80 windows: the fits ran in this process)
    changed = np.flatnonzero(np.asarray(res.alpha_branch).any(axis=1))
    assert changed.size > 2 and np.asarray(res.alpha_ambiguous).any(axis=1).sum() > changed.size
    for w in range(res.alpha.shape[0]):  # independently: the spectral radius of A + diag α, every window
        rho = np.max(np.abs(np.linalg.eigvals(np.asarray(res.A[w]) + np.diag(res.alpha[w]))))
        assert res.reed_radius[w] == pytest.approx(rho, rel=1e-12, abs=1e-14), w
    assert res.long_memory_unstable is not None  # 3 channels: the exact test on every window too
    for w in changed:
        assert res.long_memory_unstable[w] == stability_long_memory(res.alpha[w], np.asarray(res.A[w])).measure
    serial = estimate_recording(raw, parallel="serial", **kw)
    np.testing.assert_array_equal(res.reed_radius, serial.reed_radius)


_PARENT = os.getpid()
_REED_RADII = E._reed_radii


def _killed_reed_radii(alpha, A):
    """``_reed_radii`` in the parent; a worker process (forked) kills itself with SIGKILL."""
    if os.getpid() != _PARENT:
        os.kill(os.getpid(), signal.SIGKILL)
    return _REED_RADII(alpha, A)


def test_a_worker_killed_while_it_computes_verdicts_is_named(raw, monkeypatch):
    """Issue 22: a worker process killed in the verdicts' pool is a WorkerError naming the recording (a row of
    a cohort's failures table), not the pool's bare BrokenProcessPool."""
    from ecogsteer.errors import WorkerError

    monkeypatch.setattr(E, "_VERDICTS_PER_PROCESS", 1)
    monkeypatch.setattr(E, "_DISK_BLOCK", 5 * 3 * 3 * 8)
    monkeypatch.setattr(E, "_reed_radii", _killed_reed_radii)
    with pytest.raises(WorkerError, match="a worker process died abruptly while computing the stability verdicts"):
        estimate_recording(raw, window=0.5, chunk_windows=7, progress=False, history=0.5, coupling="ls",
                           parallel="auto", workers=2)


def test_runs_spill_into_their_own_folders_and_a_failure_leaves_none(raw, tmp_path, monkeypatch):
    kw = dict(window=0.5, chunk_windows=7, progress=False, history=0.5, t_max=12.0)
    first = estimate_recording(raw, spill_dir=tmp_path, **kw)
    A_first = np.array(first.A)
    second = estimate_recording(raw, spill_dir=tmp_path, window=1.0, progress=False, t_max=12.0)
    folders = sorted(p.name for p in tmp_path.iterdir())
    assert len(folders) == 2 and all(f.startswith("ecogsteer-spill-") for f in folders)
    assert first.A.filename != second.A.filename
    np.testing.assert_array_equal(first.A, A_first)  # the second run did not touch the first's files

    def fail(*args, **kwargs):
        raise RuntimeError("assembly failed")

    monkeypatch.setattr(E, "as_estimation_result", fail)
    with pytest.raises(RuntimeError, match="assembly failed"):
        estimate_recording(raw, spill_dir=tmp_path, **kw)
    assert sorted(p.name for p in tmp_path.iterdir()) == folders  # the failed run's folder is gone


def test_spill_dir_that_cannot_be_made_is_named(raw, tmp_path):
    from ecogsteer.errors import OutputError

    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(OutputError, match="spill_dir .*file"):
        estimate_recording(raw, spill_dir=tmp_path / "file" / "sub", window=0.5, progress=False, t_max=5.0)


def _estimate_in_a_daemon(raw):
    res = estimate_recording(raw, window=0.5, chunk_windows=7, progress=False, history=0.5, parallel="auto",
                             workers=2)
    return np.asarray(res.reed_radius)


def test_estimate_inside_a_daemonic_pool_worker_runs_serially(raw, monkeypatch):
    # a pool's worker may not start processes: the verdicts then run in it, with the same numbers
    import multiprocessing as mp

    monkeypatch.setattr(E, "_VERDICTS_PER_PROCESS", 1)  # inherited by the forked worker
    with mp.get_context("fork").Pool(1) as pool:
        got = pool.apply(_estimate_in_a_daemon, (raw,))
    ref = estimate_recording(raw, window=0.5, chunk_windows=7, progress=False, history=0.5, parallel="serial")
    np.testing.assert_array_equal(got, ref.reed_radius)


def test_a_full_disk_while_spilling_is_one_line_and_leaves_no_folder(raw, tmp_path):
    """A write of the windows' results that fails (here a file-size limit below the first field's file)
    is an OutputError saying so, not a raw OSError; the spill folder is removed."""
    import resource

    from ecogsteer.errors import OutputError

    old = resource.getrlimit(resource.RLIMIT_FSIZE)
    handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of a signal
    resource.setrlimit(resource.RLIMIT_FSIZE, (1024, old[1]))
    try:
        with pytest.raises(OutputError, match=r"cannot write the windows' results to .*: the file is larger "
                                              r"than allowed"):
            estimate_recording(raw, spill_dir=tmp_path, window=0.5, chunk_windows=7, progress=False,
                               history=0.5, t_max=12.0)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, old)
        signal.signal(signal.SIGXFSZ, handler)
    assert list(tmp_path.iterdir()) == []
