"""`ecogsteer estimate RECORDING --out DIR`: the contract files, and estimated models flowing into `steer`."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from ecogsteer.cli import main
from ecogsteer.datasets import data_root
from ecogsteer.io.results import read_steering

NEUROVISTA = data_root() / "neurovista_karoly_2ch_seizures" / "Seizure_1.mat"
pytestmark = pytest.mark.usefixtures("data_dir")  # skips when the real recordings are unavailable


def test_estimate_contract_and_export_to_steer(tmp_path):
    out = tmp_path / "est"
    rc = main(["estimate", str(NEUROVISTA), "--sfreq", "400", "--onset", "300", "--t-min", "280", "--t-max", "350",
               "--window", "2", "--step", "1", "--out", str(out), "--export-problem", str(out / "p.toml"),
               "--no-progress"])
    assert rc == 0
    with np.load(out / "estimates.npz", allow_pickle=False) as z:
        W = z["alpha"].shape[0]
        assert W == 69 and z["A"].shape == (W, 2, 2)  # 2-s windows every 1 s over 70 s
        assert np.allclose(z["t_start"], 280 + np.arange(W)) and np.allclose(z["t_stop"] - z["t_start"], 2)
        assert z["channels"].tolist() == ["ch1", "ch2"] and float(z["sfreq"]) == 400.0
    rows = list(csv.DictReader(open(out / "windows.csv")))
    assert len(rows) == W and {"t_start", "t_stop", "alpha_ch1", "alpha_ch2", "r2"} <= set(rows[0])
    assert main(["steer", str(out / "p.toml"), "--out", str(tmp_path / "s")]) == 0
    arrays, s = read_steering(tmp_path / "s")
    with np.load(out / "estimates.npz", allow_pickle=False) as z:
        # the default pre-ictal model: the median over the unflagged windows of −60 … −10 s (clipped to 280 s)
        inside = (z["t_start"] >= 280.0) & (z["t_stop"] <= 290.0)
        for i in range(2):
            clean = inside & (z["quality"][:, i] == 0)
            assert np.isclose(arrays["alpha"][i], np.median(z["alpha"][clean, i]))
    # the paper's single windows remain an option
    rc = main(["estimate", str(NEUROVISTA), "--sfreq", "400", "--onset", "300", "--t-min", "280", "--t-max", "350",
               "--window", "2", "--step", "1", "--out", str(out), "--export-problem", str(out / "q.toml"),
               "--pre", "-12", "--ictal", "48", "--no-progress"])
    assert rc == 0 and main(["steer", str(out / "q.toml"), "--out", str(tmp_path / "s1")]) == 0
    arrays, _ = read_steering(tmp_path / "s1")
    with np.load(out / "estimates.npz", allow_pickle=False) as z:
        pre = int(np.argmin(np.abs(z["t_start"] + 1.0 - 288.0)))  # the window centred closest to onset − 12 s
        assert np.allclose(arrays["alpha"], z["alpha"][pre])
    assert s["state_reachable"] and s["final_error"] < 1e-8 * max(1.0, np.linalg.norm(arrays["xd"]))


def test_estimate_bad_input_is_one_line(tmp_path):
    for args, needle in (([str(tmp_path / "none.edf")], "not found"),
                         ([str(NEUROVISTA)], "sfreq"),
                         ([str(NEUROVISTA), "--sfreq", "400", "--window", "1000"], "window")):
        proc = subprocess.run([sys.executable, "-m", "ecogsteer.cli", "estimate", *args, "--out", str(tmp_path / "o")],
                              capture_output=True, text=True)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr
        assert not (tmp_path / "o" / "estimates.npz").exists()


def test_coupling_flag_reaches_the_outputs(tmp_path, capsys):
    import json

    out = tmp_path / "ls"
    rc = main(["estimate", str(NEUROVISTA), "--sfreq", "400", "--t-min", "280", "--t-max", "300", "--coupling", "ls",
               "--out", str(out), "--no-progress"])
    assert rc == 0
    info = json.loads((out / "estimation.json").read_text())
    assert info["settings"]["coupling"] == "ls" and info["settings"]["coupling_rule"].startswith("least squares")
    assert info["skill"]["median_rel_err"].keys() == {"persistence", "linear", "uncoupled", "var1"}
    with np.load(out / "estimates.npz", allow_pickle=False) as z:
        assert np.all(z["penalty"] == 0) and z["rel_err_uncoupled_channels"].shape == z["alpha"].shape
    rows = list(csv.DictReader(open(out / "windows.csv")))
    assert list(rows[0])[-4:] == ["rel_err_linear", "rel_err_uncoupled", "coupling_gain", "penalty_rel"]
    assert float(rows[0]["coupling_gain"]) == pytest.approx(1 / float(rows[0]["rel_err_uncoupled"]))
    assert main(["estimate", str(NEUROVISTA), "--coupling", "dense", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    assert "--coupling" in capsys.readouterr().err
