"""``ecogsteer control`` and the ``[control]`` pipeline stage (issue 13, items 4–5).

Every number in control.csv / control.json is checked against an independent computation: nctpy 1.2 for
α = 0, brute-force transition matrices (Theorem 4 with Gamma weights, tests/helpers_core.py) for fractional
orders, scipy's Mann–Whitney U and an enumeration of every relabelling for the onset-zone statistics.
"""

import csv
import itertools
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from helpers_core import brute_transition, target_tilde_A
from nctpy.energies import get_control_inputs
from nctpy.energies import gramian as nct_gramian
from nctpy.metrics import modal_control
from nctpy.utils import matrix_normalization
from scipy.stats import mannwhitneyu

from ecogsteer.cli import main
from ecogsteer.pipeline.schema import PipelineError, load_pipeline


def _toml(v):
    return json.dumps(np.asarray(v).tolist())


def _problem(path, alpha, A, alpha_d, A_d, x0, xd, T, B=None):
    text = (f"horizon = {T}\nmemory = \"full\"\n[network]\nalpha = {_toml(alpha)}\nA = {_toml(A)}\n"
            + (f"B = {_toml(B)}\n" if B is not None else "")
            + f"[target]\nalpha = {_toml(alpha_d)}\nA = {_toml(A_d)}\n[state]\nx0 = {_toml(x0)}\nxd = {_toml(xd)}\n")
    path.write_text(text)
    return path


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _exact_p(values, mask):
    """One-sided p-value of the AUC over every relabelling with the same number of onset-zone electrodes."""
    v = np.asarray(values, float)
    n, n1 = v.size, int(mask.sum())

    def auc(m):
        return mannwhitneyu(v[m], v[~m], alternative="two-sided").statistic / (m.sum() * (~m).sum())

    obs = auc(mask)
    hits = total = 0
    for c in itertools.combinations(range(n), n1):
        m = np.zeros(n, bool)
        m[list(c)] = True
        hits += auc(m) >= obs - 1e-12
        total += 1
    return obs, hits / total


def test_control_cli_problem_alpha0_matches_nctpy(tmp_path, capsys):
    """α = 0: average controllability = diag of nctpy's Gramian, modal = nctpy's modal_control (symmetric A),
    single-electrode energies = nctpy's minimum-energy inputs, the onset-zone AUC = Mann–Whitney U/(n₁n₀) with an
    exact p-value, and the trace selection = the k largest average controllabilities (modular, gap 0)."""
    n, T = 5, 10
    rng = np.random.default_rng(11)
    C = rng.uniform(0, 1, (n, n))
    A = matrix_normalization(C + C.T, system="discrete", c=1)
    x0, xd = rng.normal(size=n), rng.normal(size=n)
    prob = _problem(tmp_path / "p.toml", np.zeros(n), A, np.zeros(n), A, x0, xd, T)
    out = tmp_path / "out"
    soz = ["x2", "x4"]
    assert main(["control", str(prob), "--out", str(out), "--soz", *soz, "--actuators", "2",
                 "--objective", "trace"]) == 0
    printed = capsys.readouterr().out
    assert "AUC" in printed and "exploratory" in printed
    rows = _rows(out / "control.csv")
    assert [r["channel"] for r in rows] == [f"x{i + 1}" for i in range(n)]
    assert [r["onset_zone"] for r in rows] == ["yes" if f"x{i + 1}" in soz else "no" for i in range(n)]
    ac = np.array([float(r["average_controllability"]) for r in rows])
    np.testing.assert_allclose(ac, np.diag(nct_gramian(A.T, T - 1, system="discrete")), rtol=1e-12)
    np.testing.assert_allclose([float(r["modal_controllability"]) for r in rows], modal_control(A), atol=1e-12)
    for i, r in enumerate(rows):
        mask = np.zeros(n)
        mask[i] = 1
        _, u, _ = get_control_inputs(A, T, np.diag(mask), x0, xd, system="discrete", S=np.zeros((n, n)))
        assert r["steering_verified"] == "yes", r["steering_note"]
        np.testing.assert_allclose(float(r["steering_energy"]), np.sum(u ** 2), rtol=1e-6)
    summary = json.loads((out / "control.json").read_text())
    sel = summary["actuators"]
    assert sorted(sel["chosen"]) == sorted(np.argsort(ac)[-2:].tolist())
    assert sel["gap"] is not None and max(sel["gap"]) <= 1e-12 * ac.sum()
    assert [r["selected"] for r in rows].count("") == n - 2
    oz = summary["onset_zone"]
    assert oz["exploratory"] is True and "Exploratory" in oz["note"]
    st = oz["metrics"]["average_controllability"]
    auc, p = _exact_p(ac, np.array([r["onset_zone"] == "yes" for r in rows]))
    assert st["exact"] and st["auc"] == pytest.approx(auc, abs=1e-12) and st["p_value"] == pytest.approx(p, abs=1e-12)
    with np.load(out / "control.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["average_controllability"], ac)
        assert z["onset_zone"].tolist() == [r["onset_zone"] == "yes" for r in rows]
        assert z["selected"].tolist() == sel["chosen"] and z["energy_vs_k"].shape == (2,)


def test_control_cli_fractional_problem_is_the_brute_force_gramian_trace(tmp_path):
    """Mixed orders, B ≠ I, --horizon overriding the problem's: tr W_i = Σ_{k<T} ‖G_k e_i‖² with G_k from the
    explicit Theorem-4 recursion; energies into a different target; no NaN or empty metric anywhere."""
    alpha = np.array([0.3, 0.7, 1.2])
    A = np.array([[-0.2, 0.1, 0.05], [0.2, 0.1, -0.1], [0.0, 0.15, -0.3]])
    alpha_d = np.array([0.5, 0.5, 0.9])
    A_d = A + 0.05 * np.eye(3)
    prob = _problem(tmp_path / "p.toml", alpha, A, alpha_d, A_d, [1.0, 0.0, 0.5],
                    [0.0, 1.0, 0.0], 30, B=[[1.0], [0.0], [0.0]])
    T = 7
    out = tmp_path / "out"
    assert main(["control", str(prob), "--out", str(out), "--horizon", str(T), "--actuators", "3"]) == 0
    rows = _rows(out / "control.csv")
    G = brute_transition(target_tilde_A(alpha, A, T), T)
    ref = np.array([sum(np.sum(G[k][:, i] ** 2) for k in range(T)) for i in range(3)])
    np.testing.assert_allclose([float(r["average_controllability"]) for r in rows], ref, rtol=1e-12)
    text = (out / "control.csv").read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    summary = json.loads((out / "control.json").read_text())
    assert summary["settings"]["horizon"] == T
    if "modal_controllability" in rows[0]:
        assert all(r["modal_controllability"] for r in rows)
    else:  # honest absence: the reason is in control.json
        assert summary["missing"]["modal_controllability"].startswith("the modes are incomplete")
    verified = [r for r in rows if r["steering_verified"] == "yes"]
    assert all(float(r["steering_energy"]) > 0 for r in verified)
    assert all(r["steering_energy"] == "" and r["steering_note"] for r in rows if r["steering_verified"] == "no")


def test_incomplete_modes_leave_the_modal_column_out_with_the_reason(tmp_path, monkeypatch):
    """Modal controllability needs every zero: incomplete modes give no column (not NaNs), a warning and the
    reason in control.json."""
    import ecogsteer.core.modes as modes_mod
    from ecogsteer.pipeline.control import analyse_network, write_control

    real = modes_mod.fractional_modes

    def incomplete(model, A=None):
        m = real(model, A)
        from dataclasses import replace
        return replace(m, complete=False, message="found 1 of 3 zeros (test)")

    monkeypatch.setattr(modes_mod, "fractional_modes", incomplete)
    A = np.array([[0.2, 0.1, 0.0], [0.0, 0.1, 0.1], [0.1, 0.0, -0.2]])
    with pytest.warns(RuntimeWarning, match="modal_controllability: the modes are incomplete"):
        a = analyse_network([0.5, 0.6, 0.7], A, horizon=5, actuators=None)
    assert a.modal is None
    write_control(tmp_path, a)
    rows = _rows(tmp_path / "control.csv")
    assert "modal_controllability" not in rows[0]
    summary = json.loads((tmp_path / "control.json").read_text())
    assert "found 1 of 3 zeros (test)" in summary["missing"]["modal_controllability"]
    with np.load(tmp_path / "control.npz") as z:
        assert "modal_controllability" not in z.files


@pytest.mark.parametrize("args,needle", [
    (["--horizon-seconds", "0.1"], "--horizon-seconds applies to a recording"),
    (["--memory", "some"], '--memory must be "full"'),
    (["--actuators", "0"], "--actuators must be >= 1"),
    (["--soz", "x9"], "--soz: 'x9' is not a state"),
    (["--horizon", "-3"], "--horizon must be >= 1"),
])
def test_control_cli_errors_are_one_line_with_the_flag_and_write_nothing(tmp_path, args, needle):
    prob = _problem(tmp_path / "p.toml", [0.0, 0.0], [[0.5, 0.1], [0.0, 0.3]], [0.0, 0.0], [[0.4, 0.1], [0.0, 0.3]],
                    [1.0, 0.0], [0.0, 1.0], 5)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "ecogsteer.cli", "control", str(prob), "--out", str(out), *args],
                          capture_output=True, text=True)
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("ecogsteer:")]
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert needle in lines[0]
    assert not (out / "control.csv").exists()


@pytest.mark.parametrize("text,needle", [
    ("[control]\nmetrics = ['average', 'fragility']", "[control]: metrics: unknown metric"),
    ("[control]\nmetrics = ['modal']", 'metrics must include "average"'),
    ("[control]\nactuators = -1", "[control]: actuators must be >= 0"),
    ("[control]\nhorizon = 0", "[control]: horizon must be > 0"),
    ("[control]\nobjective = 'volume'", "[control]: objective must be one of"),
    ("[control]\nmetrics = ['average']\nobjective = 'energy'", 'objective = "energy" needs "energy" in metrics'),
    ("[control]\nmemory = 'half'", '[control]: memory must be "full"'),
    ("[control]\nhorizon_seconds = 1.0", "[control]: unknown key(s) horizon_seconds"),
    ("[control]\nmap = 'yes'", "[control]: map must be true or false"),
])
def test_control_stage_schema_errors_name_the_key(tmp_path, text, needle):
    f = tmp_path / "p.toml"
    f.write_text("[simulate]\npre_seconds = 10.0\n" + text)
    with pytest.raises(PipelineError) as exc:
        load_pipeline(f)
    assert needle in str(exc.value) and str(f) in str(exc.value)


def test_control_stage_needs_data(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[control]\nactuators = 2\n")
    with pytest.raises(PipelineError, match=r"\[control\] needs \[\[recordings\]\] or \[simulate\]"):
        load_pipeline(f)


def test_pipeline_control_stage_on_the_simulated_demo(tmp_path):
    """The [control] stage writes control.csv/.npz/.json beside the estimates; each window's row of the map is the
    brute-force Gramian trace of that window's estimated model; the report and Rerun get their sections."""
    from rerun.chunk import RrdReader

    from ecogsteer.pipeline.run import run_pipeline

    f = tmp_path / "demo.toml"
    f.write_text("name = 'ctl'\n[simulate]\npre_seconds = 12.0\nictal_seconds = 12.0\nsfreq = 128.0\nseed = 3\n"
                 "[estimate]\nci = false\n[select]\npre = [-10.0, -2.0]\nictal = [2.0, 10.0]\n"
                 "[sensitivity]\nenabled = false\n"
                 "[control]\nactuators = 2\nhorizon = 0.05\nmetrics = ['average', 'energy']\nmap_energies = false\n")
    out = tmp_path / "out"
    run = run_pipeline(f, out, progress=False, use_cache=False)
    assert {"control.csv", "control.npz", "control.json"} <= set(run["files"])
    summary = json.loads((out / "control.json").read_text())
    T = summary["settings"]["horizon"]
    assert T == round(0.05 * 128) and summary["missing"]["modal_controllability"] == "not requested"
    with np.load(out / "estimates.npz") as e, np.load(out / "control.npz") as c:
        M = c["map_average_controllability"]
        assert M.shape == e["alpha"].shape
        for w in (0, M.shape[0] - 1):
            G = brute_transition(target_tilde_A(e["alpha"][w], e["A"][w], T), T)
            ref = [sum(np.sum(G[k][:, i] ** 2) for k in range(T)) for i in range(M.shape[1])]
            np.testing.assert_allclose(M[w], ref, rtol=1e-9)
        np.testing.assert_allclose(c["map_t_start"], e["t_start"])
    rows = _rows(out / "control.csv")
    assert "steering_energy" in rows[0] and "modal_controllability" not in rows[0]
    page = (out / "report.html").read_text()
    assert "Network control: controllability, actuators and the onset zone" in page
    assert "Chosen electrodes (greedy, logdet" in page and "no onset-zone labels" in page
    entities = {c.entity_path for c in RrdReader(str(out / "recording.rrd")).stream().to_chunks()}
    assert {"/simulated/control/average_controllability", "/simulated/control/map"} <= entities
    assert run["control"]["simulated"]["horizon"] == T


def test_pt01_report_shows_controllability_with_the_onset_zone_and_its_auc(tmp_path, data_dir):
    """Issue 13, done-when: on the pt01 epoch the report shows per-electrode controllability with the onset-zone
    electrodes marked, and the AUC with its permutation p-value (checked against Mann–Whitney U and an
    enumeration of all relabellings)."""
    import html as _html

    from ecogsteer.pipeline.run import run_pipeline

    rda = data_dir / "ds003029_pt01_sz1_ezfragility" / "pt01EcoG.rda"  # data_dir has checked every file
    chans = ["G1", "G2", "G7", "ATT1", "AD1", "AD2", "PD1", "G3"]
    soz = {"ATT1", "AD1", "AD2", "PD1"}
    f = tmp_path / "pt01.toml"
    f.write_text(f"name = 'pt01'\n[[recordings]]\npath = '{rda}'\nchannels = {chans!r}\n"
                 "[windows]\nlength = 0.5\n[estimate]\nci = false\n[select]\npre = [-1.0, 0.0]\nictal = [0.0, 2.0]\n"
                 "[sensitivity]\nenabled = false\n[control]\nmetrics = ['average']\nhorizon = 0.03\nactuators = 2\n"
                 "map_energies = false\n[output]\nrerun = 'off'\n")
    out = tmp_path / "out"
    run_pipeline(f, out, progress=False, use_cache=False)
    rows = _rows(out / "control.csv")
    assert [r["channel"] for r in rows] == chans
    mask = np.array([r["onset_zone"] == "yes" for r in rows])
    assert {r["channel"] for r in rows if r["onset_zone"] == "yes"} == soz
    ac = np.array([float(r["average_controllability"]) for r in rows])
    auc, p = _exact_p(ac, mask)
    st = json.loads((out / "control.json").read_text())["onset_zone"]["metrics"]["average_controllability"]
    assert st["exact"] and st["n_permutations"] == math.comb(8, 4)
    assert st["auc"] == pytest.approx(auc, abs=1e-12) and st["p_value"] == pytest.approx(p, abs=1e-12)
    page = (out / "report.html").read_text()
    i = page.index('id="control"')
    text = _html.unescape(re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", re.sub(r"<img[^>]*>", "", page[i:]))))
    assert "Onset zone vs the other electrodes (exploratory)" in text
    assert re.search(rf"average controllability {st['auc']:.3f} {st['p_value']:.3g} \(exact over all 70 "
                     r"relabellings\) 4 vs 4", text), text[:2000]
    assert all(f"{c} (SOZ)" in text for c in soz) and "G1 (SOZ)" not in text
    assert 'alt="Per-electrode network control' in page and "Exploratory" in text


def test_control_cli_on_the_pt01_recording(tmp_path, data_dir, capsys):
    """A recording: estimated, its pre-ictal model analysed, the onset zone from the file's sozNames; the AUC and
    the exact p-value as Mann–Whitney and an enumeration give them; --horizon-seconds sets T = round(S · f_s)."""
    rda = data_dir / "ds003029_pt01_sz1_ezfragility" / "pt01EcoG.rda"  # data_dir has checked every file
    chans = ["G1", "G2", "AD1", "AD2", "PD1", "G3"]
    out = tmp_path / "out"
    assert main(["control", str(rda), "--out", str(out), "--channels", *chans, "--window", "0.5", "--no-ci",
                 "--no-progress", "--horizon-seconds", "0.02", "--no-modal", "--no-map-energies",
                 "--actuators", "2", "--pre", "-1", "0", "--ictal", "0", "2"]) == 0
    assert "AUC" in capsys.readouterr().out
    rows = _rows(out / "control.csv")
    assert [r["channel"] for r in rows] == chans
    mask = np.array([r["onset_zone"] == "yes" for r in rows])
    assert [c for c, m in zip(chans, mask) if m] == ["AD1", "AD2", "PD1"]
    summary = json.loads((out / "control.json").read_text())
    assert summary["settings"]["horizon"] == 20 and summary["source"]["kind"] == "recording"
    for col in ("average_controllability", "steering_energy"):
        v = np.array([float(r[col]) if r[col] else np.nan for r in rows])
        if col not in summary["onset_zone"]["metrics"]:
            assert f"onset_zone:{col}" in summary["missing"]
            continue
        ok = np.isfinite(v)
        auc, p = _exact_p(v[ok], mask[ok])
        st = summary["onset_zone"]["metrics"][col]
        assert st["auc"] == pytest.approx(auc, abs=1e-12) and st["p_value"] == pytest.approx(p, abs=1e-12)
    with np.load(out / "control.npz") as z:
        assert z["map_average_controllability"].shape == (6, len(chans)) and "map_energy_to_target" not in z.files


def test_single_electrode_energies_beyond_energy_max_channels_are_skipped_and_said(tmp_path):
    from ecogsteer.pipeline.control import analyse_network, write_control

    A = 0.1 * np.eye(4) + 0.05
    with pytest.warns(RuntimeWarning, match="steering_energy: skipped: 4 channels > energy_max_channels = 3"):
        a = analyse_network(np.zeros(4), A, horizon=6, target=(np.zeros(4), A), x0=np.ones(4), xd=np.zeros(4),
                            actuators=2, metrics=["average", "energy"], energy_max_channels=3)
    write_control(tmp_path, a)
    rows = _rows(tmp_path / "control.csv")
    assert "steering_energy" not in rows[0] and rows[0]["average_controllability"]
    missing = json.loads((tmp_path / "control.json").read_text())["missing"]
    assert missing["steering_energy"].startswith("skipped") and missing["energy_vs_k"].startswith("skipped")


def test_control_on_a_recording_names_its_own_estimator_memory_flag(tmp_path):
    from test_pipeline_runs import write_edf

    write_edf(tmp_path / "rec.edf", seed=2, onset=14.0)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "ecogsteer.cli", "control", str(tmp_path / "rec.edf"), "--out",
                           str(out), "--estimate-memory", "some"], capture_output=True, text=True)
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("ecogsteer:")]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert '--estimate-memory must be "full"' in lines[0] and "--memory must" not in lines[0]
    assert not (out / "control.csv").exists()
