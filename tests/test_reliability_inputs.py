"""Issue 15, inputs: size bounds before allocating, corrupt recordings, malformed files without tracebacks,
messages that name the key/flag/file and are safe for a terminal, strict acceptance, no links out of the
data folder."""

import json
import logging
import os
import time
import warnings

import h5py
import numpy as np
import pytest
import scipy.io

from ecogsteer.errors import LimitError, PipelineError, ProblemError, RecordingError
from ecogsteer.io.recording import read_recording
from ecogsteer.pipeline.schema import load_pipeline
from ecogsteer.core.problem import load_problem

from reliability_data import (TOY_TOML, cli, edf_layout, mat73_header, one_error_line, set_edf_field, tree,
                              write_brainvision, write_edf)


def _pipeline(tmp_path, text, name="p.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


# --------------------------------------------------------------------------- 6. sizes bounded before allocating


def test_a_huge_horizon_is_refused_with_the_estimate_before_allocating(tmp_path, capsys):
    f = tmp_path / "big.toml"
    f.write_text(TOY_TOML.replace("horizon = 40", "horizon = 1000000000"))
    t = time.monotonic()
    rc, lines, _ = cli(["steer", f, "--out", tmp_path / "out"], capsys)
    assert time.monotonic() - t < 10
    line = one_error_line(rc, lines, "big.toml", "horizon = 1000000000", "would need about", "TiB", "available")
    assert len(line) < 300
    assert not (tmp_path / "out").exists()
    p = _pipeline(tmp_path, "[[steer]]\nname = 's'\nsource = 'paper:hup64'\nhorizon = 100000000\nmethod = 'qp'\n")
    from ecogsteer.pipeline.run import run_pipeline
    with pytest.raises(LimitError, match=r"\[\[steer\]\] #1: steering over horizon = 100000000 .* would need about"):
        run_pipeline(p, tmp_path / "o2")
    assert not (tmp_path / "o2").exists()


def test_simulate_and_topology_sizes_are_bounded(tmp_path):
    from ecogsteer.pipeline.run import run_pipeline

    p = _pipeline(tmp_path, "[simulate]\npre_seconds = 1e12\n")
    with pytest.raises(LimitError, match=r"\[simulate\]: 5.12e\+14 samples of 6 channels would need about"):
        run_pipeline(p, tmp_path / "o")
    for n in (10**6, 2, 101):
        p = _pipeline(tmp_path, f"[[steer]]\nsource = 'topology:erdos_renyi'\nn = {n}\n")
        with pytest.raises(PipelineError, match=r"n must lie in 5 … 100"):
            load_pipeline(p)
    p = _pipeline(tmp_path, "[scenarios]\nhorizon = 100000\n")
    with pytest.raises(PipelineError, match="horizon must be <= 2000"):
        load_pipeline(p)
    p = _pipeline(tmp_path, "[cohort]\nworkers = 100000\n")
    with pytest.raises(PipelineError, match="workers must be <= 256"):
        load_pipeline(p)


def test_window_memory_is_checked_before_any_window_is_read(tmp_path, monkeypatch):
    import ecogsteer.safety as safety
    from ecogsteer.pipeline.estimate import estimate_recording

    rec = write_edf(tmp_path / "w.edf", n=3, sfreq=128.0, seconds=16.0)
    need = safety.window_memory(2 * 8 * 128, 3)  # the window and, by default, as much history before it
    assert need == 8 * 2048 * (16 * 3 + 200)
    monkeypatch.setattr(safety, "available_memory", lambda: need - 1)  # a machine just too small
    with pytest.raises(LimitError, match=r"w\.edf: fitting windows of 2048 samples × 3 channels would need about "
                                         r"3.88 MiB of memory, more than the 3.87 MiB available"):
        estimate_recording(rec, window=8.0, progress=False)
    monkeypatch.setattr(safety, "available_memory", lambda: need)
    assert estimate_recording(rec, window=8.0, estimator="wavelet", ci=False, progress=False).n_windows == 2


def test_brainvision_header_claiming_1e8_channels_is_refused_at_once(tmp_path):
    vhdr = write_brainvision(tmp_path, n=3, nch_header=99_999_999)
    assert vhdr.stat().st_size < 600
    t = time.monotonic()
    with pytest.raises(RecordingError) as e:
        read_recording(vhdr)
    assert time.monotonic() - t < 5 and len(str(e.value)) < 300
    assert "NumberOfChannels=99999999 but [Channel Infos] lists 3 channels" in str(e.value)
    (tmp_path / "rec.eeg").write_bytes(b"\0" * 7)  # less than one sample of 3 float32 channels
    write_brainvision(tmp_path, n=3, samples=0)
    with pytest.raises(RecordingError, match="less than one sample"):
        read_recording(vhdr)


def test_hdf5_mat_declaring_a_huge_dataset_is_refused_with_the_estimate(tmp_path):
    path = tmp_path / "huge.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        f.create_dataset("evData", shape=(10**6, 10**5), dtype="f8", chunks=(1000, 100))  # nothing stored
        f.create_dataset("Fs", data=np.array([[400.0]]))
    mat73_header(path)
    assert path.stat().st_size < 10_000
    t = time.monotonic()
    with pytest.raises(LimitError) as e:
        read_recording(path)
    assert time.monotonic() - t < 5
    assert "huge.mat: variable evData of shape (100000, 1000000) would need about 2.18 TiB" in str(e.value)


def test_v5_mat_sizes_are_checked_from_the_header(tmp_path):
    path = tmp_path / "fs.mat"
    scipy.io.savemat(path, {"evData": np.zeros((2, 100)), "Fs": np.ones((3, 3))})
    with pytest.raises(RecordingError, match=r"fs\.mat: Fs must be one number, got an array of shape \(3, 3\)"):
        read_recording(path)


def test_messages_echoing_user_data_are_capped(tmp_path, capsys):
    keys = "\n".join(f"k{i} = {i}" for i in range(20000))
    p = _pipeline(tmp_path, keys)
    rc, lines, _ = cli(["run", p, "--out", tmp_path / "o"], capsys)
    line = one_error_line(rc, lines, "unknown key(s) k0, k1")
    assert "… and 19990 more" in line and len(line) < 1000
    (tmp_path / "long.json").write_text(json.dumps({"x" * 1_000_000: 1}))
    rc, lines, _ = cli(["steer", tmp_path / "long.json", "--out", tmp_path / "o"], capsys)
    line = one_error_line(rc, lines, "unknown key(s) xxx")
    assert len(line) < 800 and "more characters" in line


# --------------------------------------------------------------------------- 7. corrupt recordings


def test_truncated_edf_is_read_as_far_as_it_goes_with_one_warning(tmp_path, caplog):
    path = write_edf(tmp_path / "t.edf", seconds=16.0)
    hdr, record, nrec, dur = edf_layout(path)
    assert (nrec, dur) == (16, 1.0)
    path.write_bytes(path.read_bytes()[: hdr + 7 * record + record // 2])  # 7.5 of 16 records
    with caplog.at_level(logging.WARNING, logger="ecogsteer.io.recording"):
        rec = read_recording(path)
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["t.edf: truncated: the header promises 16 records (16 s), the file holds 7 complete "
                    "records (7 s); only those are read"]
    assert rec.duration == 7.0  # exactly the complete records, not a made-up length
    path.write_bytes(path.read_bytes()[: hdr + record // 3])
    with pytest.raises(RecordingError, match="holds no complete data record.*truncated"):
        read_recording(path)


@pytest.mark.parametrize("field, value, needle", [
    ((244, 252), "0", "record duration is 0 s"),
    ((244, 252), "-1", "record duration is -1 s"),
    ((244, 252), "nan", "record duration is nan s"),
    ((244, 252), "x", "the record duration of signal 1 is 'x', not a number"),
    ((236, 244), "0", "0 data records"),
    ((252, 256), "0", "0 signals"),
    ((252, 256), "9999", "9999 signals in a file of"),
    ((184, 192), "999", "a header of 999 bytes for 4 signals"),
])
def test_impossible_edf_headers_are_refused(tmp_path, field, value, needle):
    path = write_edf(tmp_path / "h.edf")
    set_edf_field(path, *field, value)
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    assert str(e.value).startswith("h.edf: ") and needle in str(e.value)


def test_edf_signal_fields_record_count_and_trailing_bytes(tmp_path, caplog):
    path = write_edf(tmp_path / "s.edf")
    ns = 4
    set_edf_field(path, 256 + ns * 216, 256 + ns * 216 + 8, "0")  # samples per record of signal 1
    with pytest.raises(RecordingError, match="signal 'C0' has 0 samples per record"):
        read_recording(path)
    path = write_edf(tmp_path / "d.edf")
    set_edf_field(path, 256 + ns * 120, 256 + ns * 120 + 8, "32767")  # digital min of C0 = its max
    with pytest.raises(RecordingError, match="signal 'C0' has digital minimum 32767 >= maximum 32767"):
        read_recording(path)
    path = write_edf(tmp_path / "u.edf")
    set_edf_field(path, 236, 244, "-1")
    with path.open("ab") as fh:
        fh.write(b"\0" * 10)
    with caplog.at_level(logging.WARNING, logger="ecogsteer.io.recording"):
        rec = read_recording(path)
    assert "u.edf: the header's record count is unknown (-1); 16 records from the file size" in caplog.text
    assert rec.duration == 16.0
    caplog.clear()
    path = write_edf(tmp_path / "x.edf")
    with path.open("ab") as fh:
        fh.write(b"\0" * 10)
    with caplog.at_level(logging.WARNING, logger="ecogsteer.io.recording"):
        read_recording(path)
    assert "x.edf: 10 bytes beyond the header's 16 records are ignored" in caplog.text


# --------------------------------------------------------------------------- 8. malformed files: no tracebacks


@pytest.mark.parametrize("suffix, text, needle", [
    (".json", "[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (".toml", "x = " + "[" * 3000 + "]" * 3000, "nested too deeply"),
    (".json", '{"a":' * 40 + "1" + "}" * 40, "nested more than 32 levels deep"),
    (".toml", "horizon = 1" + "0" * 400, "horizon: an integer of about 401 digits is out of range"),
    (".toml", "horizon = 1" + "0" * 5000, "malformed TOML"),  # beyond Python's digit limit
    (".json", '{"horizon": 1e400}', "horizon: inf is not a finite number"),
    (".json", '{"horizon": NaN}', "bad.json: horizon: NaN is not a finite number"),
    (".json", '{"state": {"x0": [1.0, Infinity, 2.0]}}', "bad.json: state.x0[1]: Infinity is not a finite number"),
    (".json", '{"state": {"xd": [-Infinity]}}', "state.xd[0]: -Infinity is not a finite number"),
    (".toml", "horizon = nan", "horizon: nan is not a finite number"),
    (".toml", "[state]\nx0 = [inf, 1, 2]", "state.x0[0]: inf is not a finite number"),
    (".json", '{"horizon": 9223372036854775808}', "out of range"),
    (".json", "\xff\xfe", "not UTF-8 text"),
])
def test_malformed_problem_files_are_one_line(tmp_path, capsys, suffix, text, needle):
    f = tmp_path / f"bad{suffix}"
    f.write_bytes(text.encode("latin-1"))
    one_error_line(*cli(["steer", f, "--out", tmp_path / "o"], capsys)[:2], needle, f"bad{suffix}")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("steer, needle", [
    ("source = 'paper:toy'\nconstraints = 5", "constraints must be a table [steer.constraints], got 5"),
    ("source = 'paper:toy'\n[steer.constraints]\nu_maks = 1.0", "unknown key(s) constraints.u_maks"),
    ("source = 'paper:toy'\n[steer.constraints]\nu_max = 'big'", "constraints.u_max must be a positive"),
    ("source = 'paper:toy'\n[steer.constraints]\nu_max = true", "constraints.u_max must be a positive"),
    ("source = 5", "source must be a string, got 5"),
    ("source = 'topology:erdos_renyi'\nn = 'ten'", "n must be an integer, got 'ten'"),
    ("source = 'topology:erdos_renyi'\nn = 2", "n must lie in 5"),
    ("source = 'topology:erdos_renyi'\nseed = -1", "seed must be >= 0"),
    ("source = 'topology:erdos_renyi'\nseed = 1.5", "seed must be an integer"),
    ("source = 'paper:toy'\nx0 = 'half'", 'x0 must be "pre", "ictal", "zeros", "ones" or a list'),
    ("source = 'paper:hup64'\nx0 = [1, 2]", "x0 must have 6 entries"),
    ("source = 'paper:hup64'\nxd = [1, 2, 3, 4, 5, '6']", "xd must hold numbers only"),
    ("source = 'paper:hup64'\nxd = [[1], 2, 3, 4, 5, 6]", "xd must be a flat list of numbers"),
    ("source = 'paper:hup64'\nx0 = 'pre'", 'x0 = "pre" needs source = "selected"'),
    ("source = 'paper:toy'\nmethod = 7", "method must be"),
    ("source = 'paper:toy'\n[steer.network]\nalpha = [0.1]", "applies only to source = \"inline\""),
    ("source = 'inline'\n[steer.network]\nalpha = [0.1]\nA = [[0.5]]\n[steer.target]\nalpha = [0.2]\n"
     "A = [['x']]\n[steer.state]\nx0 = [1]\nxd = [2]", "target.A must hold numbers only"),
    ("source = 'inline'\n[steer.network]\nalpha = [0.1]\nA = [[0.5]]\nbogus = 1\n[steer.target]\nalpha = [0.2]\n"
     "A = [[0.1]]\n[steer.state]\nx0 = [1]\nxd = [2]", "unknown key(s) network.bogus"),
])
def test_steer_tables_are_validated_at_load_time(tmp_path, steer, needle):
    f = _pipeline(tmp_path, f"[[steer]]\nname = 's'\n{steer}\n")
    with pytest.raises(PipelineError) as e:
        load_pipeline(f)
    assert needle in str(e.value) and str(f) in str(e.value), str(e.value)


def test_v73_mat_variable_that_is_a_group_and_truncated_mat(tmp_path):
    path = tmp_path / "g.mat"
    with h5py.File(path, "w", userblock_size=512) as f:
        f.create_group("evData").create_dataset("x", data=np.zeros(3))
        f.create_dataset("Fs", data=np.array([[400.0]]))
    mat73_header(path)
    with pytest.raises(RecordingError, match=r"g\.mat: variable evData is a MATLAB struct \(an HDF5 group\)"):
        read_recording(path)
    path = tmp_path / "t.mat"
    scipy.io.savemat(path, {"Fs": 250.0, "evData": np.random.default_rng(0).normal(size=(3, 5000))})
    path.write_bytes(path.read_bytes()[:60_000])
    with pytest.raises(RecordingError) as e:
        read_recording(path)
    assert str(e.value).startswith("t.mat: cannot be read as a MATLAB file") and "truncated or damaged" in str(e.value)


def test_anything_that_still_escapes_is_one_line_with_a_hint_and_v_shows_it(tmp_path, capsys, monkeypatch):
    import ecogsteer.core.design as design

    def broken(problem):
        raise TypeError("unsupported operand type(s)")

    monkeypatch.setattr(design, "steer", broken)
    f = tmp_path / "p.toml"
    f.write_text(TOY_TOML)
    rc, lines, _ = cli(["steer", f, "--out", tmp_path / "o"], capsys)
    assert rc == 1 and lines == ["ecogsteer: internal error: TypeError: unsupported operand type(s) "
                                 "(rerun with -v for the traceback)"]
    for argv in (["-v", "steer", f, "--out", tmp_path / "o"], ["steer", f, "--out", tmp_path / "o", "-v"]):
        with pytest.raises(TypeError, match="unsupported operand"):
            cli(argv, capsys)
    assert tree(tmp_path / "o") == {} if (tmp_path / "o").exists() else True


# --------------------------------------------------------------------------- 9. messages


@pytest.mark.parametrize("flag, value, needle", [
    ("--t-min", "nan", "--t-min must be a finite number, got nan"),
    ("--t-max", "inf", "--t-max must be a finite number, got inf"),
    ("--window", "0", "--window must be > 0, got 0"),
    ("--sfreq", "-400", "--sfreq must be > 0, got -400"),
    ("--onset", "-1", "--onset must be >= 0"),
    ("--n-channels", "0", "--n-channels must be >= 1, got 0"),
    ("--horizon", "0", "--horizon must be >= 1"),
    ("--notch", "nan", "--notch must be a finite number"),
    ("--memory", "-3", '--memory must be "full" or a non-negative integer'),
    ("--history", "nan", '--history must be "window" or a number of seconds >= 0'),
    ("--history", "soon", '--history must be "window"'),
])
def test_flag_errors_name_the_flag(tmp_path, capsys, flag, value, needle):
    rec = write_edf(tmp_path / "r.edf")
    one_error_line(*cli(["estimate", rec, "--out", tmp_path / "o", flag, value], capsys)[:2], needle)
    assert not (tmp_path / "o").exists()


def test_numpy_warnings_never_precede_the_error_line(tmp_path, capsys, monkeypatch):
    import ecogsteer.core.design as design
    from ecogsteer.errors import DivergenceError

    def noisy(problem):
        np.float64(1e308) * 10  # RuntimeWarning: overflow
        np.zeros(1) / np.zeros(1)  # RuntimeWarning: invalid value
        raise DivergenceError("the simulation left the float64 range at step 12")

    monkeypatch.setattr(design, "steer", noisy)
    f = tmp_path / "p.toml"
    f.write_text(TOY_TOML)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        rc, lines, _ = cli(["steer", f, "--out", tmp_path / "o"], capsys)
    assert lines == ["ecogsteer: error: the simulation left the float64 range at step 12"]


def test_control_characters_are_escaped(tmp_path, capsys):
    evil = "\x1b]0;pwned\x07\x1b[2J\u202e"
    f = tmp_path / "e.json"
    f.write_text(json.dumps({evil: 1}))
    rc, lines, _ = cli(["steer", f, "--out", tmp_path / "o"], capsys)
    line = one_error_line(rc, lines, "unknown key(s) \\x1b]0;pwned\\x07\\x1b[2J\\u202e")
    assert not any(ord(c) < 32 or 0x7F <= ord(c) < 0xA0 or c == "\u202e" for c in line)
    p = _pipeline(tmp_path, f"[[steer]]\nname = {json.dumps('a' + evil)}\nsource = 'paper:toy'\n")
    rc, lines, _ = cli(["run", p, "--out", tmp_path / "o"], capsys)
    line = one_error_line(rc, lines, "name must be a plain folder name", "\\x1b")
    assert "\x1b" not in line and "\x07" not in line


def test_folders_and_fifos_are_not_reported_as_missing(tmp_path, capsys):
    (tmp_path / "d.toml").mkdir()
    os.mkfifo(tmp_path / "f.toml")
    os.mkfifo(tmp_path / "f.edf")
    t = time.monotonic()
    one_error_line(*cli(["steer", tmp_path / "d.toml", "--out", tmp_path / "o"], capsys)[:2], "is a folder")
    one_error_line(*cli(["steer", tmp_path / "f.toml", "--out", tmp_path / "o"], capsys)[:2],
                   "is a named pipe (FIFO), not a regular file")
    one_error_line(*cli(["run", tmp_path / "f.toml", "--out", tmp_path / "o"], capsys)[:2], "named pipe")
    one_error_line(*cli(["estimate", tmp_path / "f.edf", "--out", tmp_path / "o"], capsys)[:2], "named pipe")
    p = _pipeline(tmp_path, "[[recordings]]\npath = 'f.edf'\n")
    one_error_line(*cli(["run", p, "--out", tmp_path / "o"], capsys)[:2], "recording", "named pipe")
    assert time.monotonic() - t < 30  # nothing blocked on a FIFO
    one_error_line(*cli(["steer", tmp_path / "nope.toml", "--out", tmp_path / "o"], capsys)[:2],
                   "problem file not found")


# --------------------------------------------------------------------------- 10. strict, consistent acceptance


@pytest.mark.parametrize("text, needle", [
    ('{"horizon": 3, "horizon": 4}', "duplicate key 'horizon'"),
    ('{"state": {"x0": [1, 2, 3], "x0": [1, 2, 3]}}', "duplicate key 'x0'"),
])
def test_json_duplicate_keys_are_refused_as_in_toml(tmp_path, text, needle):
    f = tmp_path / "d.json"
    f.write_text(text)
    with pytest.raises(ProblemError, match=needle):
        load_problem(f)
    g = tmp_path / "d.toml"
    g.write_text("horizon = 3\nhorizon = 4\n")
    with pytest.raises(ProblemError, match="malformed TOML"):
        load_problem(g)


@pytest.mark.parametrize("old, new, needle", [
    ("A = [[-0.8, 0.12, 0.2]", 'A = [["-0.8", 0.12, 0.2]', "network.A must hold numbers only, got '-0.8'"),
    ("x0 = [7.2, 4.6, 12.5]", 'x0 = [7.2, "4.6", 12.5]', "state.x0 must hold numbers only"),
    ("alpha = [0.0, 0.0, 0.0]", "alpha = [true, false, false]", "network.alpha must hold numbers only, got True"),
    ("alpha = [0.0, 0.0, 0.0]", "alpha = true", "network.alpha must hold numbers only, got True"),
    ("alpha = [0.5, 0.1, 0.8]", 'alpha = "0.5"', "target.alpha must hold numbers only"),
    ('B = [[1, 0, 0], [0, 1, 0], [0, 0, 0]]', "B = [[1, 0, 0], [0, true, 0], [0, 0, 0]]", "network.B must hold"),
    ("horizon = 40", 'horizon = "40"', "horizon must be a positive integer"),
    ("horizon = 40", "horizon = true", "horizon must be a positive integer"),
    ("horizon = 40", "horizon = 40\nname = 3", "name must be a string"),
])
def test_numbers_are_numbers_everywhere(tmp_path, old, new, needle):
    f = tmp_path / "p.toml"
    f.write_text(TOY_TOML.replace(old, new, 1))
    with pytest.raises(ProblemError) as e:
        load_problem(f)
    assert needle in str(e.value) and "p.toml" in str(e.value)


@pytest.mark.parametrize("text, needle", [
    ("[[steer]]\nsource = 'paper:toy'\nreverse = 'no'", "reverse must be true or false, got 'no'"),
    ("[[steer]]\nsource = 'paper:toy'\nreverse = 0", "reverse must be true or false, got 0"),
    ("[preprocess]\ncar = 'yes'", "car must be true or false"),
    ("[output]\nreport = 1", "report must be true or false"),
    ("[[recordings]]\npath = 'r.edf'\nallow_external = 'yes'", "allow_external must be true or false"),
    ("[windows]\nlength = true", "length must be a number, got True"),
    ("description = 5", "description must be a string"),
    ("[cohort]\nscheduler = 5", "scheduler must be an address string"),
    ("[output]\nrerun = ['save']", "rerun must be save, spawn, connect or off"),
])
def test_pipeline_values_are_strict(tmp_path, text, needle):
    (tmp_path / "r.edf").write_bytes(b"")
    f = _pipeline(tmp_path, text)
    with pytest.raises(PipelineError) as e:
        load_pipeline(f)
    assert needle in str(e.value), str(e.value)


@pytest.mark.parametrize("argv, needle", [
    (["--out", ""], "--out must name a path, got ''"),
    (["--out", "   "], "--out must name a path"),
    (["--out", "o", "--workers", "0"], "--workers must be >= 1, got 0"),
    (["--out", "o", "--workers", "-2"], "--workers must be >= 1"),
    (["--out", "o", "--workers", "100000"], "--workers must be <= 256"),
])
def test_run_flags_are_strict(tmp_path, capsys, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    f = _pipeline(tmp_path, "[[steer]]\nname = 's'\nsource = 'paper:toy'\nhorizon = 5\n[output]\nrerun = 'off'\n")
    one_error_line(*cli(["run", f, *argv], capsys)[:2], needle)
    assert sorted(os.listdir(tmp_path)) == ["p.toml"]  # nothing written in the current folder


# --------------------------------------------------------------------------- 11. links out of the data folder


def test_brainvision_files_outside_the_folder_need_an_explicit_option(tmp_path, capsys):
    data = tmp_path / "data"
    elsewhere = tmp_path / "elsewhere"
    data.mkdir()
    elsewhere.mkdir()
    vhdr = write_brainvision(data, datafile="../../etc/passwd")
    with pytest.raises(RecordingError, match=r"DataFile='\.\./\.\./etc/passwd' lies outside the recording's "
                                             r"folder: refused; allow it explicitly"):
        read_recording(vhdr)
    vhdr = write_brainvision(data, datafile="../elsewhere/rec.eeg", data_dir=elsewhere)
    with pytest.raises(RecordingError, match="DataFile='../elsewhere/rec.eeg' lies outside"):
        read_recording(vhdr)
    one_error_line(*cli(["estimate", vhdr, "--out", tmp_path / "o"], capsys)[:2], "lies outside",
                   "--allow-external")
    rec = read_recording(vhdr, allow_external=True)  # the user's explicit choice
    assert rec.n_channels == 3 and rec.n_samples == 500
    os.symlink(elsewhere / "rec.eeg", data / "link.eeg")  # a link inside the folder pointing out of it
    vhdr = write_brainvision(data, datafile="link.eeg", data_dir=tmp_path)
    with pytest.raises(RecordingError, match="DataFile='link.eeg' lies outside"):
        read_recording(vhdr)
    vhdr = write_brainvision(data, markerfile="/etc/hostname")
    with pytest.raises(RecordingError, match="MarkerFile='/etc/hostname' lies outside"):
        read_recording(vhdr)


def _mat73_with(path, build):
    with h5py.File(path, "w", userblock_size=512) as f:
        f.create_dataset("Fs", data=np.array([[250.0]]))
        build(f)
    mat73_header(path)
    return path


def test_hdf5_external_links_storage_and_virtual_datasets_need_an_explicit_option(tmp_path):
    signal = np.random.default_rng(3).normal(size=(1000, 2))  # h5py sees MATLAB's transpose
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_dataset("x", data=signal)
    linked = _mat73_with(tmp_path / "linked.mat",
                         lambda f: f.__setitem__("evData", h5py.ExternalLink(str(other), "x")))
    with pytest.raises(RecordingError, match=r"variable 'evData' is an HDF5 external link to .*other\.h5.*refused"):
        read_recording(linked)
    rec = read_recording(linked, allow_external=True)
    np.testing.assert_allclose(rec.get_data(), signal * 1e-6)
    raw = tmp_path / "raw.bin"
    raw.write_bytes(signal.astype("<f8").tobytes())
    ext = _mat73_with(tmp_path / "ext.mat", lambda f: f.create_dataset(
        "evData", shape=signal.shape, dtype="<f8", external=[(str(raw), 0, h5py.h5f.UNLIMITED)]))
    with pytest.raises(RecordingError, match="keeps its data in other files"):
        read_recording(ext)

    def virtual(f):
        layout = h5py.VirtualLayout(shape=signal.shape, dtype="f8")
        layout[:] = h5py.VirtualSource(str(other), "x", shape=signal.shape)
        f.create_virtual_dataset("evData", layout)

    with pytest.raises(RecordingError, match="keeps its data in other files"):
        read_recording(_mat73_with(tmp_path / "vds.mat", virtual))
    f = _pipeline(tmp_path, "[[recordings]]\npath = 'linked.mat'\nallow_external = true\n")
    assert load_pipeline(f).recordings[0].allow_external is True


@pytest.mark.parametrize("row, where", [
    ([0.5, 1e400, 2.0], "[1]: inf is not a finite number"),          # an infinity among floats
    ([1e308, 1e308, float("nan")], "[2]: nan is not a finite number"),  # fsum overflows before the NaN
    ([float("inf"), -float("inf")], "[1]: -inf is not a finite number"),
    ([0.5, 2 ** 70], "[1]: 1180591620717411303424 is out of range"),  # an int beyond 64 bits among floats
])
def test_rows_of_floats_are_checked_item_by_item(row, where):
    from ecogsteer.safety import check_document

    check_document({"A": [[0.5, 1e308, 1e308, -1e308]]}, "f")  # finite, though their sum overflows
    with pytest.raises(ValueError) as exc:
        check_document({"A": [[0.0, 1.0], row]}, "f")
    assert f"f: A[1]{where}" in str(exc.value)


@pytest.mark.parametrize("bad, shown", [([0.5, True], "True"), ([1, "2"], "'2'"), ([[0.5, 1.0], [None]], "None")])
def test_number_rows_refuse_booleans_and_strings(bad, shown):
    from ecogsteer.safety import check_numbers

    check_numbers([[0.5, 1], [2.0, -3]], "k")
    with pytest.raises(ValueError, match=f"k must hold numbers only, got {shown}"):
        check_numbers(bad, "k")
