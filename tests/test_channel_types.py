"""Channels that are not ECoG (issue 20): DC inputs, triggers, EKG and empty slots, by type, name and signal."""

import shutil

import numpy as np
import pytest

from ecogsteer.preprocessing.preprocess import ChannelStats, classify_channels, detect_bad_channels_chunked


def _channels(seed=0, K=4000):
    rng = np.random.default_rng(seed)
    ecog = 3e-4 * rng.standard_normal((K, 4))
    ecog = np.round(ecog / 1e-7) * 1e-7  # a 0.1 µV ADC: quantised far below the signal's spread
    slow = 2e-3 * np.sin(2 * np.pi * np.arange(K) / 800) + 1e-3 * rng.standard_normal(K)
    dc = np.round(slow / 2.2e-3) * 2.2e-3  # a DC input in 2.2 mV steps (an 'extreme' SD too)
    trig = np.where((np.arange(K) // 500) % 2 == 0, 0.0, 4e-4)  # a square trigger: mostly equal samples
    return np.column_stack([ecog, dc, trig]), ["G1", "G2", "G3", "G4", "AUX", "TTL"]


def test_quantised_and_step_like_channels_are_named_with_their_reason():
    x, names = _channels()
    found = classify_channels(ChannelStats.from_array(x), names)
    assert set(found) == {"AUX", "TTL"}
    assert found["TTL"].startswith("step-like: 100 % of successive samples are equal")
    assert found["AUX"].startswith("quantised: its smallest step between samples is")
    step = 2.2e-3 / x[:, 4].std()
    assert f"{step:.2g} x its SD" in found["AUX"]
    # chunk by chunk, the same verdicts (counts and smallest step merge across chunks)
    chunked = detect_bad_channels_chunked((x[i : i + 700] for i in range(0, len(x), 700)), names)
    assert chunked == found


@pytest.mark.usefixtures("data_dir")
def test_nihon_kohden_dc_inputs_and_ekg_are_excluded_by_name_and_by_signal(data_dir, tmp_path):
    import mne

    from ecogsteer.io.recording import Recording, read_recording
    from ecogsteer.pipeline.estimate import channel_table, estimate_recording

    edf = next((data_dir / "eegio_pt01_ecog_clip").glob("*_ieeg.edf"))
    alone = tmp_path / "x.edf"  # without its BIDS sidecars: only the file's own names and signals
    shutil.copy(edf, alone)
    res = estimate_recording(read_recording(alone), window=1.0, progress=False, t_max=3.0)
    rows = {r["channel"]: r for r in channel_table(res)}
    for c in ("DC01", "DC09", "DC10", "DC11", "DC12"):
        assert rows[c]["status"] == "excluded" and "DC input" in rows[c]["detection"], rows[c]
    for c in ("EKG1", "EKG2"):
        assert rows[c]["status"] == "excluded" and "electrocardiogram" in rows[c]["detection"]
    for c in ("$G11", "$G12"):  # huge offsets: implausible (and step-like, the lesser reason)
        assert rows[c]["status"] == "dropped" and rows[c]["detection"].startswith("implausible")
    assert not {"DC01", "EKG1", "$G11"} & set(res.channels)
    # a file that types its DC inputs as ECoG: they are found by their signal
    raw = mne.io.read_raw_edf(alone, preload=True, verbose="error")
    raw.rename_channels(lambda c: c.replace("POL ", ""))
    raw.set_channel_types({c: "ecog" for c in raw.ch_names}, on_unit_change="ignore", verbose="error")
    res = estimate_recording(Recording.from_raw(raw), window=1.0, progress=False, t_max=3.0)
    rows = {r["channel"]: r for r in channel_table(res)}
    for c in ("DC01", "DC09", "DC10", "DC11", "DC12"):
        assert rows[c]["status"] == "dropped" and rows[c]["detection"].startswith("quantised"), rows[c]
    analysed = [r for r in rows.values() if r["status"] == "analysed"]
    assert len(analysed) >= 85  # the ECoG channels are not touched by the new rules
