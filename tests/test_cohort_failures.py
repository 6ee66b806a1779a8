"""Cohorts that keep going (issue 22): a damaged recording is a row of the failures table, every other one
is analysed, steered and published; the exit status says so (3), ``--fail-fast`` stops at the first; a
re-run retries what failed and reuses the cached window fits of the rest; a truncated file says so."""

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from ecogsteer.atomic import verify_result_set
from reliability_data import cli, edf_layout, one_error_line, tree, write_edf

TIMEOUT = 60  # each test takes well under 20 s on one core; the limit only catches a hang


def write_mat(path, n=2, seconds=12.0, sfreq=128.0, seed=3):
    """A NeuroVista-style ``.mat`` (``evData`` channels × samples in µV, ``Fs``) of a simulated network."""
    from ecogsteer.core.model import DTLFON, simulate

    rng = np.random.default_rng(seed)
    net = DTLFON(rng.uniform(0.2, 0.8, n), -0.3 * np.eye(n) + 0.05 * rng.normal(size=(n, n)))
    x = simulate(net, np.zeros(n), rng.standard_normal((int(seconds * sfreq) - 1, n))) * 50.0
    scipy.io.savemat(path, {"Fs": np.array([[sfreq]]), "evData": x.T})
    return Path(path)


def damaged_mat(path, keep=100_000):
    """A ``.mat`` cut to ``keep`` bytes in the middle of its signal (a copy that stopped early)."""
    write_mat(path, n=2, seconds=400.0)
    full = Path(path).read_bytes()
    assert len(full) > 5 * keep  # precondition: the cut is well inside the data
    Path(path).write_bytes(full[:keep])
    return Path(path)


def truncated_edf(path, n=8, seconds=40.0, keep=19):
    """An EDF whose header promises ``seconds`` 1-s records, of which only ``keep`` are in the file."""
    write_edf(path, n=n, seconds=seconds, seed=90)
    hdr, record, nrec, dur = edf_layout(path)
    assert nrec * dur == seconds  # precondition
    Path(path).write_bytes(Path(path).read_bytes()[:hdr + keep * record + record // 2])
    return Path(path)


SETTINGS = ("[windows]\nlength = 1.0\n[select]\npre = -3.0\nictal = 3.0\n[sensitivity]\nenabled = false\n"
            "[estimate]\nci = false\n")


def pipeline(folder, entries, *, T=10, rerun="off", report=False, extra=""):
    """A cohort pipeline: ``entries`` are file names or (file name, extra keys of its table); one steering
    problem per recording over ``T`` steps (none with ``T=None``)."""
    text = "name = 'cohort'\n" + "".join(f"[[recordings]]\npath = '{e}'\n" if isinstance(e, str) else
                                         f"[[recordings]]\npath = '{e[0]}'\n{e[1]}\n" for e in entries)
    text += SETTINGS + (f"[[steer]]\nname = 's'\nsource = 'selected'\nhorizon = {T}\n" if T else "")
    text += f"[output]\nrerun = '{rerun}'\nreport = {str(report).lower()}\n" + extra
    f = Path(folder) / "cohort.toml"
    f.write_text(text)
    return f


def published(out):
    """The files of the published result set (checked against its manifest)."""
    names = sorted(json.loads((out / "manifest.json").read_text())["files"])
    verify_result_set(out, names)
    return names


@pytest.fixture
def three(tmp_path):
    """Two good recordings and, between them, a ``.mat`` cut to 100 kB."""
    write_edf(tmp_path / "s0.edf", n=3, seconds=12.0, seed=0, onset=6.0)
    damaged_mat(tmp_path / "broken.mat")
    write_edf(tmp_path / "s1.edf", n=3, seconds=12.0, seed=1, onset=6.0)
    return tmp_path, ["s0.edf", ("broken.mat", "onset = 300.0"), "s1.edf"]


@pytest.mark.timeout(TIMEOUT)
def test_three_recordings_the_middle_one_damaged(three, capsys):
    from rerun.chunk import RrdReader

    folder, entries = three
    f = pipeline(folder, entries, rerun="save", report=True)
    out = folder / "out"
    rc, err, stdout = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 3, err
    lines = stdout.strip().splitlines()
    assert lines[-1] == "2 of 3 recordings analysed; 1 failed (see run.json)"
    assert any(ln.startswith("failed: broken (broken.mat) in the data stage: broken.mat: cannot be read as a "
                             "MATLAB file") for ln in lines)
    run = json.loads((out / "run.json").read_text())
    [row] = run["failures"]
    assert (row["recording"], row["file"], row["stage"], row["error"]) == ("broken", "broken.mat", "data",
                                                                           "RecordingError")
    assert row["reason"].startswith("broken.mat: cannot be read as a MATLAB file") and "\n" not in row["reason"]
    assert run["summary"] == {"recordings": 3, "analysed": 2, "failed": 1, "line": lines[-1]}
    assert set(run["recordings"]) == {"s0", "s1"} and set(run["steering"]) == {"s0_s", "s1_s"}
    files = published(out)
    for rec in ("s0", "s1"):  # the two good ones: analysed, steered and published as in any cohort
        assert {f"{rec}/estimates.npz", f"{rec}/estimation.json", f"{rec}_s/steering.npz",
                f"{rec}_s/summary.json"} <= set(files)
    assert not [p for p in tree(out) if "broken" in p]  # nothing of the damaged one, not even a folder
    assert {"report.html", "recording.rrd", "run.json"} <= set(files)
    html = (out / "report.html").read_text()
    glance = html[html.index("At a glance"):html.index("</div>", html.index("At a glance"))]
    assert "1 of 3 recordings could not be analysed and are not in this report: broken (data)" in glance
    section = html[html.index('<section id="failures">'):]
    section = section[:section.index("</section>")]
    assert "Recordings that failed" in section and "broken.mat" in section and "RecordingError" in section
    assert "Recording s0" in html and "Recording s1" in html and "Recording broken" not in html
    texts = [t for c in RrdReader(str(out / "recording.rrd")).stream().to_chunks()
             if c.entity_path == "/failures/broken" for row in c.to_record_batch().column("TextLog:text").to_pylist()
             for t in row]
    assert len(texts) == 1 and texts[0].startswith("broken (broken.mat) failed in the data stage")
    assert "cannot be read as a MATLAB file" in texts[0]


@pytest.mark.timeout(TIMEOUT)
def test_fail_fast_stops_at_the_first_and_keeps_the_previous_outputs(three, capsys):
    folder, entries = three
    out = folder / "out"
    f = pipeline(folder, ["s0.edf"])
    assert cli(["run", f, "--out", out, "--no-progress"], capsys)[0] == 0
    before = {p: (out / p).read_bytes() for p, s in tree(out).items() if s != "dir" and ".cache" not in p}
    f = pipeline(folder, entries)
    rc, err, _ = cli(["run", f, "--out", out, "--no-progress", "--fail-fast"], capsys)
    one_error_line(rc, [ln for ln in err if ln.startswith("ecogsteer:")], "broken.mat: cannot be read as a MATLAB file")
    assert not [ln for ln in err if "failed in the" in ln]  # stopped: no failures table, no other recording
    after = {p: (out / p).read_bytes() for p, s in tree(out).items() if s != "dir" and ".cache" not in p}
    assert after == before  # nothing half-written, the previous set untouched
    f.write_text(f.read_text() + "[cohort]\nfail_fast = true\n")  # the pipeline key does the same
    rc, err, _ = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 2 and "broken.mat" in err[-1]


@pytest.mark.timeout(TIMEOUT)
def test_a_rerun_retries_what_failed_and_reuses_the_rest(three, capsys):
    folder, entries = three
    out = folder / "out"
    f = pipeline(folder, entries)
    assert cli(["run", f, "--out", out, "--no-progress"], capsys)[0] == 3
    cached = {p: p.stat().st_mtime_ns for p in (out / ".cache").rglob("*.npz")}
    assert {p.parent.name for p in cached} == {"s0", "s1"}  # the damaged one left no cache either
    write_mat(folder / "broken.mat", n=2, seconds=16.0)  # the file is copied again, complete this time
    f.write_text(f.read_text().replace("onset = 300.0", "onset = 8.0\nsfreq = 128.0"))
    rc, err, stdout = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 0, err
    assert stdout.strip().splitlines()[-1] == "3 of 3 recordings analysed"
    run = json.loads((out / "run.json").read_text())
    assert run["failures"] == [] and set(run["recordings"]) == {"s0", "broken", "s1"}
    assert {"broken/estimates.npz", "broken_s/steering.npz"} <= set(published(out))
    # the good recordings' window fits came from the cache: not one of their chunks was fitted again
    assert {p: p.stat().st_mtime_ns for p in cached} == cached
    assert any(p.parent.name == "broken" for p in (out / ".cache").rglob("*.npz"))


@pytest.mark.timeout(TIMEOUT)
def test_every_recording_failing_fails_the_run_and_publishes_nothing(tmp_path, capsys, caplog):
    damaged_mat(tmp_path / "a.mat")
    (tmp_path / "b.edf").write_bytes(b"0" * 300)
    f = pipeline(tmp_path, [("a.mat", "onset = 1.0"), "b.edf"])
    out = tmp_path / "out"
    rc, err, _ = cli(["run", f, "--out", out, "--no-progress"], capsys)
    line = one_error_line(rc, [ln for ln in err if ln.startswith("ecogsteer:")],
                          "none of the 2 recordings could be analysed, nothing was published", "a (data: a.mat:",
                          "b (data: b.edf:")
    logged = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert [m.split(" failed in")[0] for m in logged] == ["recording a", "recording b"], line  # each, as it fails
    assert tree(out) == {}  # no result set, no lock, no staging


@pytest.mark.timeout(TIMEOUT)
def test_twelve_recordings_a_truncated_edf_and_a_damaged_mat(tmp_path, capsys):
    names = [f"sub{i:02d}.edf" for i in range(10)]
    for i, name in enumerate(names):
        write_edf(tmp_path / name, n=8, seconds=10.0, seed=i, onset=5.0)
    truncated_edf(tmp_path / "sub90.edf")
    damaged_mat(tmp_path / "broken.mat")
    entries = names[:4] + [("sub90.edf", "onset = 30.0")] + names[4:8] + [("broken.mat", "onset = 300.0")] + names[8:]
    f = pipeline(tmp_path, entries, T=5)
    out = tmp_path / "out"
    rc, err, stdout = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 3, err
    assert stdout.strip().splitlines()[-1] == "10 of 12 recordings analysed; 2 failed (see run.json)"
    run = json.loads((out / "run.json").read_text())
    rows = {r["recording"]: r for r in run["failures"]}
    assert list(rows) == ["sub90", "broken"]  # in the order of the pipeline file
    cut = rows["sub90"]
    assert (cut["file"], cut["stage"], cut["error"]) == ("sub90.edf", "data", "RecordingError")
    # the reason blames the truncation, not the onset
    assert cut["reason"] == ("sub90.edf: the file is truncated (the header promises 40 records (40 s), the file "
                             "holds 19 complete records (19 s); only those are read), so onset=30.0 s lies beyond "
                             "its end (19 s)")
    assert rows["broken"]["reason"].startswith("broken.mat: cannot be read as a MATLAB file")
    good = [n.split(".")[0] for n in names]
    assert sorted(run["recordings"]) == good and sorted(run["steering"]) == [f"{g}_s" for g in good]
    files = published(out)
    assert {f"{g}/estimates.npz" for g in good} | {f"{g}_s/steering.npz" for g in good} <= set(files)
    assert not [p for p in tree(out) if "sub90" in p or "broken" in p]
    for g in good:  # each analysed with its 8 channels and steered
        with np.load(out / f"{g}_s" / "steering.npz") as z:
            assert z["x"].shape == (6, 8)
    rc, err, stdout = cli(["run", f, "--out", tmp_path / "ff", "--no-progress", "--fail-fast"], capsys)
    one_error_line(rc, [ln for ln in err if ln.startswith("ecogsteer:")], "sub90.edf: the file is truncated")
    assert not (tmp_path / "ff").exists() or tree(tmp_path / "ff") == {}
    f.write_text(f.read_text().replace("path = 'sub90.edf'\nonset = 30.0", "path = 'sub90.edf'"))
    rc, err, stdout = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 3 and stdout.strip().splitlines()[-1] == "10 of 12 recordings analysed; 2 failed (see run.json)"
    rows = json.loads((out / "run.json").read_text())["failures"]
    assert [r["recording"] for r in rows] == ["sub90", "broken"]  # in the order of the file, not of the stages
    cut = rows[0]
    assert (cut["recording"], cut["stage"]) == ("sub90", "select")  # no onset at all: it cannot be selected
    assert cut["reason"].endswith("; the file is truncated (the header promises 40 records (40 s), the file holds "
                                  "19 complete records (19 s); only those are read): a mark in its missing part is "
                                  "lost")


@pytest.mark.timeout(TIMEOUT)
def test_a_truncated_recording_that_can_be_analysed_says_so(tmp_path, capsys):
    truncated_edf(tmp_path / "cut.edf", n=3, seconds=30.0, keep=14)
    write_edf(tmp_path / "whole.edf", n=3, seconds=14.0, seed=1, onset=7.0)
    f = pipeline(tmp_path, [("cut.edf", "onset = 7.0"), "whole.edf"], T=None, report=True)
    out = tmp_path / "out"
    rc, err, stdout = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 0, err
    note = ("truncated: the header promises 30 records (30 s), the file holds 14 complete records (14 s); "
            "only those are read")
    run = json.loads((out / "run.json").read_text())
    assert run["recordings"]["cut"]["warnings"] == [note] and run["recordings"]["whole"]["warnings"] == []
    assert json.loads((out / "cut" / "estimation.json").read_text())["recording"]["warnings"] == [note]
    html = (out / "report.html").read_text()
    glance = html[html.index("At a glance"):html.index("</div>", html.index("At a glance"))]
    assert f"Recording cut: the file is {note}." in glance and "Recording whole: the file" not in glance
    assert f"Read with a warning: the file is {note}." in html


@pytest.mark.timeout(TIMEOUT)
def test_a_rerun_refits_none_of_the_sensitivity_variants(tmp_path, capsys):
    write_edf(tmp_path / "r.edf", n=3, seconds=16.0, seed=4, onset=8.0)
    f = pipeline(tmp_path, ["r.edf"], T=None)
    f.write_text(f.read_text().replace("[sensitivity]\nenabled = false\n", "[sensitivity]\nenabled = true\n"
                                       "estimators = ['profile']\nbands = ['none']\nwindows = [2.0]\n"))
    out = tmp_path / "out"
    assert cli(["run", f, "--out", out, "--no-progress"], capsys)[0] == 0
    variants = {p: p.stat().st_mtime_ns for p in (out / ".cache" / "r" / "sensitivity").glob("*.npz")}
    assert len(variants) == 2  # the 2-s windows around the pre-ictal and the ictal model
    before = (out / "estimates.npz").read_bytes()
    rc, err, stdout = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 0 and stdout.strip().splitlines()[-1] == "1 of 1 recording analysed"
    assert {p: p.stat().st_mtime_ns for p in variants} == variants  # none fitted again
    assert (out / "estimates.npz").read_bytes() == before


@pytest.mark.timeout(TIMEOUT)
def test_a_recording_failing_in_the_steer_stage_takes_its_estimates_with_it(tmp_path, capsys):
    write_edf(tmp_path / "a.edf", n=3, seconds=12.0, seed=0, onset=6.0)
    write_edf(tmp_path / "b.edf", n=3, seconds=12.0, seed=1, onset=6.0)
    f = pipeline(tmp_path, ["a.edf", ("b.edf", "channels = ['C1', 'C2']")], T=5)
    f.write_text(f.read_text().replace("horizon = 5\n", "horizon = 5\ninputs = ['C0']\n"))
    out = tmp_path / "out"
    rc, err, stdout = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 3 and stdout.strip().splitlines()[-1] == "1 of 2 recordings analysed; 1 failed (see run.json)"
    [row] = json.loads((out / "run.json").read_text())["failures"]
    assert (row["recording"], row["stage"], row["error"]) == ("b", "steer", "PipelineError")
    assert "inputs names channel(s) C0 not among the channels of recording b (C1, C2)" in row["reason"]
    files = published(out)
    assert {"a/estimates.npz", "a_s/steering.npz"} <= set(files)
    assert not [p for p in tree(out) if p == "b" or p.startswith(("b/", "b_s"))]  # its estimates went with it
    run = json.loads((out / "run.json").read_text())
    assert set(run["recordings"]) == {"a"} and not [p for p in run["files"] if p.startswith("b")]


def test_two_outputs_in_one_folder_are_refused_before_any_data_is_read(tmp_path, capsys):
    for n in ("a", "b"):
        (tmp_path / f"{n}.edf").write_bytes(b"not an EDF")  # never read: the pipeline is wrong first
    f = pipeline(tmp_path, ["a.edf", ("b.edf", "name = 'a_s'")], T=5)
    rc, err, _ = cli(["run", f, "--out", tmp_path / "out", "--no-progress"], capsys)
    one_error_line(rc, [ln for ln in err if ln.startswith("ecogsteer:")], "two outputs would share the folder 'a_s'")
    assert not (tmp_path / "out").exists() or tree(tmp_path / "out") == {}


@pytest.mark.timeout(TIMEOUT)
def test_a_write_that_fails_for_one_recording_fails_only_that_one(tmp_path):
    """Every file past 100 kB fails to be written (RLIMIT_FSIZE: EFBIG, as a full disk would): only the
    24-channel recording writes one, so it alone fails, in the estimate stage, and leaves nothing."""
    import resource
    import signal
    import subprocess
    import sys

    write_edf(tmp_path / "a.edf", n=3, seconds=12.0, seed=0, onset=6.0)
    write_edf(tmp_path / "big.edf", n=24, seconds=12.0, seed=5, onset=6.0)
    write_edf(tmp_path / "c.edf", n=3, seconds=12.0, seed=1, onset=6.0)
    f = pipeline(tmp_path, ["a.edf", "big.edf", "c.edf"], T=5)

    def limit_writes():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    proc = subprocess.run([sys.executable, "-m", "ecogsteer.cli", "run", str(f), "--out", "out", "--no-progress"],
                          capture_output=True, text=True, timeout=TIMEOUT, preexec_fn=limit_writes, cwd=tmp_path)
    out = tmp_path / "out"
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "2 of 3 recordings analysed; 1 failed (see run.json)"
    [row] = json.loads((out / "run.json").read_text())["failures"]
    assert (row["recording"], row["stage"], row["error"]) == ("big", "estimate", "OutputError")
    assert row["reason"] == "cannot write out/big/estimates.npz: the file is larger than allowed (file-size limit)"
    assert {"a/estimates.npz", "a_s/steering.npz", "c/estimates.npz", "c_s/steering.npz"} <= set(published(out))
    left = tree(out)
    assert not [p for p in left if p.startswith(("big", ".staging")) or p.endswith((".tmp", ".partial"))
                or "lock" in p], left


@pytest.mark.timeout(2 * TIMEOUT)
def test_a_cohort_with_onset_zones_gets_the_statistics_across_recordings(tmp_path, capsys):
    """Issue 22, item 3: per recording the onset-zone AUC, across them the mean and a permutation test within
    recordings; in run.json, onset_zone_cohort.csv and the report (with the forest plot), numbers that
    match the recordings' own control.json."""
    import pandas as pd

    for i in range(3):
        write_edf(tmp_path / f"s{i}.edf", n=5, seconds=12.0, seed=10 + i, onset=6.0)
    entries = [(f"s{i}.edf", "soz = ['C0', 'C1']") for i in range(3)]
    extra = ("[control]\nmetrics = ['average']\nactuators = 0\nmap = false\npermutations = 400\n"
             "horizon = 0.05\n")
    f = pipeline(tmp_path, entries, T=None, report=True, extra=extra)
    out = tmp_path / "out"
    rc, err, _ = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 0, err
    run = json.loads((out / "run.json").read_text())
    oz = run["cohort"]["onset_zone"]["average_controllability"]
    assert oz["n_recordings"] == 3 and "Exploratory" in oz["note"]
    per = {r["recording"]: r for r in oz["recordings"]}
    for i in range(3):  # each recording's AUC is the one its own control stage computed
        own = json.loads((out / f"s{i}" / "control.json").read_text())
        auc = own["onset_zone"]["metrics"]["average_controllability"]["auc"]
        assert per[f"s{i}"]["auc"] == pytest.approx(auc, abs=1e-12)
        assert per[f"s{i}"]["n_onset"] == 2 and per[f"s{i}"]["n_other"] == 3
    assert oz["mean_auc"] == pytest.approx(np.mean([per[f"s{i}"]["auc"] for i in range(3)]))
    csv = pd.read_csv(out / "onset_zone_cohort.csv")
    assert list(csv["recording"]) == ["s0", "s1", "s2", "mean over recordings"]
    assert csv["p_value"].iloc[-1] == pytest.approx(oz["p_value"])
    assert "onset_zone_cohort.csv" in published(out)
    html = (out / "report.html").read_text()
    assert "The onset zone against the other electrodes, across recordings (exploratory)" in html
    assert "labels permuted within each recording" in html and "exact stability test" in html


@pytest.mark.timeout(2 * TIMEOUT)
def test_a_steering_problem_over_seconds_with_its_horizon_sweep(tmp_path, capsys):
    """Issue 21, item 4: [[steer]] horizon_seconds gives T = round(s x sfreq); sweep = true adds the final
    error against horizons of 0.1 … 10 s to summary.json and a figure to the report, every horizon a row."""
    write_edf(tmp_path / "s0.edf", n=2, seconds=12.0, seed=4, onset=6.0)
    f = tmp_path / "one.toml"
    f.write_text("name = 'one'\n[[recordings]]\npath = 's0.edf'\n" + SETTINGS
                 + "[[steer]]\nname = 's'\nsource = 'selected'\nhorizon_seconds = 0.5\nsweep = true\n"
                   "[output]\nrerun = 'off'\nreport = true\n")
    out = tmp_path / "out"
    rc, err, _ = cli(["run", f, "--out", out, "--no-progress"], capsys)
    assert rc == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["horizon"] == 64  # round(0.5 s x 128 Hz)
    sweep = s["horizon_sweep"]
    assert [r["horizon_seconds"] for r in sweep] == [0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0]
    assert [r["horizon"] for r in sweep] == [13, 26, 64, 128, 256, 640, 1280]
    assert all(r["status"] in ("ok", "inaccurate", "unverified", "skipped", "failed") for r in sweep)
    row = next(r for r in sweep if r["horizon"] == 64)
    assert row["status"] == s["status"] and row["final_error_relative"] == pytest.approx(s["final_error_relative"])
    html = (out / "report.html").read_text()
    assert "steered over horizons of 0.1 to 10 s" in html
