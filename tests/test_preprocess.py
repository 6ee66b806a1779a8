"""Preprocessing: filters against closed-form sinusoid amplitudes, CAR, resampling, bad channels."""

import json

import mne
import numpy as np
import pandas as pd
import pytest

from ecogsteer.preprocessing.preprocess import (
    ChannelStats,
    Preprocessing,
    bandpass,
    common_average,
    demean,
    detect_bad_channels,
    detect_bad_channels_chunked,
    notch,
    resample,
    resample_ratio,
)

CLIP = "eegio_pt01_ecog_clip/sub-0001_ses-seizure_task-monitor_acq-ecog_run-00_ieeg.edf"


def _amplitude(y, t, f):
    """Least-squares amplitude of the f-Hz sinusoid in each column of y."""
    basis = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return np.hypot(coef[0], coef[1])


def _db(ratio):
    return 20 * np.log10(ratio)


def test_notch_attenuates_line_keeps_signal():
    fs = 1000.0
    t = np.arange(int(20 * fs)) / fs
    x = np.column_stack([np.sin(2 * np.pi * 60 * t), 0.5 * np.sin(2 * np.pi * 10 * t + 0.3)])
    y = notch(x, fs, [60, 120])
    mid = slice(5000, 15000)  # away from the edges
    a60 = _amplitude(y[mid, 0], t[mid], 60)
    a10 = _amplitude(y[mid, 1], t[mid], 10)
    assert _db(a60 / 1.0) < -30
    assert abs(_db(a10 / 0.5)) < 1


def test_bandpass_pass_and_stop():
    fs = 500.0
    t = np.arange(int(20 * fs)) / fs
    x = np.column_stack([np.sin(2 * np.pi * 10 * t), np.sin(2 * np.pi * 150 * t), np.sin(2 * np.pi * 0.1 * t)])
    y = bandpass(x, fs, 1.0, 40.0)
    mid = slice(2500, 7500)
    assert abs(_db(_amplitude(y[mid, 0], t[mid], 10))) < 1
    assert _db(_amplitude(y[mid, 1], t[mid], 150)) < -30
    assert _db(_amplitude(y[mid, 2], t[mid], 0.1)) < -20
    with pytest.raises(ValueError, match=r"h_freq=300.*Nyquist"):
        bandpass(x, fs, 1.0, 300.0)
    with pytest.raises(ValueError, match=r"notch frequency 300 Hz.*Nyquist frequency 250 Hz"):
        notch(x, fs, [60, 300])


def test_common_average_and_demean():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 6)) + np.arange(6)
    y = common_average(x)
    np.testing.assert_allclose(y.sum(axis=1), 0, atol=1e-12)
    np.testing.assert_allclose(y, x - x.mean(axis=1)[:, None])
    np.testing.assert_allclose(demean(x).mean(axis=0), 0, atol=1e-12)
    with pytest.raises(ValueError, match="at least 2 channels"):
        common_average(x[:, :1])


def test_resample_length_and_content():
    fs, new = 1000.0, 250.0
    t = np.arange(1001) / fs
    x = np.column_stack([np.sin(2 * np.pi * 5 * t), np.cos(2 * np.pi * 3 * t)])
    y = resample(x, fs, new)
    assert y.shape == (251, 2)  # ceil(1001 / 4)
    tn = np.arange(251) / new
    ref = np.column_stack([np.sin(2 * np.pi * 5 * tn), np.cos(2 * np.pi * 3 * tn)])
    np.testing.assert_allclose(y[20:-20], ref[20:-20], atol=2e-3)
    assert resample_ratio(1000, 400) == (2, 5)
    assert resample(x, 500, 400).shape[0] == int(np.ceil(1001 * 4 / 5))
    with pytest.raises(ValueError, match="cannot resample"):
        resample_ratio(1000, 1000 / np.pi)


def _synthetic_bads(seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(5000, 10)) * 1e-4 * rng.uniform(0.7, 1.4, size=10)
    x[:, 3] = 2e-6  # flat (a constant offset)
    x[1000:2234, 5] = np.nan  # NaN stretch of 1234 samples
    x[:, 7] *= 100  # implausible amplitude (>= 50 x the median SD)
    x[:, 8] *= 8  # extreme but plausible amplitude (robust z > 5)
    names = [f"c{i}" for i in range(10)]
    return x, names


def test_detect_bad_channels_synthetic():
    x, names = _synthetic_bads()
    bads = detect_bad_channels(x, names)
    assert set(bads) == {"c3", "c5", "c7", "c8"}
    assert bads["c5"] == "non-finite: 1234 samples"
    assert bads["c3"].startswith("flat")
    assert bads["c7"].startswith("implausible: SD") and bads["c8"].startswith("extreme: SD")
    inf = x.copy()
    inf[7, 0] = np.inf
    assert detect_bad_channels(inf, names)["c0"] == "non-finite: 1 samples"


def test_channel_stats_chunked_equal_numpy():
    x, names = _synthetic_bads(1)
    chunks = [x[:1234], x[1234:1235], x[1235:4000], x[4000:]]
    finite_chunk = [bool(np.isfinite(c).all()) for c in chunks]
    assert any(finite_chunk) and not all(finite_chunk)  # both the plain and the masked reductions run
    s = ChannelStats.from_array(chunks[0])
    for c in chunks[1:]:
        s = s.merge(ChannelStats.from_array(c))
    finite = np.isfinite(x)
    for j in range(x.shape[1]):
        col = x[finite[:, j], j]
        assert s.count[j] == col.size and s.n_nonfinite[j] == x.shape[0] - col.size
        np.testing.assert_allclose(s.sd[j], col.std(), rtol=1e-10, atol=1e-18)
        np.testing.assert_allclose(s.ptp[j], np.ptp(col), rtol=1e-12)
    chunked, whole = detect_bad_channels_chunked(iter(chunks), names), detect_bad_channels(x, names)
    assert chunked.keys() == whole.keys() and {"c3", "c5", "c7"} <= set(whole)
    assert chunked["c5"] == whole["c5"] and chunked["c7"] == whole["c7"]


def test_detect_bad_channels_peak_to_peak_limit():
    rng = np.random.default_rng(7)
    x = rng.normal(size=(5000, 6)) * 1e-4
    x[2500, 2] = 5e-3  # one spike: barely changes the SD, but beyond a 4 mV peak-to-peak limit
    names = list("abcdef")
    assert detect_bad_channels(x, names) == {}  # default limit 1 V
    bads = detect_bad_channels(x, names, max_ptp=4e-3)
    assert list(bads) == ["c"] and bads["c"].startswith("implausible: peak-to-peak 0.005")


def test_detect_bad_channels_real_clip_with_bads(data_dir):
    path = data_dir / CLIP
    raw = mne.io.read_raw_edf(path, preload=True, verbose="error")
    names = [c.replace("POL ", "") for c in raw.ch_names]
    chans = pd.read_csv(str(path).replace("_ieeg.edf", "_channels.tsv"), sep="\t", keep_default_na=False)
    ecog = [i for i, n in enumerate(names) if not n.startswith("EKG")]
    x = raw.get_data(picks=ecog).T
    bads = detect_bad_channels(x, [names[i] for i in ecog])
    # the two channels with huge offsets (SD ~0.07-0.09 V vs ~3e-4 V) and the DC inputs (2.2 mV steps) are
    # found; no good channel is
    assert set(bads) == {"$G11", "$G12", "DC01", "DC09", "DC10", "DC11", "DC12"}
    assert all(bads[c].startswith("quantised") for c in bads if c.startswith("DC"))
    assert set(bads) <= set(chans.loc[chans.status == "bad", "name"])
    assert np.min(raw.get_data(picks=["POL $G11"])) < -6


def test_preprocessing_default_is_reed():
    p = Preprocessing()
    assert p.describe() == [
        {"step": "detect_bads", "flat_tol": 1e-3, "z_thresh": 5.0, "max_ptp": 1.0, "max_sd_ratio": 50.0,
         "drop_extreme": False, "keep_soz": True},
        {"step": "demean"},
    ]
    x, names = _synthetic_bads(2)
    y, fs, kept, bads, steps = p.apply(x, 250.0, names)
    assert fs == 250.0 and kept == ("c0", "c1", "c2", "c4", "c6", "c8", "c9")
    good = [0, 1, 2, 4, 6, 8, 9]
    np.testing.assert_allclose(y, x[:, good] - x[:, good].mean(axis=0))
    assert steps[0]["bad_channels"] == bads and set(bads) == {"c3", "c5", "c7"}
    # the extreme but plausible channel is reported and kept (the onset zone is often the extreme one)
    assert list(steps[0]["kept_channels"]) == ["c8"] and "kept: extreme amplitude" in steps[0]["kept_channels"]["c8"]
    json.dumps(steps)


def test_preprocessing_nonfinite_always_dropped():
    x, names = _synthetic_bads(3)
    p = Preprocessing(detect_bads=False, demean=False)
    y, _, kept, bads, steps = p.apply(x, 250.0, names)
    assert bads == {"c5": "non-finite: 1234 samples"} and "c5" not in kept
    assert np.all(np.isfinite(y)) and y.shape == (5000, 9)
    assert steps[0]["step"] == "drop_non_finite" and steps[0]["bad_channels"] == bads and len(steps) == 1
    assert all("kept: detection is off" in v for v in steps[0]["kept_channels"].values())
    with pytest.raises(ValueError, match="no channels left"):
        p.apply(np.full((100, 2), np.nan), 250.0, ["a", "b"])


def test_preprocessing_full_pipeline_recorded():
    rng = np.random.default_rng(4)
    fs = 1000.0
    t = np.arange(10_000) / fs
    x = rng.normal(size=(10_000, 4)) * 1e-4 + 1e-4 * np.sin(2 * np.pi * 60 * t)[:, None]
    p = Preprocessing(notch=[60], l_freq=1.0, h_freq=100.0, car=True, resample_to=250.0)
    y, fs_out, kept, bads, steps = p.apply(x, fs, list("abcd"))
    assert fs_out == 250.0 and y.shape == (2500, 4) and bads == {}
    assert [s["step"] for s in steps] == ["detect_bads", "notch", "bandpass", "car", "resample", "demean"]
    assert steps[1] == {"step": "notch", "freqs": [60.0]}
    assert steps[2] == {"step": "bandpass", "l_freq": 1.0, "h_freq": 100.0}
    ref = resample(common_average(bandpass(notch(x, fs, [60]), fs, 1.0, 100.0)), fs, 250.0)
    np.testing.assert_allclose(y, ref - ref.mean(axis=0), atol=1e-15)
    np.testing.assert_allclose(y.sum(axis=1), 0, atol=1e-15)
    json.dumps(p.describe())


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (dict(l_freq=40, h_freq=10), r"l_freq=40 must be below h_freq=10"),
        (dict(notch=[-60]), r"Preprocessing\.notch"),
        (dict(resample_to=0), r"Preprocessing\.resample_to"),
        (dict(car="yes"), r"Preprocessing\.car must be a bool"),
        (dict(flat_tol=2), r"flat_tol"),
    ],
)
def test_preprocessing_validation(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        Preprocessing(**kwargs)


def test_shape_errors_name_the_problem():
    with pytest.raises(ValueError, match=r"x must be 2-D \(samples, channels\), got shape \(10,\)"):
        demean(np.zeros(10))
    with pytest.raises(ValueError, match=r"non-finite samples in channel 1"):
        notch(np.column_stack([np.zeros(100), np.full(100, np.nan)]), 250.0, [60])
    with pytest.raises(ValueError, match=r"3 channel names given for data with 2 channels"):
        Preprocessing().apply(np.zeros((10, 2)), 100.0, ["a", "b", "c"])


def test_triage_keeps_onset_zone_and_extreme_channels():
    p = Preprocessing()
    found = {"a": "non-finite: 3 samples", "b": "flat: SD 0", "c": "extreme: SD 2 is 1.7 x median (robust z 5.3 > 5)",
             "d": "implausible: SD 9 is 80 x median (>= 50 x)", "e": "extreme: SD 3", "f": "flat: SD 0"}
    dropped, kept = p.triage(found, soz=["a", "c", "d"])
    # nothing found is lost; onset-zone channels are kept unless non-finite, and say so
    assert set(dropped) | set(kept) == set(found) and not set(dropped) & set(kept)
    assert dropped == {"a": "non-finite: 3 samples (seizure-onset-zone channel)", "b": "flat: SD 0",
                       "f": "flat: SD 0"}
    assert kept["c"].endswith("(kept: extreme amplitude is reported, not dropped; seizure-onset-zone channel)")
    assert kept["d"].endswith("(kept: seizure-onset-zone channel)")
    assert "kept: extreme amplitude" in kept["e"]
    # the user can drop extreme channels, and onset-zone ones too
    dropped, kept = Preprocessing(drop_extreme=True, keep_soz=False).triage(found, soz=["a", "c", "d"])
    assert set(dropped) == set(found) and dropped["c"].endswith("(seizure-onset-zone channel)") and not kept
    dropped, kept = Preprocessing(drop_extreme=True).triage(found, soz=["c"])
    assert "e" in dropped and kept == {"c": found["c"] + " (kept: seizure-onset-zone channel)"}
