"""Recording → per-window estimates → files, on the shared real recordings."""

import csv
import json

import numpy as np
import pytest
import scipy.io

from ecogsteer.datasets import data_root
from ecogsteer.estimation.profile import DEFAULT_ALPHA_MAX
from ecogsteer.io.recording import RecordingError
from ecogsteer.preprocessing.preprocess import Preprocessing
from ecogsteer.core.problem import load_problem
from ecogsteer.estimation.selection import export_problem, select_models
from ecogsteer.pipeline.estimate import estimate_recording, write_estimates

def _no_warning():
    import contextlib
    return contextlib.nullcontext()


DATA = data_root()  # the real recordings; tests that read them use the data_dir fixture (skips when absent)
NEUROVISTA = DATA / "neurovista_karoly_2ch_seizures" / "Seizure_1.mat"
PT01 = DATA / "ds003029_pt01_sz1_ezfragility" / "pt01EcoG.rda"
EDF_DIR = DATA / "eegio_pt01_ecog_clip"
EDF = EDF_DIR / "sub-0001_ses-seizure_task-monitor_acq-ecog_run-00_ieeg.edf"


@pytest.fixture(scope="module")
def neurovista(data_dir):
    # ±60 s around the (data-derived) onset at 300 s, 1-s and 10-s windows
    return {w: estimate_recording(NEUROVISTA, sfreq=400.0, window=w, t_min=240.0, t_max=360.0, onset=300.0)
            for w in (1.0, 10.0)}


@pytest.mark.parametrize("win", [1.0, 10.0])
def test_neurovista_through_the_seizure(neurovista, win):
    r = neurovista[win]
    W = int(round(120 / win))
    assert r.alpha.shape == (W, 2) and r.A.shape == (W, 2, 2)
    np.testing.assert_allclose(r.t_start, 240.0 + win * np.arange(W))
    np.testing.assert_allclose(r.t_stop, r.t_start + win)
    assert r.sfreq == 400.0 and r.channels == ("ch1", "ch2") and r.onset == 300.0
    assert np.all(np.isfinite(r.alpha)) and np.all((r.alpha >= 0) & (r.alpha <= DEFAULT_ALPHA_MAX))
    assert np.all((r.alpha_ci[..., 0] <= r.alpha) & (r.alpha <= r.alpha_ci[..., 1]))
    np.testing.assert_allclose(r.A_plus_diag_alpha, r.A + r.alpha[:, :, None] * np.eye(2))
    assert np.all(r.rank == 2)
    assert np.all((r.r2 > 0) & (r.r2 < 1))
    # out of sample the fitted DTLFON beats the VAR(1) and persistence baselines in most windows
    assert np.median(r.rel_err_var1) < 1 and np.median(r.rel_err_persistence) < 1


def test_neurovista_files_and_selection(neurovista, tmp_path):
    r = neurovista[1.0]
    paths = write_estimates(tmp_path / "out", r)
    with np.load(paths["estimates"], allow_pickle=False) as z:
        assert z["channels"].dtype.kind == "U" and z["channels"].tolist() == ["ch1", "ch2"]
        assert z["sfreq"].shape == () and float(z["sfreq"]) == 400.0
        for key in ("alpha", "A", "t_start", "t_stop", "A_plus_diag_alpha", "alpha_ci", "r2", "x_end"):
            np.testing.assert_array_equal(z[key], getattr(r, key))
        pre, ictal = select_models(z, pre=-12, ictal=48)  # the onset travels with the file
        assert pre.windows == (48,) and ictal.windows == (108,)  # [288, 289) and [348, 349)
        # by default: ranges −60 … −10 s and +10 … +50 s, the medians of their unflagged windows
        d_pre, d_ictal = select_models(z)
        assert d_pre.windows == tuple(range(0, 50)) and d_ictal.windows == tuple(range(70, 110))
        clean = z["quality"][:50, 1] == 0
        assert np.isclose(d_pre.alpha[1], np.median(z["alpha"][:50, 1][clean]))
        assert d_pre.description.startswith("median of") and d_pre.description.endswith("−60 … −10 s")
    assert [m.windows for m in select_models(r, pre=-12, ictal=48)] == [(48,), (108,)]
    with open(paths["windows"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 120
    assert list(rows[0])[:8] == ["index", "t_start", "t_stop", "alpha_ch1", "alpha_ch2", "r2",
                                 "rel_err_persistence", "rel_err_var1"]
    assert list(rows[0])[8:] == ["alpha_lo_ch1", "alpha_lo_ch2", "alpha_hi_ch1", "alpha_hi_ch2", "alpha_alt_ch1",
                                 "alpha_alt_ch2", "r2_ch1", "r2_ch2", "flags_ch1", "flags_ch2", "n_flagged",
                                 "rel_err_linear", "rel_err_uncoupled", "coupling_gain", "penalty_rel"]
    for i, row in enumerate(rows):  # the flags column is the bitmask spelled out
        from ecogsteer.estimation.window import flag_names
        assert row["flags_ch2"] == "|".join(flag_names(r.quality[i, 1]))
        assert float(row["alpha_lo_ch1"]) == r.alpha_ci[i, 0, 0] and float(row["r2_ch2"]) == r.r2[i, 1]
    chans = list(csv.DictReader(open(paths["channels"])))
    assert [c["channel"] for c in chans] == ["ch1", "ch2"] and all(c["soz"] == "no" for c in chans)
    assert float(rows[5]["t_start"]) == 245.0 and float(rows[5]["alpha_ch2"]) == r.alpha[5, 1]
    info = json.loads(paths["json"].read_text())
    assert info["onset"] == 300.0 and info["settings"]["estimator"] == "profile"
    assert info["recording"]["file"] == "Seizure_1.mat" and info["preprocessing"][-1]["step"] == "demean"
    with pytest.warns(RuntimeWarning) if pre.warnings or ictal.warnings else _no_warning():
        prob = load_problem(export_problem(tmp_path / "steer.toml", pre, ictal))
    np.testing.assert_allclose(prob.network.alpha, r.alpha[48])
    np.testing.assert_allclose(prob.A_d, r.A[108])
    np.testing.assert_allclose(prob.x0, r.x_end[48] * 1e6)  # the problem is stated in µV
    assert prob.units == "uV"


@pytest.mark.usefixtures("data_dir")
def test_pt01_all_84_channels_common_average():
    r = estimate_recording(PT01, window=1.0, preprocessing=Preprocessing(detect_bads=False), ci=False)
    assert r.alpha.shape == (3, 84) and r.A.shape == (3, 84, 84) and r.r2.shape == (3, 84)
    np.testing.assert_allclose(r.t_start, [0.0, 1.0, 2.0])
    assert r.onset == 1.0 and r.alpha_ci is None
    # the data are common-average referenced: the 84 regressors have rank 83, and the fit survives
    assert np.all(r.rank == 83)
    assert np.all(np.isfinite(r.alpha)) and np.all(np.isfinite(r.A))


@pytest.mark.usefixtures("data_dir")
def test_raw_edf_bad_and_excluded_channels(tmp_path):
    r = estimate_recording(EDF, window=1.0, t_max=3.0, ci=False, holdout=0)
    tsv_bads = {"DC01", "DC09", "DC10", "DC11", "DC12", "$G11", "$G12", "N/A"}
    assert tsv_bads <= set(r.bad_channels)
    assert all(r.bad_channels[c] == "channels.tsv: bad" for c in tsv_bads)
    assert {"EKG1", "EKG2"} <= set(r.other_channels)
    assert not ({"EKG1", "EKG2"} | tsv_bads) & set(r.channels)
    assert r.alpha.shape == (3, len(r.channels)) and r.rel_err_var1 is None
    paths = write_estimates(tmp_path, r)
    info = json.loads(paths["json"].read_text())
    assert info["bad_channels"]["$G11"] == "channels.tsv: bad"
    text = paths["json"].read_text().lower()
    assert "meas_date" not in text and "subject_info" not in text
    with open(paths["windows"], newline="") as fh:
        header = next(csv.reader(fh))
    n = len(r.channels)
    assert header[3 + n] == "r2" and header[:3] == ["index", "t_start", "t_stop"]
    # no CI, no holdout: α alt, R², flags, then the coupling's penalty
    assert header[-2:] == ["n_flagged", "penalty_rel"] and len(header) == 4 + 4 * n + 2


@pytest.mark.usefixtures("data_dir")
def test_unknown_inputs_summary_and_history():
    r = estimate_recording(NEUROVISTA, sfreq=400.0, window=2.0, t_min=290.0, t_max=300.0, history=2.0,
                           unknown_inputs=True, estimator="wavelet", holdout=0)
    assert r.B.shape == (5, 2, 1) and r.u_rms.shape == (5, 1) and r.u_nonzero.shape == (5,)
    assert r.settings["memory"] == 20 and r.settings["history"] == 2.0
    assert r.alpha_ci is None


def test_window_errors_name_file_window_and_time(tmp_path, capsys):
    rng = np.random.default_rng(0)
    path = tmp_path / "short.mat"
    scipy.io.savemat(path, {"evData": rng.standard_normal((20, 400)), "Fs": 1000.0})
    with pytest.raises(RecordingError, match=r"short\.mat: window 0 \(0 – 0\.01 s\): too few samples"):
        estimate_recording(path, window=0.01, progress=True)
    assert capsys.readouterr().err == ""  # no progress bar when stderr is not a terminal
    with pytest.raises(ValueError, match="channels/n_channels"):
        from ecogsteer.io.recording import read_recording
        estimate_recording(read_recording(path), n_channels=3)


def test_windows_csv_fast_writer_equals_the_plain_one(neurovista):
    from dataclasses import replace

    from ecogsteer.pipeline.estimate import _csv, _csv_reference

    r = neurovista[1.0]
    assert _csv(r) == _csv_reference(r)
    ci = np.array(r.alpha_ci, dtype=float)
    ci[::3, 0, 0] = np.nan  # empty cells, several flag combinations
    q = np.array(r.quality, dtype=np.uint8)
    q[::2, 1] |= 0b101
    odd = replace(r, alpha_ci=ci, quality=q)
    text = _csv(odd)
    assert text == _csv_reference(odd) and ",," in text


def test_worker_processes_give_the_serial_result(neurovista):
    # parallel="processes" (forked workers, several chunks, completion order) vs the serial fits
    r = estimate_recording(NEUROVISTA, sfreq=400.0, window=1.0, t_min=240.0, t_max=360.0, onset=300.0,
                           parallel="processes", workers=2, chunk_windows=16, progress=False)
    s = neurovista[1.0]
    for key in ("alpha", "A", "A_plus_diag_alpha", "alpha_ci", "r2", "reed_radius", "quality", "t_start"):
        np.testing.assert_array_equal(getattr(r, key), getattr(s, key), err_msg=key)
