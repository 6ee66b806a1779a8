"""Windows: bound arithmetic, streaming reads, history, preprocessing with margins."""

import mne
import numpy as np
import pytest
import scipy.io

from ecogsteer.io.recording import RecordingError, read_recording
from ecogsteer.preprocessing.preprocess import Preprocessing, bandpass, notch, resample
from ecogsteer.io.windows import Window, iter_windows, window_bounds

NEUROVISTA = "neurovista_karoly_2ch_seizures/Seizure_1.mat"
RAW_ONLY = Preprocessing(detect_bads=False, demean=False)


def test_window_bounds_overlap_arithmetic():
    # 10 s at 100 Hz, 2 s windows every 0.5 s: starts 0, 50, ..., 800 (17 windows)
    starts, stops = window_bounds(1000, 100.0, 2.0, 0.5)
    np.testing.assert_array_equal(starts, np.arange(0, 801, 50))
    np.testing.assert_array_equal(stops, np.arange(200, 1001, 50))
    # default step = window: 3 windows of 3 s in 10 s, the last second unused
    starts, stops = window_bounds(1000, 100.0, 3.0)
    assert starts.tolist() == [0, 300, 600] and stops.tolist() == [300, 600, 900]
    # a window exactly as long as the recording
    assert [a.tolist() for a in window_bounds(1000, 100.0, 10.0)] == [[0], [1000]]


@pytest.mark.parametrize(
    "args, pattern",
    [
        ((1000, 100.0, 20.0), r"window=20.0 s \(2000 samples\) is longer than the recording \(1000 samples, 10 s\)"),
        ((1000, 100.0, 0.0), r"window must be a positive number of seconds"),
        ((1000, 100.0, -1.0), r"window must be a positive"),
        ((1000, 100.0, 1.0, 0.0), r"step must be a positive"),
        ((1000, 100.0, 0.02), r"window=0.02 s is 2 samples at 100 Hz; at least 4"),
        ((1000, 100.0, 1.0, 0.001), r"step=0.001 s is shorter than one sample"),
    ],
)
def test_window_bounds_errors(args, pattern):
    with pytest.raises(ValueError, match=pattern):
        window_bounds(*args)


def test_array_windows_history_and_demean():
    rng = np.random.default_rng(0)
    x = (rng.normal(size=(1000, 3)) + [1.0, -2.0, 5.0]) * 1e-4  # volts
    ws = list(iter_windows(x, 100.0, window=2.0, step=1.0, history=0.5))
    assert len(ws) == 9 and all(isinstance(w, Window) for w in ws)
    for w in ws:
        a, b = w.index * 100, w.index * 100 + 200
        assert (w.start, w.stop, w.t_start, w.t_stop) == (a, b, a / 100, b / 100)
        mu = x[a:b].mean(axis=0)
        np.testing.assert_allclose(w.data, x[a:b] - mu, atol=1e-16)
        h = min(50, a)  # only the samples that exist
        np.testing.assert_allclose(w.history, x[a - h : a] - mu, atol=1e-16)
        assert w.channels == ("ch1", "ch2", "ch3") and w.sfreq == 100.0
    assert ws[0].history.shape == (0, 3) and ws[1].history.shape == (50, 3)
    # zero history (Reed et al.): no memory
    assert all(w.history is None for w in iter_windows(x, 100.0, window=2.0, history=0))
    # the default: as many preceding samples as the window is long, where the recording has them
    hs = [w.history.shape[0] for w in iter_windows(x, 100.0, window=2.0, step=1.0)]
    assert hs == [0, 100] + [200] * 7
    # history as long as the window
    w3 = list(iter_windows(x, 100.0, window=2.0, history="window", preprocessing=RAW_ONLY))[3]
    assert w3.start == 600  # step defaults to the window
    np.testing.assert_array_equal(w3.history, x[400:600])
    np.testing.assert_array_equal(w3.data, x[600:800])


def test_t_min_t_max():
    x = np.random.default_rng(1).normal(size=(1000, 2))
    ws = list(iter_windows(x, 100.0, window=1.0, t_min=2.0, t_max=5.5, history=0.2, preprocessing=RAW_ONLY))
    assert [w.start for w in ws] == [200, 300, 400]
    np.testing.assert_array_equal(ws[0].history, x[180:200])  # history may reach before t_min
    with pytest.raises(ValueError, match=r"array: t_min=5.0, t_max=2.0"):
        iter_windows(x, 100.0, window=1.0, t_min=5.0, t_max=2.0)


def _fif(tmp_path, x, sfreq, names=None):
    names = names or [f"G{i + 1}" for i in range(x.shape[1])]
    raw = mne.io.RawArray(x.T, mne.create_info(names, sfreq, "ecog"), verbose="error")
    path = tmp_path / "rec_raw.fif"
    raw.save(path, fmt="double", verbose="error")
    return path


def test_streaming_reads_one_window_at_a_time(tmp_path, read_calls):
    rng = np.random.default_rng(2)
    x = rng.normal(size=(6000, 4)) * 1e-4
    rec = read_recording(_fif(tmp_path, x, 200.0))
    assert rec.raw.preload is False
    calls = read_calls
    it = iter_windows(rec, window=2.0, step=1.0, history=0.5, chunk_seconds=10.0)
    # the bad-channel scan: consecutive chunks of at most 10 s covering the file
    assert calls == [(a, min(a + 2000, 6000)) for a in range(0, 6000, 2000)]
    calls.clear()
    ws = []
    for w in it:
        ws.append(w)
        # exactly one read per window, covering only the window and its history, and of those only the
        # samples the window before did not read (its overlap is reused)
        lo = max(0, w.start - 100) if len(ws) == 1 else ws[-2].stop
        assert calls[-1] == (lo, w.stop) and len(calls) == len(ws)
    assert len(ws) == 29 and rec.raw.preload is False
    np.testing.assert_allclose(ws[5].data, x[1000:1400] - x[1000:1400].mean(axis=0), atol=1e-18)


def test_filtered_windows_equal_filtered_signal():
    rng = np.random.default_rng(3)
    fs = 250.0
    x = rng.normal(size=(5000, 3))
    p = Preprocessing(l_freq=1.0, h_freq=40.0, notch=[50.0], detect_bads=False, demean=False)
    ref = bandpass(notch(x, fs, [50.0]), fs, 1.0, 40.0)
    ws = list(iter_windows(x, fs, window=4.0, step=3.0, history=1.0, preprocessing=p))
    assert len(ws) == 6
    for w in ws:
        np.testing.assert_allclose(w.data, ref[w.start : w.stop], atol=1e-9)
        np.testing.assert_allclose(w.history, ref[max(0, w.start - 250) : w.start], atol=1e-9)
    assert [s["step"] for s in ws[0].steps] == ["drop_non_finite", "notch", "bandpass"]


def test_resampled_windows_equal_resampled_signal():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(4000, 2))
    p = Preprocessing(resample_to=100.0, detect_bads=False, demean=False)
    ref = resample(x, 400.0, 100.0)
    ws = list(iter_windows(x, 400.0, window=2.0, step=1.0, history=0.5, preprocessing=p))
    for w in ws:
        a = w.start // 4
        assert w.sfreq == 100.0 and w.data.shape == (200, 2)
        np.testing.assert_allclose(w.data, ref[a : a + 200], atol=1e-12)
        np.testing.assert_allclose(w.history, ref[max(0, a - 50) : a], atol=1e-12)


def test_bad_channels_dropped_before_windows(tmp_path):
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3000, 5)) * 1e-4
    x[1200:1300, 1] = np.nan  # NaN stretch in G2
    x[:, 3] = 0.0  # flat G4
    rec = read_recording(_fif(tmp_path, x, 100.0))
    ws = list(iter_windows(rec, window=5.0))
    assert len(ws) == 6 and all(w.channels == ("G1", "G3", "G5") for w in ws)
    assert all(np.all(np.isfinite(w.data)) for w in ws)
    dropped = ws[0].steps[0]["bad_channels"]
    assert dropped["G2"] == "non-finite: 100 samples" and dropped["G4"].startswith("flat")
    # without detection the NaN channel is still dropped (never propagated), the flat one kept
    ws = list(iter_windows(rec, window=5.0, preprocessing=Preprocessing(detect_bads=False)))
    assert ws[0].channels == ("G1", "G3", "G4", "G5")
    assert ws[0].steps[0] == {"step": "drop_non_finite", "bad_channels": {"G2": "non-finite: 100 samples"},
                              "kept_channels": {"G4": ws[0].steps[0]["kept_channels"]["G4"]}}
    assert ws[0].steps[0]["kept_channels"]["G4"].endswith("(kept: detection is off)")


def test_window_errors_name_the_file(tmp_path):
    x = np.random.default_rng(6).normal(size=(300, 2)) * 1e-4
    rec = read_recording(_fif(tmp_path, x, 100.0))
    with pytest.raises(RecordingError, match=r"rec_raw\.fif: window=5.0 s \(500 samples\) is longer than the recording \(300 samples, 3 s\)"):
        iter_windows(rec, window=5.0)
    with pytest.raises(RecordingError, match=r"rec_raw\.fif: sfreq=250.*100 Hz"):
        iter_windows(rec, 250.0, window=1.0)
    with pytest.raises(ValueError, match=r"array: no channels left"):
        iter_windows(np.full((300, 2), np.nan), 100.0, window=1.0)
    with pytest.raises(ValueError, match=r"history must be"):
        iter_windows(x, 100.0, window=1.0, history=-1)
    with pytest.raises(ValueError, match=r"needs sfreq="):
        iter_windows(x, window=1.0)


def test_neurovista_windows_around_onset(data_dir):
    path = data_dir / NEUROVISTA
    rec = read_recording(path, sfreq=400, onset=300)
    ws = list(iter_windows(rec, window=1.0, t_min=rec.onset - 10, t_max=rec.onset + 10))
    assert len(ws) == 20 and ws[10].t_start == 300.0 and ws[0].steps[0]["bad_channels"] == {}
    ref = scipy.io.loadmat(path)["Seizure"] * 1e-6
    seg = ref[120_000:120_400]
    np.testing.assert_allclose(ws[10].data, seg - seg.mean(axis=0), rtol=1e-12, atol=1e-18)


def test_one_plan_for_streaming_and_batch(tmp_path):
    """Issue 10, item 7: a NaN at 0.5 s, t_min = 1 s, history = 1 s.

    The windows read their history from 0 … 1 s, so the channel must be dropped by both paths
    (the batch path used to scan only [t_min, t_max) and then fail inside a window)."""
    from ecogsteer.pipeline.batch import prepare_job
    from ecogsteer.io.windows import iter_plan, plan_windows
    from ecogsteer.pipeline.estimate import estimate_recording

    rng = np.random.default_rng(8)
    x = rng.normal(size=(600, 3)) * 1e-4
    x[50, 1] = np.nan  # 0.5 s at 100 Hz, in channel "b"
    raw = mne.io.RawArray(x.T, mne.create_info(["a", "b", "c"], 100.0, "ecog"), verbose="error")
    raw.save(tmp_path / "nan_raw.fif", fmt="double", verbose="error")
    rec = read_recording(tmp_path / "nan_raw.fif")
    stream = list(iter_windows(rec, window=1.0, t_min=1.0, history=1.0))
    assert stream[0].channels == ("a", "c") and stream[0].history.shape == (100, 2)
    used, job, bads = prepare_job(rec, window=1.0, step=None, history=1.0, preprocessing=Preprocessing(),
                                  fit_kwargs={}, t_min=1.0)
    assert bads == {"b": "non-finite: 1 samples"} and used.channels == ("a", "c")
    plan, src = plan_windows(rec, window=1.0, history=1.0, t_min=1.0)
    assert plan.scan == (0, 600) and plan.bad_channels == bads
    np.testing.assert_array_equal(job.plan.starts, plan.starts)
    assert (job.plan.n_hist, job.plan.pad, job.plan.scan) == (plan.n_hist, plan.pad, plan.scan)
    batch = list(iter_plan(used, job.plan))
    assert len(batch) == len(stream) == 5
    for s, b in zip(stream, batch):
        assert (s.index, s.start, s.stop) == (b.index, b.start, b.stop)
        np.testing.assert_array_equal(s.data, b.data)
        np.testing.assert_array_equal(s.history, b.history)
    r = estimate_recording(rec, window=1.0, t_min=1.0, history=1.0, ci=False, holdout=0, progress=False)
    assert r.channels == ("a", "c") and r.bad_channels["b"] == "non-finite: 1 samples"
    assert r.settings["history_samples"] == 100
    # with zero history the NaN is not read: the channel stays
    assert plan_windows(rec, window=1.0, history=0, t_min=1.0)[0].channels == ("a", "b", "c")
    # a window of a plan read from the wrong source is an error, not a silent misalignment
    with pytest.raises(ValueError, match="not the plan's"):
        next(iter_plan(rec, job.plan))
