"""Issue 15, outputs: names confined under --out, one process per output folder, verified cache entries,
result sets published as a unit, and Rerun failures as one line without partial files."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ecogsteer import atomic
from ecogsteer.atomic import ResultSet, output_lock, recover, verify_result_set
from ecogsteer.errors import OutputError, PipelineError
from ecogsteer.pipeline.schema import load_pipeline
from ecogsteer.io.results import read_steering
from ecogsteer.pipeline.run import run_pipeline
from ecogsteer.safety import check_name, confine, safe_name

from reliability_data import TOY_TOML, TWO_PROBLEMS, cli, free_port, one_error_line, tree, write_edf

PY = sys.executable


# --------------------------------------------------------------------------- 1. names that become paths


@pytest.mark.parametrize("name", ["../../x", "/tmp/abs", "a/b", "a\\b", "..", ".", ".cache", ".hidden", "",
                                  "x" * 101, "tab\there", "esc\x1b[31m", " padded", "report.html", "RUN.JSON",
                                  "a:b", "nul\x00"])
def test_hostile_names_are_refused_in_every_table(tmp_path, name):
    with pytest.raises(PipelineError, match="plain folder name"):
        check_name(name, "[[steer]] name", PipelineError)
    for table in ("[[steer]]\nsource = 'paper:toy'\n", "[[recordings]]\npath = 'r.edf'\n"):
        (tmp_path / "r.edf").write_bytes(b"")
        f = tmp_path / "p.toml"
        f.write_text(table + f"name = {json.dumps(name)}\n")
        with pytest.raises(PipelineError) as e:
            load_pipeline(f)
        assert "name" in str(e.value) and str(f) in str(e.value)
        assert "\x1b" not in str(e.value) and "\x00" not in str(e.value)


def test_names_derived_from_files_are_made_plain():
    assert safe_name("..sub:01") == "sub_01"
    assert safe_name("") == safe_name("...") == safe_name("report.html") == "recording"
    assert safe_name("a\x1b[2Jb") == "a_[2Jb"
    assert len(safe_name("y" * 300)) == 100


def test_confine_refuses_absolute_dotdot_and_links(tmp_path):
    out = tmp_path / "out"
    (out / "ok").mkdir(parents=True)
    assert confine(out, "ok", "f.npz") == out / "ok" / "f.npz"
    os.symlink(tmp_path, out / "link")
    for parts in (("..", "x"), ("/etc/passwd",), ("link", "x"), ("ok", "..", "..", "x")):
        with pytest.raises(OutputError, match="outside the output folder"):
            confine(out, *parts)


def test_two_recordings_sharing_an_output_folder_are_refused(tmp_path):
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "sub.edf").write_bytes(b"")
    f = tmp_path / "p.toml"
    f.write_text("[[recordings]]\npath = 'a/sub.edf'\n[[recordings]]\npath = 'b/sub.edf'\n")
    with pytest.raises(PipelineError, match="share the output folder sub"):
        load_pipeline(f)
    f.write_text("[[recordings]]\npath = 'a/sub.edf'\nname = 'X'\n[[recordings]]\npath = 'b/sub.edf'\nname = 'x'\n")
    with pytest.raises(PipelineError, match="share the output folder"):  # case-insensitive disks
        load_pipeline(f)


def test_a_linked_subfolder_cannot_carry_outputs_elsewhere(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    os.symlink(outside, out / "toy")  # DIR/toy -> elsewhere, where the run would put toy/steering.npz
    f = tmp_path / "two.toml"
    f.write_text(TWO_PROBLEMS.format(T=20))
    with pytest.raises(OutputError, match="outside the output folder"):
        run_pipeline(f, out, progress=False)
    assert list(outside.iterdir()) == []
    assert sorted(p.name for p in out.iterdir()) == ["toy"]  # no staging folder, lock or manifest left


# --------------------------------------------------------------------------- 2. one process per output folder


def test_a_second_command_on_a_locked_folder_is_refused_in_one_line(tmp_path, capsys):
    (tmp_path / "p.toml").write_text(TOY_TOML)
    out = tmp_path / "out"
    with output_lock(out, "ecogsteer run other"):
        rc, lines, _ = cli(["steer", tmp_path / "p.toml", "--out", out], capsys)
        line = one_error_line(rc, lines, "in use by another ecogsteer process", f"pid {os.getpid()}",
                              "ecogsteer run other")
        assert str(out) in line
        (tmp_path / "two.toml").write_text(TWO_PROBLEMS.format(T=20))
        with pytest.raises(OutputError, match="in use"):
            run_pipeline(tmp_path / "two.toml", out)
    assert cli(["steer", tmp_path / "p.toml", "--out", out], capsys)[0] == 0
    assert not (out / atomic.LOCK_NAME).exists()


def test_lock_of_a_killed_holder_is_free_and_concurrent_runs_never_mix(tmp_path):
    out = tmp_path / "out"
    holder = subprocess.Popen([PY, "-c", "import sys; from ecogsteer.atomic import output_lock\n"
                               f"with output_lock({str(out)!r}, 'holder'):\n print('held', flush=True)\n"
                               " sys.stdin.read()"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    f = tmp_path / "two.toml"
    f.write_text(TWO_PROBLEMS.format(T=20).replace('rerun = "off"', 'rerun = "save"'))
    proc = subprocess.run([PY, "-m", "ecogsteer.cli", "run", str(f), "--out", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines()[-1].startswith("ecogsteer: error: ")
    assert "in use by another ecogsteer process (pid" in proc.stderr and "Traceback" not in proc.stderr
    holder.kill()  # SIGKILL: no cleanup ran, the kernel released the flock
    holder.wait()
    # two runs at once on one folder: exactly one publishes, the other is refused; the .rrd decodes
    procs = [subprocess.Popen([PY, "-m", "ecogsteer.cli", "run", str(f), "--out", str(out)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    codes = sorted(rc for rc, _ in results)
    assert codes in ([0, 2], [0, 0]), results  # [0, 0]: the second started after the first had finished
    for rc, err in results:
        assert "Traceback" not in err
        if rc == 2:
            assert "in use by another ecogsteer process" in err
    from rerun.chunk import RrdReader

    assert "/steering/toy/u" in RrdReader(str(out / "recording.rrd")).store().schema().entity_paths()
    verify_result_set(out, ["run.json", "recording.rrd", "toy/steering.npz", "hup/summary.json"])
    assert not [p for p in tree(out) if p.endswith((".tmp", ".partial")) or ".staging-" in p]


def test_temporary_files_have_unique_names(tmp_path):
    from ecogsteer.viz import rerun as rrv

    path = tmp_path / "r.rrd"
    a = rrv.open_stream("save", path=path, recording_id="same")
    b = rrv.open_stream("save", path=path, recording_id="same")
    rrv.log_event(a, "from a", t=0.0, sfreq=1.0)
    open_files = sorted(p.name for p in tmp_path.iterdir())  # while open: each stream's own hidden file
    assert len(open_files) == 2 and all(n.startswith(".r.rrd.") and n.endswith(".tmp") for n in open_files)
    real, names = atomic.os.replace, []
    atomic.os.replace = lambda src, dst: (names.append(Path(src).name), real(src, dst))[1]
    try:
        rrv.close_stream(a, path)
        rrv.close_stream(b, path)
    finally:
        atomic.os.replace = real
    assert sorted(names) == open_files  # the files written as the streams went are the ones published
    assert [p.name for p in tmp_path.iterdir()] == ["r.rrd"]
    with output_lock(tmp_path / "o"):
        with ResultSet(tmp_path / "o", "x") as r1, ResultSet(tmp_path / "o", "y") as r2:
            assert r1.staging != r2.staging


# --------------------------------------------------------------------------- 3. verified cache entries


@pytest.fixture(scope="module")
def cached(tmp_path_factory):
    from ecogsteer.pipeline.estimate import estimate_recording

    d = tmp_path_factory.mktemp("cache")
    rec = write_edf(d / "c.edf", n=3, seconds=12.0)
    kw = dict(window=1.0, estimator="wavelet", ci=False, progress=False, chunk_windows=2)
    ref = estimate_recording(rec, **kw)
    return rec, kw, ref


def _damage(entries, how):
    import io

    p = entries[0]
    if how == "truncated":
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    elif how == "empty":
        p.write_bytes(b"")
    elif how == "fifo":
        p.unlink()
        os.mkfifo(p)
    elif how == "folder":
        p.unlink()
        p.mkdir()
    elif how == "link":
        p.unlink()
        os.symlink(entries[1], p)  # a well-formed entry, but another chunk's
    elif how in ("altered", "nan", "shape"):
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if how == "altered":  # well-formed npz, values changed, old check kept
            arrays["alpha"] = arrays["alpha"] + 1e-3
        else:  # re-checked entry with NaN / a wrong shape: its checksum is right, its content is not
            from ecogsteer.pipeline.batch import _save_chunk

            del arrays["__check__"]
            if how == "nan":
                arrays["A"] = arrays["A"].copy()
                arrays["A"][0, 0, 0] = np.nan
            else:
                arrays["alpha"] = arrays["alpha"][:, :2]
            _save_chunk(p, arrays)
            return
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        p.write_bytes(buf.getvalue())
    elif how == "foreign":  # another chunk's entry copied over this one
        p.write_bytes(entries[1].read_bytes())


@pytest.mark.timeout(120)
@pytest.mark.parametrize("how", ["truncated", "empty", "fifo", "folder", "link", "altered", "nan", "shape",
                                 "foreign"])
def test_damaged_cache_entries_are_recomputed_and_said_so_once(cached, tmp_path, caplog, how):
    import logging

    from ecogsteer.pipeline.estimate import estimate_recording

    rec, kw, ref = cached
    cache = tmp_path / "cache"
    estimate_recording(rec, cache_dir=cache, **kw)
    entries = sorted(cache.glob("*.npz"))
    assert len(entries) == 6
    _damage(entries, how)
    with caplog.at_level(logging.WARNING, logger="ecogsteer.pipeline.batch"):
        res = estimate_recording(rec, cache_dir=cache, **kw)  # a FIFO entry must not block
    for k in ("alpha", "A", "t_start", "x_end", "r2"):
        assert np.array_equal(getattr(res, k), getattr(ref, k)), k
    warn = [r.getMessage() for r in caplog.records if "cached chunks" in r.getMessage()]
    assert len(warn) == 1 and warn[0].startswith("c.edf: recomputing 1 of 6 cached chunks"), warn
    if how != "folder":  # the entry was rewritten: the next run takes all six from the cache
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="ecogsteer.pipeline.batch"):
            estimate_recording(rec, cache_dir=cache, **kw)
        assert "6 of 6 chunks from the cache" in caplog.text and "recomputing" not in caplog.text


# --------------------------------------------------------------------------- 4. atomic result sets


def _steer_problem(tmp_path, horizon):
    f = tmp_path / f"p{horizon}.toml"
    f.write_text(TOY_TOML.replace("horizon = 40", f"horizon = {horizon}"))
    return f


def test_interrupted_publication_is_never_read_as_a_mix_and_is_completed(tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    assert cli(["steer", _steer_problem(tmp_path, 150), "--out", out], capsys)[0] == 0
    real = os.replace
    moved = []

    def dying_replace(src, dst):  # the process dies after the first file of the new set was renamed
        if ".staging-" in str(src) and not str(src).endswith(".tmp"):
            if moved:
                raise KeyboardInterrupt
            moved.append(dst)
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", dying_replace)
    rc, lines, _ = cli(["steer", _steer_problem(tmp_path, 7), "--out", out], capsys)
    monkeypatch.setattr(atomic.os, "replace", real)
    assert rc == 130
    # the new steering.npz (T = 7) sits beside the old summary.json (horizon 150): readers refuse it
    with pytest.raises(OutputError, match="interrupted"):
        read_steering(out)
    with output_lock(out):
        recover(out)  # what the next command on the folder does first
    arrays, summary = read_steering(out)
    assert arrays["u"].shape[0] == summary["horizon"] == 7
    assert not [p for p in tree(out) if p.endswith(".tmp") or ".staging-" in p]


def test_a_failing_run_leaves_the_previous_set_untouched(tmp_path, monkeypatch):
    import ecogsteer.core.design as design

    f = tmp_path / "two.toml"
    f.write_text(TWO_PROBLEMS.format(T=20))
    out = tmp_path / "out"
    run_pipeline(f, out, progress=False)
    before = {p: (out / p).read_bytes() for p, s in tree(out).items() if s != "dir"}
    real, calls = design.steer, []

    def steer_then_fail(problem):
        calls.append(problem.name)
        if len(calls) == 2:
            raise RuntimeError("solver crashed")
        return real(problem)

    monkeypatch.setattr(design, "steer", steer_then_fail)
    f.write_text(TWO_PROBLEMS.format(T=9))
    with pytest.raises(RuntimeError, match="solver crashed"):
        run_pipeline(f, out, progress=False)
    after = {p: (out / p).read_bytes() for p, s in tree(out).items() if s != "dir"}
    assert after == before  # not one file of the failed run, nothing left over
    assert read_steering(out / "toy")[0]["u"].shape == (20, 3)


def test_a_second_pipeline_replaces_the_first_set_without_leftovers(tmp_path):
    out = tmp_path / "out"
    f = tmp_path / "two.toml"
    f.write_text(TWO_PROBLEMS.format(T=20))
    run_pipeline(f, out, progress=False)
    (out / "notes.txt").write_text("mine")  # a file of the user's, not of any result set
    g = tmp_path / "one.toml"
    g.write_text("[[steer]]\nname = 'only'\nsource = 'paper:toy'\nhorizon = 12\n[output]\nrerun = 'off'\n"
                 "report = false\n")
    run_pipeline(g, out, progress=False)
    files = {p for p, s in tree(out).items() if s != "dir"}
    assert files == {"manifest.json", "run.json", "steering.npz", "summary.json", "notes.txt"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["files"]) == files - {"manifest.json", "notes.txt"}
    assert read_steering(out)[1]["horizon"] == 12
    # a file from another run dropped in: the reader says so instead of mixing them
    other = tmp_path / "other"
    run_pipeline(f, other, progress=False)
    (out / "summary.json").write_bytes((other / "toy" / "summary.json").read_bytes())
    with pytest.raises(OutputError, match="differs from the result set"):
        read_steering(out)


@pytest.mark.timeout(300)
def test_sigterm_cleans_up_and_keeps_the_previous_outputs(tmp_path):
    edfs = [write_edf(tmp_path / f"s{i}.edf", n=3, seconds=40.0, seed=i, onset=20.0) for i in range(2)]
    f = tmp_path / "c.toml"
    f.write_text("".join(f"[[recordings]]\npath = '{p.name}'\n" for p in edfs) +
                 "[windows]\nlength = 1.0\n[estimate]\nestimator = 'profile'\n[select]\npre = -6.0\nictal = 6.0\n"
                 "[[steer]]\nname = 's'\nsource = 'selected'\nhorizon = 20\n[output]\nrerun = 'save'\n"
                 "report = false\n[cohort]\nchunk_windows = 2\n")
    out = tmp_path / "out"
    g = tmp_path / "quick.toml"
    g.write_text(TWO_PROBLEMS.format(T=20))
    run_pipeline(g, out, progress=False)
    before = {p: (out / p).read_bytes() for p, s in tree(out).items() if s != "dir"}
    proc = subprocess.Popen([PY, "-m", "ecogsteer.cli", "run", str(f), "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while time.time() - t0 < 200 and len(list((out / ".cache").rglob("*.npz"))) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 143
    assert proc.stderr.read().strip().splitlines()[-1] == "ecogsteer: terminated"
    left = tree(out)
    assert not [p for p in left if p.endswith((".tmp", ".partial")) or ".staging-" in p or "lock" in p], left
    after = {p: (out / p).read_bytes() for p, s in left.items() if s != "dir" and not p.startswith(".cache")}
    assert after == before


# --------------------------------------------------------------------------- 5. Rerun failures


def test_connect_to_nothing_fails_fast_in_one_line(tmp_path, capsys):
    f = tmp_path / "two.toml"
    f.write_text(TWO_PROBLEMS.format(T=20))
    out = tmp_path / "out"
    port = free_port()
    t = time.monotonic()
    rc, lines, _ = cli(["run", f, "--out", out, "--rerun", "connect", f"rerun+http://127.0.0.1:{port}/proxy"], capsys)
    assert time.monotonic() - t < 10
    one_error_line(rc, lines, "nothing listens at 127.0.0.1", str(port), "connection refused")
    assert not out.exists()
    for url, needle in (("foo://bar", "malformed URL"), ("rerun+http://[::1", "malformed URL"),
                        ("rerun+http:///proxy", "no host"), ("rerun+http://127.0.0.1:99999/x", "malformed URL")):
        rc, lines, _ = cli(["run", f, "--out", out, "--rerun", "connect", url], capsys)
        one_error_line(rc, lines, needle)


def test_spawn_without_a_display_is_one_line(tmp_path, capsys, monkeypatch):
    from ecogsteer.viz import rerun as rrv

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(rrv, "_port_open", lambda port, host="127.0.0.1": False)
    f = tmp_path / "two.toml"
    f.write_text(TWO_PROBLEMS.format(T=20))
    rc, lines, _ = cli(["run", f, "--out", tmp_path / "out", "--rerun", "spawn"], capsys)
    one_error_line(rc, lines, "needs a display")
    assert not (tmp_path / "out").exists()


def _run_with_file_size_limit(argv, limit, cwd):
    """``ecogsteer ARGV`` with every write past ``limit`` bytes failing (RLIMIT_FSIZE: EFBIG, as a full disk)."""
    import resource

    def limit_writes():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([PY, "-m", "ecogsteer.cli", *map(str, argv)], capture_output=True, text=True,
                          timeout=300, preexec_fn=limit_writes, cwd=cwd)


def test_a_full_disk_while_writing_the_rrd_is_one_line_and_leaves_nothing(tmp_path):
    write_edf(tmp_path / "long.edf", n=3, seconds=120.0, onset=60.0)
    f = tmp_path / "p.toml"
    f.write_text("[[recordings]]\npath = 'long.edf'\n[estimate]\nci = false\n"
                 "[[steer]]\nname = 's'\nsource = 'selected'\nhorizon = 20\n[select]\npre = -6.0\nictal = 6.0\n"
                 "[output]\nrerun = 'save'\nreport = false\n")
    out = tmp_path / "out"
    proc = _run_with_file_size_limit(["run", f, "--out", out, "--no-progress", "--no-cache"], 200_000, tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("ecogsteer: error: cannot write ") and "recording.rrd" in last and "limit" in last
    assert tree(out) == {}  # no partial .rrd keeping the disk full, no half-published set
    # a real full disk where the machine lets us mount one.  The .rrd is written as the run goes (issue 22): the
    # disk is sized so that the estimation's working files fit (with the recording's 124 kB layout) and the
    # 1.4 MB recording does not; the failed .rrd frees its space at once, and the run fails at its end
    full = _tmpfs(tmp_path / "full", "768k")
    if full is not None:
        try:
            proc = subprocess.run([PY, "-m", "ecogsteer.cli", "run", str(f), "--out", str(full / "out"),
                                   "--no-progress", "--no-cache"], capture_output=True, text=True, timeout=300)
            assert proc.returncode == 2 and "no space left on the device" in proc.stderr.splitlines()[-1]
            assert tree(full) == {}
        finally:
            subprocess.run(["umount", str(full)], check=False)


def _tmpfs(d, size, ro=False):
    d.mkdir()
    opts = ("ro," if ro else "") + f"size={size}"
    if subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(d)], capture_output=True).returncode:
        return None
    return d


def _readonly_dir(tmp_path):
    if os.geteuid() != 0:
        d = tmp_path / "ro"
        d.mkdir()
        d.chmod(0o555)
        return d, lambda: d.chmod(0o755)
    d = _tmpfs(tmp_path / "ro", "1m", ro=True)
    if d is None:
        pytest.skip("running as root without permission to mount a read-only file system")
    return d, lambda: subprocess.run(["umount", str(d)], check=False)


def test_read_only_out_is_one_line(tmp_path, capsys):
    d, undo = _readonly_dir(tmp_path)
    try:
        (tmp_path / "p.toml").write_text(TOY_TOML)
        for argv in (["steer", tmp_path / "p.toml", "--out", d / "out"], ["steer", tmp_path / "p.toml", "--out", d]):
            rc, lines, _ = cli(argv, capsys)
            line = one_error_line(rc, lines, "cannot write to the output folder")
            assert "read-only" in line or "permission denied" in line
    finally:
        undo()
    (tmp_path / "file").write_text("x")
    one_error_line(*cli(["steer", tmp_path / "p.toml", "--out", tmp_path / "file"], capsys)[:2],
                   "exists and is not a folder")


def test_result_set_scratch_folder_is_hidden_and_removed(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with ResultSet(out, "test") as rs:
        with rs.scratch(".work-") as work:
            (work / "big.npy").write_bytes(b"x")
            (rs.staging / "kept.txt").write_text("kept")
            assert work.parent == rs.staging and work.name.startswith(".work-")
            assert rs.staged() == ["kept.txt"]  # the scratch folder is not part of the set
        assert not work.exists()
        with pytest.raises(RuntimeError):
            with rs.scratch(".work-") as work2:
                raise RuntimeError("failed inside")
        assert not work2.exists()
        with pytest.raises(ValueError, match="must start with '.'"):
            with rs.scratch("visible-"):
                pass
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == ["kept.txt", "manifest.json"]


def test_a_lock_that_cannot_be_written_leaves_nothing(tmp_path, monkeypatch):
    # issue 22: a failed `ecogsteer steer` on a full disk left .ecogsteer.lock (and its new folder) in --out
    import errno

    def no_space(*_):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "pwrite", no_space)
    with pytest.raises(OutputError, match="no space left"):
        with output_lock(tmp_path / "out", "steer"):
            pass
    assert not (tmp_path / "out").exists()
    (tmp_path / "kept").mkdir()  # a folder that existed stays, without the lock
    with pytest.raises(OutputError):
        with output_lock(tmp_path / "kept", "steer"):
            pass
    assert tree(tmp_path / "kept") == {}


def test_steer_on_a_full_disk_leaves_nothing_in_out(tmp_path):
    full = _tmpfs(tmp_path / "full", "64k")
    if full is None:
        pytest.skip("running without permission to mount a small tmpfs (the in-process test above covers the lock)")
    try:
        problem = tmp_path / "toy.toml"
        problem.write_text(TOY_TOML)
        fd = os.open(full / "filler", os.O_WRONLY | os.O_CREAT)  # fill the disk to the last byte, unbuffered
        try:
            for size in (4096, 1):
                while True:
                    try:
                        os.write(fd, b"\0" * size)
                    except OSError:
                        break
        finally:
            os.close(fd)
        proc = subprocess.run([PY, "-m", "ecogsteer.cli", "steer", str(problem), "--out", str(full / "out")],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert "no space left" in proc.stderr.strip().splitlines()[-1]
        assert sorted(p.name for p in full.iterdir()) == ["filler"]
    finally:
        subprocess.run(["umount", str(full)], check=False)
