"""Issue 12, cohorts: two NeuroVista seizures in one pipeline — both reported, each under its own Rerun root.

The shared data hold one seizure; the second is simulated from it (shifted by 5 s, scaled by 0.8, 5 % white
noise, seeded), so the two recordings differ while going through exactly the same code.
"""

import re
import shutil
from html import unescape

import numpy as np
import pyarrow as pa
import pytest
import scipy.io as sio
from rerun.chunk import RrdReader

from ecogsteer.pipeline.run import run_pipeline

TOML = """name = "cohort"
[[recordings]]
path = "Seizure_1.mat"
name = "Seizure_1"
sfreq = 400.0
onset = 300.0
offset = 368.0
t_min = 270.0
t_max = 345.0
[[recordings]]
path = "Seizure_2.mat"
name = "Seizure_2"
sfreq = 400.0
onset = 305.0
offset = 373.0
t_min = 275.0
t_max = 350.0
[windows]
length = 1.0
[select]
pre = [-25.0, -5.0]
ictal = [5.0, 25.0]
[sensitivity]
enabled = false
[[steer]]
name = "pre_to_ictal"
source = "selected"
horizon = 40
"""


def second_seizure(src, dst, seed=2):
    x = sio.loadmat(src)["Seizure"]
    rng = np.random.default_rng(seed)
    y = np.roll(x, 2000, axis=0) * 0.8 + 0.05 * np.std(x, axis=0) * rng.standard_normal(x.shape)
    sio.savemat(dst, {"Seizure": y})
    return dst


def cohort_pipeline(folder, data_dir):
    src = data_dir / "neurovista_karoly_2ch_seizures" / "Seizure_1.mat"  # data_dir has checked every file
    shutil.copy(src, folder / "Seizure_1.mat")
    second_seizure(src, folder / "Seizure_2.mat")
    (folder / "cohort.toml").write_text(TOML)
    return folder / "cohort.toml"


@pytest.fixture(scope="module")
def cohort(tmp_path_factory, data_dir):
    d = tmp_path_factory.mktemp("cohort")
    run = run_pipeline(cohort_pipeline(d, data_dir), d / "out", progress=False, use_cache=False)
    return d / "out", run


def _text(html):
    return re.sub(r"\s+", " ", unescape(re.sub(r"<[^>]+>", " ", re.sub(r"<img[^>]*>", "", html))))


def test_report_has_a_section_per_recording_and_the_paired_summary(cohort):
    out, run = cohort
    html = (out / "report.html").read_text()
    heads = re.findall(r"<h2>([^<]+)</h2>", html)
    assert heads[2:] == ["1. Recording Seizure_1", "2. Recording Seizure_2", "3. Across recordings: pre-ictal vs ictal",
                         "4. Steering: feasibility and results", "5. Limits of the estimates"]
    starts = [html.index(f'<section id="{k}">') for k in ("rec-Seizure_1", "rec-Seizure_2", "cohort")]
    for name, a, b in zip(("Seizure_1", "Seizure_2"), starts, starts[1:]):
        sec = html[a:b]
        assert f"{name}.mat" in sec and "Fractional order α(t) and the seizure" in sec
        assert "Prediction of held-out data" in sec and "Pre-ictal vs ictal model" in sec
    text = _text(html)
    assert "Seizure_1: The models predict" in text and "Seizure_2: The models predict" in text
    # the cross-recording table: one row per recording, computed from the models and their windows
    sec = re.search(r'<section id="cohort">(.*?)</section>', html, re.S).group(1)
    rows = [re.findall(r'<td class="num">([^<]*)</td>', r) for r in re.findall(r"<tr>(.*?)</tr>", sec, re.S)[1:]]
    assert [r[0] for r in rows] == ["Seizure_1", "Seizure_2", "across 2 recordings"]
    for r, name in zip(rows, ("Seizure_1", "Seizure_2")):
        with np.load(out / name / "estimates.npz") as z:
            a, q, t0, rho = z["alpha"], z["quality"], z["t_start"], z["reed_radius"]
        onset = 300.0 if name == "Seizure_1" else 305.0
        w = np.flatnonzero((t0 - onset >= -25.0) & (t0 + 1.0 - onset <= -5.0 + 1e-9))
        per_window = [np.median(a[k][q[k] == 0]) for k in w if np.any(q[k] == 0)]
        lo, hi = np.percentile(per_window, [25, 75])
        assert f"[{lo:.3g}, {hi:.3g}]" in r[2]  # IQR of the pre-ictal windows, recomputed here
        rl, rh = np.percentile(rho[w], [25, 75])
        assert f"[{rl:.3g}, {rh:.3g}]" in r[6]
    assert '<figure><img src="data:image/png;base64,' in sec
    assert "Median α over channels rises from the pre-ictal to the ictal model in" in _text(sec)
    # one steering problem per recording, each labelled with its recording's models
    assert set(run["steering"]) == {"Seizure_1_pre_to_ictal", "Seizure_2_pre_to_ictal"}


def test_rerun_keeps_each_recording_under_its_own_root_with_its_steering_tab(cohort):
    out, run = cohort
    reader = RrdReader(str(out / "recording.rrd"))
    paths = set(reader.store().schema().entity_paths())
    for name in ("Seizure_1", "Seizure_2"):
        assert {f"/{name}/ecog/raw", f"/{name}/model/alpha", f"/{name}/model/A", f"/{name}/events",
                f"/{name}/network/pre", f"/{name}/model/alpha/seizure"} <= paths
    assert not any(p.startswith(("/ecog", "/model")) for p in paths)  # nothing shared between the seizures
    rows = {}
    for c in reader.stream().to_chunks():
        if c.entity_path.endswith("/events") and not c.is_static:
            t = pa.Table.from_batches([c.to_record_batch()])
            rows[c.entity_path] = sorted(rows.get(c.entity_path, []) + [v.total_seconds() for v in
                                                                        t.column("time").to_pylist()])
    assert rows["/Seizure_1/events"] == [300.0, 368.0] and rows["/Seizure_2/events"] == [305.0, 373.0]
    tabs = {}
    for entry in reader.blueprints():
        names = set()
        for c in reader.store(store=entry).stream().to_chunks():
            t = pa.Table.from_batches([c.to_record_batch()])
            for col in t.column_names:
                if col.endswith(":display_name"):
                    names |= {v for row in t.column(col).to_pylist() if row for v in row}
        tabs[entry.recording_id] = names
    want = {"Seizure_1: recording & model", "Seizure_2: recording & model", "steering: Seizure_1_pre_to_ictal",
            "steering: Seizure_2_pre_to_ictal"}
    assert any(want <= names for names in tabs.values())
    lay = run["rerun_layout"]["recordings"]
    assert [(r["name"], [s["name"] for s in r["steering"]]) for r in lay] == [
        ("Seizure_1", ["Seizure_1_pre_to_ictal"]), ("Seizure_2", ["Seizure_2_pre_to_ictal"])]
