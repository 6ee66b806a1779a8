"""Reading recordings: real files, synthesized files of every format, bad inputs, privacy."""

import datetime
import json
import logging
import shutil

import h5py
import mne
import numpy as np
import pandas as pd
import pytest
import scipy.io

from ecogsteer.io.recording import SUPPORTED_EXTENSIONS, Recording, RecordingError, read_recording

CLIP = "eegio_pt01_ecog_clip/sub-0001_ses-seizure_task-monitor_acq-ecog_run-00_ieeg.edf"
CLIP_BADS = {"DC01", "DC09", "DC10", "DC11", "DC12", "$G11", "$G12", "N/A"}
NEUROVISTA = "neurovista_karoly_2ch_seizures/Seizure_1.mat"
PT01_RDA = "ds003029_pt01_sz1_ezfragility/pt01EcoG.rda"

SECRET_NAME = ("Zebulon", "Quackenbush")
SECRET_BIRTHDAY = datetime.date(1971, 2, 3)
SECRET_ID = "PX998877"


def _raw(n_ch=4, n=2500, sfreq=250.0, types=None, names=None, seed=0):
    rng = np.random.default_rng(seed)
    names = names or [f"G{i + 1}" for i in range(n_ch)]
    info = mne.create_info(names, sfreq, types or "ecog")
    return mne.io.RawArray(rng.normal(size=(len(names), n)) * 1e-4, info, verbose="error")


# --------------------------------------------------------------------------- real recordings


def test_neurovista_mat(data_dir):
    path = data_dir / NEUROVISTA
    rec = read_recording(path, sfreq=400, onset=300)
    assert rec.format == "mat"
    assert rec.sfreq == 400.0
    assert rec.n_samples == 171462 and rec.n_channels == 2
    assert rec.duration == pytest.approx(428.655)
    assert rec.channels == ("ch1", "ch2")
    assert (rec.onset, rec.offset, rec.onset_source) == (300.0, None, "user")
    ref = scipy.io.loadmat(path)["Seizure"] * 1e-6  # stored µV, samples × channels
    got = rec.get_data()
    assert got.shape == (171462, 2) and got.dtype == np.float64
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(rec.get_data(120_000, 120_400), ref[120_000:120_400])


def test_neurovista_needs_sfreq(data_dir):
    with pytest.raises(RecordingError, match=r"Seizure_1\.mat.*'Seizure'.*sfreq="):
        read_recording(data_dir / NEUROVISTA)


@pytest.mark.filterwarnings("ignore:Missing constructor for R class")
def test_pt01_rda(data_dir):
    import rdata

    path = data_dir / PT01_RDA
    rec = read_recording(path)
    assert rec.format == "rda"
    assert (rec.sfreq, rec.n_samples, rec.n_channels) == (1000.0, 3001, 84)
    assert rec.onset == pytest.approx(1.0) and rec.onset_source == "annotation" and rec.offset is None
    # independent parse (the data README's snippet)
    obj = rdata.conversion.convert(rdata.parser.parse_file(path))["pt01EcoG"]
    names = [str(c) for c in obj.table.coords["dim_0"].values]
    assert rec.channels == tuple(names)
    assert names[:4] == ["G1", "G2", "G3", "G4"] and names[-1] == "SLT4"
    np.testing.assert_allclose(rec.get_data(), np.asarray(obj.table.values).T * 1e-9, rtol=1e-15)
    assert "PT01" not in json.dumps(rec.info_summary())


def test_edf_clip_with_sidecars(data_dir):
    path = data_dir / CLIP
    rec = read_recording(path)
    assert rec.format == "edf"
    assert len(rec.raw.ch_names) == 98
    assert not any(c.startswith("POL") for c in rec.raw.ch_names)
    assert set(rec.bad_channels) == CLIP_BADS
    assert all(v == "channels.tsv: bad" for v in rec.bad_channels.values())
    types = dict(zip(rec.raw.ch_names, rec.raw.get_channel_types()))
    assert types["EKG1"] == types["EKG2"] == "ecg"
    assert "EKG1" not in rec.channels and "EKG2" not in rec.channels
    assert rec.n_channels == 98 - 8 - 2 == 88
    assert set(rec.channel_types) == {"ecog"}
    assert rec.sfreq == 1000.0 and rec.n_samples == 15500 and rec.duration == 15.5
    assert rec.onset is None and rec.onset_source is None  # no seizure marks in this clip
    assert rec.raw.preload is False
    # values against an independent read of the file
    ref = mne.io.read_raw_edf(path, verbose="error")
    idx = [ref.ch_names.index("POL " + c) for c in rec.channels[:5]]
    np.testing.assert_array_equal(rec.get_data(1000, 1500)[:, :5], ref.get_data(picks=idx, start=1000, stop=1500).T)


def test_edf_clip_channel_selection(data_dir):
    path = data_dir / CLIP
    assert read_recording(path, channels=["ATT1", "G1"]).channels == ("ATT1", "G1")
    assert read_recording(path, n_channels=3).channels == ("G1", "G2", "G3")
    assert read_recording(path, channel_types=("ecg",)).channels == ("EKG1", "EKG2")
    with pytest.raises(RecordingError, match=r"_ieeg\.edf.*'G100'.*close matches.*G10"):
        read_recording(path, channels=["G100"])
    with pytest.raises(RecordingError, match=r"'\$G11' is bad \(channels.tsv: bad\)"):
        read_recording(path, channels=["$G11"])
    with pytest.raises(RecordingError, match=r"_ieeg\.edf.*no channels left.*seeg"):
        read_recording(path, channel_types=("seeg",))
    with pytest.raises(RecordingError, match=r"n_channels=500 but only 88"):
        read_recording(path, n_channels=500)


def test_edf_clip_detect_bads_scan(data_dir, tmp_path):
    # without channels.tsv the clip's $G11/$G12 (offsets near -6 V) are found by the scan
    shutil.copy(data_dir / CLIP, tmp_path / "clip.edf")
    rec = read_recording(tmp_path / "clip.edf", detect_bads=True)
    assert set(rec.bad_channels) == {"$G11", "$G12"}
    assert all(r.startswith("implausible: SD") for r in rec.bad_channels.values())
    # EKG1/2 and the DC inputs DC01, DC09-DC12 are not ECoG by their names
    assert "EKG1" not in rec.channels and "DC01" not in rec.channels and rec.n_channels == 98 - 2 - 2 - 5


def test_bids_tree_of_real_clip(data_dir, tmp_path):
    # the same clip laid out as a real BIDS tree goes through mne-bids
    ieeg = tmp_path / "bids" / "sub-0001" / "ses-seizure" / "ieeg"
    ieeg.mkdir(parents=True)
    for p in (data_dir / "eegio_pt01_ecog_clip").glob("sub-0001_*"):
        shutil.copy(p, ieeg / p.name)
    shutil.copy(data_dir / "eegio_pt01_ecog_clip" / "dataset_description.json", tmp_path / "bids")
    rec = read_recording(tmp_path / "bids")
    assert rec.format == "bids"
    assert set(rec.bad_channels) == CLIP_BADS
    assert rec.n_channels == 88 and "EKG2" not in rec.channels


# --------------------------------------------------------------------------- synthesized files


def test_privacy_edf_header(tmp_path, caplog):
    raw = _raw()
    raw.set_meas_date(datetime.datetime(2021, 3, 4, 5, 6, 7, tzinfo=datetime.timezone.utc))
    raw.info["subject_info"] = {
        "first_name": SECRET_NAME[0], "last_name": SECRET_NAME[1], "birthday": SECRET_BIRTHDAY, "his_id": SECRET_ID,
    }
    path = tmp_path / "patient.edf"
    mne.export.export_raw(path, raw, verbose="error")
    header = path.read_bytes()[:256].decode("ascii")
    assert SECRET_NAME[1] in header and "03-FEB-1971" in header and SECRET_ID in header  # precondition

    with caplog.at_level(logging.DEBUG):
        rec = read_recording(path)
    secrets = [*SECRET_NAME, SECRET_ID, "1971", "03-FEB", "2021"]
    texts = {
        "repr": repr(rec),
        "summary": json.dumps(rec.info_summary()),
        "info": repr(rec.raw.info) + str({k: rec.raw.info[k] for k in rec.raw.info}),
        "log": caplog.text,
    }
    for where, text in texts.items():
        for s in secrets:
            assert s not in text, (s, where)
    assert rec.raw.info["subject_info"] is None
    assert rec.raw.info["meas_date"].year == 2000

    kept = read_recording(path, keep_identifiers=True)
    si = kept.raw.info["subject_info"]
    assert (si["first_name"], si["last_name"], si["his_id"]) == (*SECRET_NAME, SECRET_ID)
    assert si["birthday"] == SECRET_BIRTHDAY
    assert kept.raw.info["meas_date"].year == 2021
    assert SECRET_NAME[1] not in repr(kept) + json.dumps(kept.info_summary())


def test_edf_synthesized_annotation_and_types(tmp_path):
    raw = _raw(names=["G1", "G2", "G3", "EKG1"], seed=1)
    raw.set_annotations(mne.Annotations([3.0], [2.5], ["Seizure"]))
    path = tmp_path / "rec.edf"
    mne.export.export_raw(path, raw, verbose="error")
    rec = read_recording(path)
    assert rec.channels == ("G1", "G2", "G3")  # EKG1 typed ecg by its name, not selected
    assert (rec.onset, rec.offset, rec.onset_source) == (3.0, 5.5, "annotation")
    # EDF stores 16-bit integers: equal to the source within one quantisation step
    x = raw.get_data(picks=[0, 1, 2]).T
    step = (x.max() - x.min()) / 65535 * 2
    np.testing.assert_allclose(rec.get_data(), x, atol=step)
    user = read_recording(path, onset=1.0)
    assert (user.onset, user.offset, user.onset_source) == (1.0, None, "user")
    with pytest.raises(RecordingError, match=r"rec\.edf.*onset=99.*outside"):
        read_recording(path, onset=99)
    with pytest.raises(RecordingError, match=r"rec\.edf.*sfreq=500.*250.*does not match"):
        read_recording(path, sfreq=500)


def test_edf_with_sidecars_outside_bids_tree(tmp_path):
    raw = _raw(names=["POL G1", "POL G2", "POL G3", "POL EKG1", "POL"], seed=6)
    raw.set_annotations(mne.Annotations([1.0], [0.0], ["Segment: REC START"]))
    prefix = "sub-07_task-monitor_run-01"
    mne.export.export_raw(tmp_path / f"{prefix}_ieeg.edf", raw, verbose="error")
    pd.DataFrame({
        "name": ["G1", "G2", "G3", "EKG1", "N/A"], "type": ["ECOG", "ECOG", "ECOG", "EKG", "ECOG"],
        "status": ["good", "bad", "good", "good", "bad"], "status_description": ["n/a", "noisy", "n/a", "n/a", "n/a"],
    }).to_csv(tmp_path / f"{prefix}_channels.tsv", sep="\t", index=False)
    (tmp_path / f"{prefix}_events.tsv").write_text(
        "onset\tduration\ttrial_type\tvalue\n0.0\t0.0\tSegment: REC START\t1\n"
        "2.5\t0.0\tSeizure Onset\t2\n3.0\tn/a\tAD1-4 spread\t3\n8.25\t0.0\tOFFSET\t4\n")
    rec = read_recording(tmp_path / f"{prefix}_ieeg.edf")
    assert rec.format == "edf" and rec.raw.ch_names == ["G1", "G2", "G3", "EKG1", "N/A"]
    assert rec.bad_channels == {"G2": "channels.tsv: bad (noisy)", "N/A": "channels.tsv: bad"}
    assert rec.channels == ("G1", "G3") and rec.raw.get_channel_types()[3] == "ecg"
    assert (rec.onset, rec.offset, rec.onset_source) == (2.5, 8.25, "bids_events")
    assert rec.sidecars == (f"{prefix}_channels.tsv", f"{prefix}_events.tsv")


def _write_brainvision(folder, data_uv, names, sfreq, markers):
    """A BrainVision triplet by hand (float32, multiplexed, µV)."""
    (folder / "rec.eeg").write_bytes(np.asarray(data_uv, "<f4").T.tobytes())
    chans = "\n".join(f"Ch{i + 1}={n},,1,µV" for i, n in enumerate(names))
    (folder / "rec.vhdr").write_text(
        "Brain Vision Data Exchange Header File Version 1.0\n\n[Common Infos]\nCodepage=UTF-8\n"
        "DataFile=rec.eeg\nMarkerFile=rec.vmrk\nDataFormat=BINARY\nDataOrientation=MULTIPLEXED\n"
        f"NumberOfChannels={len(names)}\nSamplingInterval={1e6 / sfreq:g}\n\n[Binary Infos]\n"
        f"BinaryFormat=IEEE_FLOAT_32\n\n[Channel Infos]\n{chans}\n", encoding="utf-8")
    mk = "\n".join(f"Mk{i + 2}=Comment,{d},{s + 1},1,0" for i, (d, s) in enumerate(markers))
    (folder / "rec.vmrk").write_text(
        "Brain Vision Data Exchange Marker File, Version 1.0\n\n[Common Infos]\nCodepage=UTF-8\n"
        f"DataFile=rec.eeg\n\n[Marker Infos]\nMk1=New Segment,,1,1,0\n{mk}\n", encoding="utf-8")
    return folder / "rec.vhdr"


def test_brainvision(tmp_path):
    rng = np.random.default_rng(2)
    data = rng.normal(size=(3, 1500)) * 50  # µV
    path = _write_brainvision(tmp_path, data, ["G1", "G2", "G3"], 250.0, [("sz onset", 500), ("sz offset", 1000)])
    rec = read_recording(path)
    assert rec.format == "brainvision" and rec.channels == ("G1", "G2", "G3") and rec.sfreq == 250.0
    assert (rec.onset, rec.offset, rec.onset_source) == (2.0, 4.0, "annotation")
    np.testing.assert_allclose(rec.get_data(), data.astype(np.float32).T.astype(float) * 1e-6, rtol=1e-6)


def test_fif_and_bad_channel_scan(tmp_path):
    raw = _raw(n_ch=5, n=3000, seed=3)
    x = raw.get_data()
    x[2, 1000:2234] = np.nan  # NaN stretch of 1234 samples
    x[4] = 0.0  # flat
    raw = mne.io.RawArray(x, raw.info, verbose="error")
    raw.set_annotations(mne.Annotations([2.0], [0.0], ["EEG onset"]))
    path = tmp_path / "rec_raw.fif"
    raw.save(path, fmt="double", verbose="error")
    rec = read_recording(path)
    assert rec.format == "fif" and rec.n_channels == 5 and rec.onset == 2.0
    np.testing.assert_array_equal(rec.get_data(0, 900), x[:, :900].T)
    scanned = read_recording(path, detect_bads=True)
    assert scanned.channels == ("G1", "G2", "G4")
    assert scanned.bad_channels["G3"] == "non-finite: 1234 samples"
    assert scanned.bad_channels["G5"].startswith("flat")
    with pytest.raises(RecordingError, match=r"rec_raw\.fif.*requested channels are bad.*G3"):
        read_recording(path, channels=["G1", "G3"], detect_bads=True)


def test_bids_synthesized(tmp_path):
    import mne_bids

    raw = _raw(names=["G1", "G2", "G3", "EKG1"], types=["ecog"] * 3 + ["ecg"], n=2500, seed=4)
    raw.info["bads"] = ["G2"]
    raw.info["line_freq"] = 60
    raw.info["subject_info"] = {"first_name": SECRET_NAME[0], "birthday": SECRET_BIRTHDAY}
    raw.set_annotations(mne.Annotations([3.0, 7.5], [0.0, 0.0], ["seizure onset", "seizure offset"]))
    root = tmp_path / "bids"
    bp = mne_bids.BIDSPath(subject="01", session="a", task="ictal", run=1, datatype="ieeg", root=root)
    mne_bids.write_raw_bids(raw, bp, allow_preload=True, format="EDF", verbose="error")
    chan = pd.read_csv(bp.copy().update(suffix="channels", extension=".tsv").fpath, sep="\t")
    assert list(chan.loc[chan.status == "bad", "name"]) == ["G2"]  # what the reader must pick up

    for target in (root, bp.fpath):
        rec = read_recording(target)
        assert rec.format == "bids"
        assert rec.bad_channels == {"G2": "channels.tsv: bad"}
        assert rec.channels == ("G1", "G3")
        assert (rec.onset, rec.offset, rec.onset_source) == (3.0, 7.5, "bids_events")
        assert rec.raw.info["subject_info"] is None
        text = repr(rec) + json.dumps(rec.info_summary()) + repr(rec.raw.info)
        assert SECRET_NAME[0] not in text and "1971" not in text


def _write_mat73(path, **arrays):
    """An HDF5 file laid out as MATLAB -v7.3 writes it (userblock header, transposed arrays)."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for k, v in arrays.items():
            d = f.create_dataset(k, data=np.asarray(v, dtype=float).T)
            d.attrs["MATLAB_class"] = np.bytes_("double")
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 ."
    header = text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02" + b"IM"
    with open(path, "r+b") as fh:
        fh.write(header.ljust(512, b"\x00"))


def test_mat_v5_and_v73(tmp_path):
    import pymatreader

    rng = np.random.default_rng(5)
    ev = rng.normal(size=(3, 1000)) * 80  # channels × samples, µV
    v5 = tmp_path / "v5.mat"
    scipy.io.savemat(v5, {"evData": ev, "Fs": 250.0})
    v73 = tmp_path / "v73.mat"
    _write_mat73(v73, evData=ev, Fs=np.array([[250.0]]))
    np.testing.assert_array_equal(pymatreader.read_mat(v73)["evData"], ev)  # a MATLAB-like file
    assert v73.read_bytes()[:10] == b"MATLAB 7.3"
    for path, fmt in ((v5, "mat"), (v73, "mat-v7.3")):
        rec = read_recording(path)
        assert rec.format == fmt and rec.sfreq == 250.0 and rec.n_samples == 1000 and rec.n_channels == 3
        np.testing.assert_array_equal(rec.get_data(), ev.T * 1e-6)
        np.testing.assert_array_equal(read_recording(path, scale=1.0).get_data(10, 20), ev.T[10:20])
        with pytest.raises(RecordingError, match=rf"{path.name}.*sfreq=500.*250 Hz.*does not match"):
            read_recording(path, sfreq=500)


@pytest.mark.parametrize(
    "content, pattern",
    [
        ({"data": np.zeros((2, 50)), "rate": 1.0}, r"needs the variables 'evData'.*'Fs'; found: data \(2, 50\), rate"),
        ({"evData": np.zeros((2, 50))}, r"needs the variables 'evData'.*found: evData"),
        ({"evData": np.zeros((50, 2)), "Fs": 100.0}, r"evData has shape \(50, 2\).*transposed"),
        ({"evData": np.zeros((2, 5, 5)), "Fs": 100.0}, r"evData must be 2-D"),
        ({"evData": np.zeros((2, 50)), "Fs": -1.0}, r"Fs must be a positive sampling rate"),
    ],
)
def test_mat_bad_content(tmp_path, content, pattern):
    path = tmp_path / "bad.mat"
    scipy.io.savemat(path, content)
    with pytest.raises(RecordingError, match=r"bad\.mat: " + pattern):
        read_recording(path)


def test_missing_and_unsupported(tmp_path):
    with pytest.raises(RecordingError, match=r"not found: .*nothing\.edf"):
        read_recording(tmp_path / "nothing.edf")
    (tmp_path / "table.csv").write_text("a,b\n1,2\n")
    with pytest.raises(RecordingError, match=r"table\.csv: unsupported file type '\.csv'; supported: \.edf, \.bdf"):
        read_recording(tmp_path / "table.csv")
    (tmp_path / "fake.mat").write_text("not a mat file")
    with pytest.raises(RecordingError, match=r"fake\.mat: cannot be read as a MATLAB file"):
        read_recording(tmp_path / "fake.mat")
    with pytest.raises(RecordingError, match=r"not a BIDS root"):
        read_recording(tmp_path)
    assert ".vhdr" in SUPPORTED_EXTENSIONS and ".rda" in SUPPORTED_EXTENSIONS


def test_recording_get_data_bounds(data_dir):
    rec = read_recording(data_dir / PT01_RDA, n_channels=2)
    assert isinstance(rec, Recording) and rec.channels == ("G1", "G2")
    assert rec.get_data(10, 13).shape == (3, 2)
    with pytest.raises(RecordingError, match=r"pt01EcoG\.rda: sample range \[0, 5000\)"):
        rec.get_data(0, 5000)
