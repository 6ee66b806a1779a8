"""`ecogsteer run` end to end: the demo, a real recording with the report in Chromium, Dask vs serial,
a killed and restarted cohort run, and no patient identifiers in any output."""

import datetime
import re
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import mne
import numpy as np
from rerun.chunk import RrdReader

from ecogsteer.core.model import DTLFON, simulate
from ecogsteer.io.results import read_steering
from ecogsteer.pipeline.run import run_pipeline

from browser import chromium_browser, open_page  # tests/browser.py

ROOT = Path(__file__).resolve().parents[1]


def rrd_rows(path):
    reader = RrdReader(str(path))
    rows = {}
    for c in reader.stream().to_chunks():
        if not c.is_static:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    return reader.store().schema().entity_paths(), rows


def test_demo_pipeline(tmp_path, monkeypatch):
    from ecogsteer.pipeline import estimate as E

    spilled = []
    real = E.estimate_recording

    def spy(*args, **kwargs):  # the run keeps the windows' results on disk (bounded memory)
        res = real(*args, **kwargs)
        spilled.append((kwargs.get("spill_dir"), isinstance(res.A, np.memmap) and str(res.A.filename)))
        return res

    monkeypatch.setattr(E, "estimate_recording", spy)
    out = tmp_path / "demo"
    run = run_pipeline(ROOT / "pipelines" / "demo.toml", out, progress=False)
    assert len(spilled) == 1 and spilled[0][0] is not None and str(spilled[0][0]) in spilled[0][1]
    assert not [q for q in out.rglob("*") if q.name.startswith(".windows-")]  # removed before publishing
    assert (out / "report.html").is_file() and (out / "recording.rrd").is_file()
    with np.load(out / "estimates.npz", allow_pickle=False) as z:
        assert z["alpha"].shape == (120, 6) and z["A"].shape == (120, 6, 6)
        assert np.all(np.isfinite(z["alpha"])) and z["channels"].dtype.kind == "U"
    for name in ("pre_to_ictal", "ictal_to_pre"):
        arrays, s = read_steering(out / name)
        assert s["status"] == "ok"
        # verify independently: the original (estimated pre-ictal) network under u reaches x_d
        x = simulate(DTLFON(arrays["alpha"], arrays["A"], arrays["B"]), arrays["x0"], arrays["u"], method="direct")
        assert np.linalg.norm(x[-1] - arrays["xd"]) <= 1e-8 * np.linalg.norm(arrays["xd"])
    paths, rows = rrd_rows(out / "recording.rrd")
    for e in ("/simulated/ecog/raw", "/simulated/model/alpha", "/simulated/model/A", "/steering/pre_to_ictal/x/achieved",
              "/steering/pre_to_ictal/x/target", "/steering/pre_to_ictal/u", "/steering/pre_to_ictal/u_tilde",
              "/steering/pre_to_ictal/K", "/simulated/network/pre", "/simulated/network/ictal"):
        assert e in paths, e
    assert rows["/simulated/ecog/raw"] == 120 * 512 and rows["/simulated/model/alpha"] == 120
    assert rows["/steering/pre_to_ictal/x/achieved"] == 101 and rows["/steering/pre_to_ictal/u"] == 100
    assert {s["name"] for s in run["stages"]} >= {"data", "estimate", "steer", "report"}


def test_neurovista_recording_pipeline_report_opens_in_chromium(tmp_path, data_dir):
    out = tmp_path / "nv"
    run_pipeline(ROOT / "pipelines" / "recording.toml", out, progress=False, pdf=False)
    with np.load(out / "estimates.npz", allow_pickle=False) as z:
        t, alpha = z["t_start"], z["alpha"]
    assert t[0] == 200.0 and t[-1] == 419.0 and alpha.shape == (220, 2) and np.all(np.isfinite(alpha))
    arrays, s = read_steering(out)
    assert s["state_reachable"] and s["final_error"] <= 1e-8 * np.linalg.norm(arrays["xd"])
    with chromium_browser() as browser:
        page, errors = open_page(browser, (out / "report.html").resolve().as_uri())
        widths = page.eval_on_selector_all("img", "els => els.map(e => e.naturalWidth)")
        text = page.inner_text("body")
        page.close()
    assert not errors, errors
    assert len(widths) >= 4 and all(w > 0 for w in widths)
    assert "seizure onset" in text.lower() and "Steering" in text
    # issue 10: the flagged windows and the models from ranges, in the report ...
    with np.load(out / "estimates.npz", allow_pickle=False) as z:
        q, amb, modes = z["quality"], z["alpha_ambiguous"], z["alpha_modes"]
        assert z["quality_flags"].tolist()[0] == "ambiguous" and np.all(amb == (q & 1).astype(bool))
    n_flag = int(np.count_nonzero(q))
    assert amb.any() and f"{n_flag} of {q.size} channel-windows are flagged" in text
    assert "likelihood of α is two-valued" in text and "Quality flags per channel and window" in text
    assert re.search(r"pre-ictal model: median of \d+(–\d+)? of 50 windows.*, −60 … −10 s", text)
    assert re.search(r"ictal model: median of \d+(–\d+)? of 40 windows.*, \+10 … \+50 s", text)
    assert "Sensitivity of the pre-ictal → ictal change" in text and "estimator: wavelet" in text
    assert "band-pass: 1–40 Hz" in text and "window: 2 s" in text
    # ... and in Rerun: flagged channel-windows are NaN in the α lines and crosses at every mode
    paths, rows = rrd_rows(out / "recording.rrd")
    r = "/neurovista-seizure-1"
    flagged = {f"{r}/model/alpha/flagged/{c}/mode{k}" for c in ("ch1", "ch2") for k in range(2)}
    assert flagged <= set(paths) and {f"{r}/model/alpha/model/pre", f"{r}/model/alpha/model/ictal",
                                      f"{r}/model/selection", f"{r}/model/quality/ambiguous",
                                      f"{r}/model/stability/ambiguous"} <= set(paths)
    assert rows[f"{r}/model/alpha/flagged/ch2/mode0"] == int(np.count_nonzero(q[:, 1]))
    assert rows[f"{r}/model/alpha/flagged/ch2/mode1"] == int(np.count_nonzero(np.isfinite(modes[:, 1, 1])
                                                                                & (q[:, 1] != 0)))
    reader = RrdReader(str(out / "recording.rrd"))
    logged = [c for c in reader.stream().to_chunks() if c.entity_path == f"{r}/model/alpha" and not c.is_static]
    rb = logged[0].to_record_batch()
    order = np.argsort(rb.column("sample").to_numpy())
    values = np.array(rb.column("Scalars:scalars").to_pylist(), float)[order]
    assert np.array_equal(np.isnan(values), q != 0)  # never a flagged value drawn as data
    texts = [t for c in reader.stream().to_chunks() if c.entity_path == f"{r}/model/selection" and not c.is_static
             for row in c.to_record_batch().column("TextLog:text").to_pylist() for t in row]
    assert any(t.startswith("pre-ictal model: median of") for t in texts)


def write_edf(path, seed, onset, n=3, sfreq=128.0, seconds=24.0, subject_info=None):
    rng = np.random.default_rng(seed)
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.3 * np.eye(n) + 0.05 * rng.normal(size=(n, n)))
    x = simulate(net, np.zeros(n), rng.standard_normal((int(seconds * sfreq) - 1, n)))
    raw = mne.io.RawArray(x.T * 50e-6, mne.create_info([f"C{i}" for i in range(n)], sfreq, "ecog"), verbose="error")
    raw.set_annotations(mne.Annotations([onset], [4.0], ["seizure onset"]))
    if subject_info:
        raw.set_meas_date(datetime.datetime(2019, 5, 6, 7, 8, 9, tzinfo=datetime.timezone.utc))
        raw.info["subject_info"] = subject_info
    mne.export.export_raw(path, raw, verbose="error")
    return path


def cohort_toml(tmp_path, parallel="serial"):
    paths = [write_edf(tmp_path / f"sub{i}.edf", seed=i, onset=14.0) for i in range(2)]
    text = "name = 'cohort'\n"
    for p in paths:
        text += f"[[recordings]]\npath = '{p.name}'\n"
    text += ("[windows]\nlength = 1.0\n[select]\npre = -6.0\nictal = 6.0\n"
             "[[steer]]\nname = 'pre_to_ictal'\nsource = 'selected'\nhorizon = 30\n"
             f"[output]\nrerun = 'off'\nreport = false\n[cohort]\nparallel = '{parallel}'\nworkers = 2\n"
             "chunk_windows = 4\n")
    f = tmp_path / "cohort.toml"
    f.write_text(text)
    return f


def outputs(out):
    res = {}
    for f in sorted(out.rglob("*.npz")):
        if ".cache" in f.parts:
            continue
        with np.load(f, allow_pickle=False) as z:
            res[str(f.relative_to(out))] = {k: z[k] for k in z.files}
    return res


def assert_same(a, b):
    assert a.keys() == b.keys() and a
    for f in a:
        assert a[f].keys() == b[f].keys()
        for k in a[f]:
            nan = a[f][k].dtype.kind in "fc"  # the NaN padding of alpha_modes is equal too
            assert np.array_equal(a[f][k], b[f][k], equal_nan=nan), (f, k)


def test_dask_local_cluster_equals_serial(tmp_path):
    f = cohort_toml(tmp_path)
    run_pipeline(f, tmp_path / "serial", progress=False, use_cache=False)
    run_pipeline(f, tmp_path / "dask", parallel="dask", workers=2, progress=False, use_cache=False)
    a, b = outputs(tmp_path / "serial"), outputs(tmp_path / "dask")
    assert {"sub0/estimates.npz", "sub1/estimates.npz", "sub0_pre_to_ictal/steering.npz"} <= set(a)
    assert_same(a, b)


def test_cohort_rerun_layout_has_a_tab_per_recording_problem(tmp_path):
    import pyarrow as pa
    from rerun.chunk import RrdReader

    f = cohort_toml(tmp_path)
    f.write_text(f.read_text().replace("rerun = 'off'", "rerun = 'save'"))
    run_pipeline(f, tmp_path / "out", progress=False, use_cache=False)
    reader = RrdReader(str(tmp_path / "out" / "recording.rrd"))
    layouts = []
    for entry in reader.blueprints():
        names = set()
        for c in reader.store(store=entry).stream().to_chunks():
            t = pa.Table.from_batches([c.to_record_batch()])
            for col in t.column_names:
                if col.endswith(":display_name"):
                    names |= {v for row in t.column(col).to_pylist() if row for v in row}
        layouts.append(names)
    tabs = {"steering: sub0_pre_to_ictal", "steering: sub1_pre_to_ictal"}
    final = [names for names in layouts if tabs <= names]  # the layout sent once the problems were named
    assert len(final) == 1 and "steering: pre_to_ictal" not in final[0]
    assert {"sub0: recording & model", "sub1: recording & model"} <= final[0]


def test_killed_and_restarted_cohort_run_gives_identical_outputs(tmp_path):
    f = cohort_toml(tmp_path)
    run_pipeline(f, tmp_path / "ref", progress=False, use_cache=False)
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "ecogsteer.cli", "run", str(f), "--out", str(out),
                             "--no-progress"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    cache = out / ".cache"
    t0 = time.time()
    while time.time() - t0 < 120:
        if len(list(cache.rglob("*.npz"))) >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_cached = len(list(cache.rglob("*.npz")))
    assert n_cached >= 2
    assert not (out / "run.json").exists() or n_cached == 12  # killed before the end (12 chunks in all)
    run_pipeline(f, out, progress=False)
    assert_same(outputs(tmp_path / "ref"), outputs(out))
    assert not list(out.rglob("*.tmp"))  # nothing half-written was left behind


SECRETS = ["Roeberson", "Jacqueline", "PX-77123", "14-JUN-1961", "1961-06-14", "2019-05-06", "06.05.19"]


def test_no_patient_identifiers_in_report_rrd_or_logs(tmp_path, caplog):
    import logging
    write_edf(tmp_path / "patient.edf", seed=5, onset=14.0,
              subject_info={"first_name": "Jacqueline", "last_name": "Roeberson", "his_id": "PX-77123",
                            "birthday": datetime.date(1961, 6, 14)})
    header = (tmp_path / "patient.edf").read_bytes()[:256].decode("ascii")
    assert "Roeberson" in header and "14-JUN-1961" in header and "06.05.19" in header  # precondition
    (tmp_path / "p.toml").write_text(
        "[[recordings]]\npath = 'patient.edf'\n[select]\npre = -6.0\nictal = 6.0\n"
        "[[steer]]\nname = 's'\nsource = 'selected'\nhorizon = 20\n[output]\nrerun = 'save'\nreport = true\n")
    with caplog.at_level(logging.DEBUG):
        run_pipeline(tmp_path / "p.toml", tmp_path / "out", progress=False)
    blobs = {"log": caplog.text}
    for f in (tmp_path / "out").rglob("*"):
        if f.is_file():
            text = f.read_bytes().decode("latin-1")
            blobs[f.name] = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", text)  # embedded figures
    assert "report.html" in blobs and "recording.rrd" in blobs and "run.json" in blobs
    for where, text in blobs.items():
        for s in SECRETS:
            assert s not in text, (s, where)


def test_pt01_onset_zone_labels_reach_estimates_report_and_rerun(tmp_path, data_dir):
    """Issue 10: the sozNames of the pt01 .rda survive into estimates.npz, channels.csv, the report and
    Rerun; detection never drops the onset-zone channel AD2 (robust z 5.3) silently."""
    import csv
    import html as _html

    from ecogsteer.io.recording import read_recording
    from ecogsteer.preprocessing.preprocess import Preprocessing
    from ecogsteer.io.windows import plan_windows

    rda = data_dir / "ds003029_pt01_sz1_ezfragility" / "pt01EcoG.rda"  # data_dir has checked every file
    soz = ["ATT1", "ATT2", "AD1", "AD2", "AD3", "AD4", "PD1", "PD2", "PD3", "PD4"]
    rec = read_recording(rda)
    assert list(rec.soz_channels) == soz and rec.soz_source == "rda:sozNames"
    plan, _ = plan_windows(rec, window=1.0)  # all 84 channels, the default detection
    assert "AD2" in plan.channels and plan.kept_channels["AD2"].startswith("extreme: SD")
    assert "kept" in plan.kept_channels["AD2"] and not plan.bad_channels
    plan, _ = plan_windows(rec, window=1.0, preprocessing=Preprocessing(drop_extreme=True, keep_soz=False))
    assert plan.bad_channels["AD2"].endswith("(seizure-onset-zone channel)")  # dropped only on request, and said
    chans = ["G1", "G2", "ATT1", "AD1", "AD2", "PD1"]
    f = tmp_path / "pt01.toml"
    f.write_text(f"name = 'pt01'\n[[recordings]]\npath = '{rda}'\nchannels = {chans!r}\n"
                 "[[steer]]\nname = 'pre_to_ictal'\nsource = 'selected'\nhorizon = 30\n"
                 "[sensitivity]\nenabled = false\n")
    out = tmp_path / "out"
    run_pipeline(f, out, progress=False, use_cache=False)
    with np.load(out / "estimates.npz", allow_pickle=False) as z:
        assert z["soz"].tolist() == [c in soz for c in chans]
    rows = {r["channel"]: r for r in csv.DictReader(open(out / "channels.csv"))}
    assert rows["AD2"]["soz"] == "yes" and rows["G1"]["soz"] == "no"
    page = open(out / "report.html").read()
    page = _html.unescape(re.sub(r"<[^>]+>", " ", re.sub(r"<img[^>]*>", "", page)))
    assert "seizure-onset zone 10 channels (the file's sozNames): " + ", ".join(soz) in re.sub(r"\s+", " ", page)
    assert all(f"{c} (SOZ)" in page for c in ("ATT1", "AD1", "AD2", "PD1")) and "G1 (SOZ)" not in page
    reader = RrdReader(str(out / "recording.rrd"))
    names = [n for c in reader.stream().to_chunks() if c.entity_path == "/pt01EcoG/model/alpha" and c.is_static
             for n in c.to_record_batch().column("SeriesLines:names").to_pylist()[0]]
    assert names == [f"{c} (SOZ)" if c in soz else c for c in chans]
