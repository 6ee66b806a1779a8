"""Fast paths outside the window fits (issue 23) against their reference paths.

* the windows read with the overlap of the segment before reused vs every segment read whole;
* the bad-channel scan's statistics of a finite chunk (three passes) vs the masked route;
* the resolution on disk when no row takes another mode (the file of ``A`` kept) vs in memory;
* the bad-channel scan reading its next chunk in a thread vs one chunk after the other;
* `estimates.npz` written in a thread beside the text files vs one file after the other.
"""

import mne
import numpy as np
import pytest

from ecogsteer.io.recording import read_recording
from ecogsteer.io.windows import _generate, _plan
from ecogsteer.pipeline import estimate as E
from ecogsteer.pipeline.batch import new_npy
from ecogsteer.preprocessing.preprocess import ChannelStats, Preprocessing


@pytest.fixture(scope="module")
def fif(tmp_path_factory):
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.standard_normal((4000, 5)), axis=0) * 1e-5
    raw = mne.io.RawArray(x.T, mne.create_info([f"G{i}" for i in range(5)], 200.0, "ecog"), verbose="error")
    path = tmp_path_factory.mktemp("rec") / "rec_raw.fif"
    raw.save(path, fmt="single", verbose="error")
    return path


@pytest.mark.parametrize("window, step, history, prep", [
    (1.0, None, "window", Preprocessing()),
    (2.0, 0.5, 1.0, Preprocessing()),  # overlapping windows
    (1.0, 1.5, 0.25, Preprocessing()),  # gaps: nothing to reuse
    (1.0, None, "window", Preprocessing(l_freq=1.0, h_freq=40.0, car=True)),  # filter margins
    (1.0, None, 0, Preprocessing(demean=False)),
])
def test_windows_with_the_overlap_reused_equal_every_segment_read_whole(fif, window, step, history, prep):
    rec = read_recording(fif)
    plan, src = _plan(rec, None, None, window=window, step=step, history=history, preprocessing=prep)
    fast = list(_generate(src, plan, 0, plan.n_windows))
    ref = list(_generate(src, plan, 0, plan.n_windows, reuse=False))
    assert len(fast) == len(ref) == plan.n_windows > 3
    for a, b in zip(fast, ref):
        assert a.index == b.index and a.start == b.start and a.stop == b.stop
        assert np.array_equal(a.data, b.data)
        assert (a.history is None) == (b.history is None)
        if a.history is not None:
            assert np.array_equal(a.history, b.history)
    # a chunk starting inside the recording reads its first segment whole
    for a, b in zip(_generate(src, plan, 2, plan.n_windows), ref[2:]):
        assert np.array_equal(a.data, b.data)


@pytest.mark.parametrize("shape", [(1, 3), (2, 3), (500, 7)])
def test_steps_of_a_finite_chunk_equal_the_masked_route(shape):
    rng = np.random.default_rng(shape[0])
    a = np.round(rng.standard_normal(shape) * 3)  # repeated values: equal steps
    a[:, 0] = 1.5  # a flat channel
    got = ChannelStats._steps_finite(a)
    ref = ChannelStats._steps(a, np.isfinite(a))
    for g, r in zip(got, ref):
        assert g.dtype == r.dtype and np.array_equal(g, r)
    s = ChannelStats.from_array(a)
    assert np.array_equal(s.count, np.full(shape[1], shape[0]))
    assert np.array_equal(s.mean, a.mean(axis=0)) and np.array_equal(s.minimum, a.min(axis=0))
    assert np.array_equal(s.maximum, a.max(axis=0)) and np.array_equal(s.n_nonfinite, np.zeros(shape[1], int))
    np.testing.assert_allclose(s.m2, ((a - a.mean(axis=0)) ** 2).sum(axis=0), rtol=1e-12, atol=1e-12)
    for g, r in zip((s.n_steps, s.n_equal, s.min_step), ref):
        assert np.array_equal(g, r)


def test_chunk_with_non_finite_or_overflowing_samples_takes_the_masked_route():
    a = np.arange(20.0).reshape(10, 2)
    a[3, 1] = np.nan
    s = ChannelStats.from_array(a)
    assert s.n_nonfinite.tolist() == [0, 1] and s.count.tolist() == [10, 9]
    big = np.full((4, 2), 1e308)  # finite, but the sum overflows
    with np.errstate(over="ignore"):
        s = ChannelStats.from_array(big)
    assert s.count.tolist() == [4, 4] and s.n_equal.tolist() == [3, 3]


def test_resolution_on_disk_without_other_modes_keeps_the_file_of_A(tmp_path):
    rng = np.random.default_rng(1)
    W, n, M = 11, 3, 2
    A = rng.standard_normal((W, n, n))
    alpha_modes = np.full((W, n, M), np.nan)
    alpha_modes[..., 0] = rng.uniform(0.2, 1.2, (W, n))
    choice = np.zeros((W, n), np.int8)
    alpha = alpha_modes[..., 0]
    ref = E._resolved_A({"A": A, "mode_index": np.zeros((0, 3), int), "mode_A": np.zeros((0, n)),
                         "alpha_modes": alpha_modes}, choice)
    offset = new_npy(tmp_path / "A.npy", A.shape, A.dtype)
    with open(tmp_path / "A.npy", "r+b") as fh:
        fh.seek(offset)
        fh.write(A.tobytes())
    est = {"A": np.load(tmp_path / "A.npy", mmap_mode="r"), "mode_index": np.zeros((0, 3), int),
           "mode_A": np.zeros((0, n)), "alpha_modes": alpha_modes}
    got_A, got_plus = E._resolve_on_disk(est, choice, alpha, lambda ws, A_ws: None, np.zeros(0, int))
    np.testing.assert_array_equal(got_A, ref)
    np.testing.assert_array_equal(got_plus, ref + alpha[:, :, None] * np.eye(n))
    assert str(got_A.filename).endswith("A.npy") and not got_A.flags.writeable
    assert not (tmp_path / "A_resolved.npy").exists()


def test_scan_reading_ahead_equals_the_scan_chunk_after_chunk(tmp_path, read_calls):
    rng = np.random.default_rng(9)
    x = rng.standard_normal((5000, 6)) * 1e-5
    x[:, 2] = 0.0  # flat
    x[:, 4] *= 400  # extreme
    raw = mne.io.RawArray(x.T, mne.create_info([f"G{i}" for i in range(6)], 250.0, "ecog"), verbose="error")
    path = tmp_path / "scan_raw.fif"
    raw.save(path, fmt="double", verbose="error")
    rec = read_recording(path)
    calls = read_calls
    ref = rec.find_bad_channels(100, 4900, chunk_seconds=3.0, read_ahead=False)
    ref_calls, calls[:] = list(calls), []
    got = rec.find_bad_channels(100, 4900, chunk_seconds=3.0)
    assert got == ref and "G2" in got
    assert calls == ref_calls == [(a, min(a + 750, 4900)) for a in range(100, 4900, 750)]


@pytest.mark.parametrize("spill", [False, True])
def test_estimates_written_concurrently_equal_the_files_written_one_after_the_other(fif, tmp_path, spill):
    from ecogsteer.pipeline.estimate import estimate_recording, write_estimates

    result = estimate_recording(fif, window=1.0, estimator="wavelet", progress=False,
                                spill_dir=tmp_path / "spill" if spill else None)
    fast = write_estimates(tmp_path / "fast", result)
    ref = write_estimates(tmp_path / "ref", result, concurrent=False)
    assert fast.keys() == ref.keys()
    for key in ("windows", "channels", "json"):
        assert fast[key].read_bytes() == ref[key].read_bytes(), key
    with np.load(fast["estimates"]) as zf, np.load(ref["estimates"]) as zr:  # (the archive has dates)
        assert zf.files == zr.files
        for key in zr.files:
            assert zf[key].dtype == zr[key].dtype and np.array_equal(zf[key], zr[key], equal_nan=zr[key].dtype.kind == "f"), key
