"""Rerun logging: write an .rrd, read it back with rerun.chunk.RrdReader, compare with what was logged."""

import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from ecogsteer.viz import rerun as ev

CH = ["$G11", "<x>", "LG 3"]
SFREQ = 200.0
T0 = 1.5


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """Log one of everything to an .rrd; return the inputs and the file."""
    rng = np.random.default_rng(7)
    K, n, W, T, p = 2500, 3, 9, 20, 2
    d = {
        "data": rng.standard_normal((K, n)),
        "t_start": T0 + 0.5 * np.arange(W),
        "alpha": rng.uniform(0.1, 0.9, (W, n)),
        "A": rng.standard_normal((W, n, n)),
        "rho": rng.uniform(0.5, 1.5, W),
        "nun": rng.integers(0, 3, W).astype(float),
        "x": rng.standard_normal((T + 1, n)),
        "x_target": rng.standard_normal((T + 1, n)),
        "u": rng.standard_normal((T, p)),
        "u_tilde": rng.standard_normal((T, p)),
        "K": rng.standard_normal((p, n)),
        "xd": np.array([5.0, 5.0, 5.0]),
        "net": np.array([[0.3, 0.0, -0.2], [0.5, -0.1, 0.0], [0.0, 0.05, 0.0]]),
    }
    path = tmp_path_factory.mktemp("rrd") / "recording.rrd"
    rec = ev.open_stream("save", path=path, recording_id="test-run",
                         blueprint=ev.default_blueprint(CH, ["pre to ictal"]))
    ev.log_signals(rec, d["data"], SFREQ, CH, t0=T0)
    ev.log_estimates(rec, d["t_start"], d["alpha"], d["A"], CH, sfreq=SFREQ, onset=2.0, offset=4.25,
                     log_effective=True)
    ev.log_stability(rec, d["t_start"], d["rho"], d["nun"], sfreq=SFREQ)
    ev.log_steering(rec, "pre to ictal", x=d["x"], x_target=d["x_target"], u=d["u"], u_tilde=d["u_tilde"],
                    K=d["K"], channels=CH, xd=d["xd"])
    ev.log_network(rec, "/network/pre", d["net"], CH)
    d["partial_before"] = {p.name: p.stat().st_size for p in path.parent.iterdir()}
    ev.close_stream(rec, path)
    d["path"] = path
    return d


def _chunks(path):
    return list(RrdReader(str(path)).stream().to_chunks())


@pytest.fixture(scope="module")
def tables(logged):
    """entity -> one pyarrow Table of all its non-static rows; ('static', entity) -> static rows."""
    out = {}
    for c in _chunks(logged["path"]):
        key = ("static", c.entity_path) if c.is_static else c.entity_path
        out.setdefault(key, []).append(pa.Table.from_batches([c.to_record_batch()]))
    return {k: pa.concat_tables(v, promote_options="permissive") for k, v in out.items()}


def _scalars(table, index):
    """Scalars as (rows, n), rows ordered by the index column."""
    order = np.argsort(table.column(index).to_numpy())
    vals = [np.asarray(v.as_py(), dtype=float) for v in table.column("Scalars:scalars")]
    return np.array(vals)[order], np.sort(table.column(index).to_numpy())


def _seconds(col) -> np.ndarray:
    return np.array([v.total_seconds() for v in col.to_pylist()])


def test_save_is_written_as_it_goes_and_published_atomically(logged):
    path = logged["path"]
    # while the stream was open: one hidden temporary file, already holding the raw signals (issue 22) ...
    (name, size), = logged["partial_before"].items()
    assert name.startswith(".recording.rrd.") and name.endswith(".tmp")
    assert size >= logged["data"].nbytes
    # ... and at close only the published file, a complete recording (Rerun's verifier reads it to its footer)
    assert path.is_file() and [p.name for p in path.parent.iterdir()] == [path.name]
    assert path.stat().st_size > size
    verify = subprocess.run([ev._viewer_command(0, "1GiB")[0], "rrd", "verify", str(path)], capture_output=True,
                            text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    assert RrdReader(str(path)).store().schema().entity_paths()  # the footer's manifest (absent when cut short)


def test_entity_paths(logged):
    paths = set(RrdReader(str(logged["path"])).store().schema().entity_paths())
    root = "/steering/pre\\ to\\ ictal"
    expected = {"/ecog/raw", "/model/alpha", "/model/A", "/model/A_plus_diag_alpha", "/events",
                "/model/stability/reed_radius", "/model/stability/long_memory_unstable", "/network/pre",
                f"{root}/x/achieved", f"{root}/x/target", f"{root}/x/desired", f"{root}/u",
                f"{root}/u_tilde", f"{root}/K"}
    assert expected <= paths, expected - paths


def test_row_counts(logged, tables):
    K, W = logged["data"].shape[0], logged["t_start"].size
    T = logged["u"].shape[0]
    root = "/steering/pre\\ to\\ ictal"
    want = {"/ecog/raw": K, "/model/alpha": W, "/model/A": W, "/model/A_plus_diag_alpha": W,
            "/model/stability/reed_radius": W, "/model/stability/long_memory_unstable": W,
            "/events": 2, f"{root}/x/achieved": T + 1, f"{root}/x/target": T + 1,
            f"{root}/x/desired": 11, f"{root}/u": T, f"{root}/u_tilde": T, f"{root}/K": 1}
    got = {e: tables[e].num_rows for e in want}
    assert got == want


def test_raw_signal_values_and_both_timelines(logged, tables):
    tab = tables["/ecog/raw"]
    vals, samples = _scalars(tab, "sample")
    K = logged["data"].shape[0]
    np.testing.assert_array_equal(vals, logged["data"])
    k0 = round(T0 * SFREQ)  # 300
    np.testing.assert_array_equal(samples, np.arange(k0, k0 + K))
    secs = np.sort(_seconds(tab.column("time")))
    np.testing.assert_allclose(secs, T0 + np.arange(K) / SFREQ, atol=1e-9)
    names = tables[("static", "/ecog/raw")].column("SeriesLines:names").to_pylist()
    assert names == [CH]


def test_alpha_and_stability_series(logged, tables):
    vals, samples = _scalars(tables["/model/alpha"], "sample")
    np.testing.assert_array_equal(vals, logged["alpha"])
    np.testing.assert_array_equal(samples, np.rint(logged["t_start"] * SFREQ).astype(int))
    rho, _ = _scalars(tables["/model/stability/reed_radius"], "sample")
    np.testing.assert_array_equal(rho[:, 0], logged["rho"])
    nun, _ = _scalars(tables["/model/stability/long_memory_unstable"], "sample")
    np.testing.assert_array_equal(nun[:, 0], logged["nun"])


def _images(table):
    order = np.argsort(table.column("sample").to_numpy())
    bufs = [np.frombuffer(bytes(b.as_py()[0]), dtype=np.float32) for b in table.column("DepthImage:buffer")]
    return np.array(bufs)[order]


def test_A_heatmaps(logged, tables):
    A, al = logged["A"], logged["alpha"]
    W, n, _ = A.shape
    imgs = _images(tables["/model/A"]).reshape(W, n, n)
    np.testing.assert_array_equal(imgs, A.astype(np.float32))
    static = tables[("static", "/model/A")]
    (fmt,) = [f[0] for f in static.column("DepthImage:format").to_pylist() if f]
    assert (fmt["width"], fmt["height"]) == (n, n)
    (rng,) = [r[0] for r in static.column("DepthImage:depth_range").to_pylist() if r]
    off = [abs(A[w, i, j]) for w in range(W) for i in range(n) for j in range(n) if i != j]
    assert -rng[0] == rng[1] == pytest.approx(np.percentile(off, 99), rel=1e-6)  # the couplings set the scale
    # A + diag(alpha), built entry by entry
    eff = np.array([[[A[w, i, j] + (al[w, i] if i == j else 0.0) for j in range(n)] for i in range(n)]
                    for w in range(W)])
    np.testing.assert_allclose(_images(tables["/model/A_plus_diag_alpha"]).reshape(W, n, n), eff, rtol=1e-6)


def test_events_at_onset_and_offset(tables):
    tab = tables["/events"]
    got = sorted(zip(_seconds(tab.column("time")), [t[0] for t in tab.column("TextLog:text").to_pylist()]))
    assert [g[0] for g in got] == [2.0, 4.25]
    assert "onset" in got[0][1] and "offset" in got[1][1]
    assert np.sort(tab.column("sample").to_numpy()).tolist() == [400, 850]


def test_steering_values(logged, tables):
    root = "/steering/pre\\ to\\ ictal"
    for ent, key in (("x/achieved", "x"), ("x/target", "x_target"), ("u", "u"), ("u_tilde", "u_tilde")):
        vals, steps = _scalars(tables[f"{root}/{ent}"], "step")
        np.testing.assert_array_equal(vals, logged[key])
        np.testing.assert_array_equal(steps, np.arange(len(logged[key])))
    xd, steps = _scalars(tables[f"{root}/x/desired"], "step")
    np.testing.assert_array_equal(xd, np.vstack([logged["xd"]] * 11))
    assert steps.tolist() == [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20]  # T = 20: markers every T/10 steps
    tensor = tables[f"{root}/K"].column("Tensor:data").to_pylist()[0][0]
    assert tensor["shape"] == [2, 3] and tensor["names"] == ["input", "state"]
    np.testing.assert_array_equal(np.reshape(tensor["buffer"], (2, 3)), logged["K"])
    assert tables[f"{root}/K"].column("step").to_pylist() == [0]


def test_network_edges_and_weights(logged, tables):
    A = logged["net"]
    tab = tables[("static", "/network/pre")]
    edges = [(e["first"], e["second"]) for e in tab.column("GraphEdges:edges").to_pylist()[0]]
    weights = tab.column("weight").to_pylist()[0]
    want = {(CH[j], CH[i]): A[i, j] for i in range(3) for j in range(3) if i != j and A[i, j] != 0}
    assert dict(zip(edges, weights)) == pytest.approx(want)
    assert len(edges) == 3
    assert tab.column("GraphNodes:node_ids").to_pylist()[0] == CH
    assert tab.column("GraphEdges:graph_type").to_pylist()[0] == [2]  # directed


def test_network_without_edges(tmp_path):
    path = tmp_path / "net.rrd"
    with ev.recording_stream("save", path=path) as rec:
        ev.log_network(rec, "/network/diag", np.diag([0.5, -0.2]), ["a", "b"])
    (chunk,) = [c for c in _chunks(path) if c.entity_path == "/network/diag"]
    rb = chunk.to_record_batch()
    assert rb.column("GraphNodes:node_ids").to_pylist() == [["a", "b"]]
    assert rb.column("GraphEdges:edges").to_pylist() == [[]]


def test_context_manager_discards_on_error(tmp_path):
    path = tmp_path / "failed.rrd"
    with pytest.raises(RuntimeError, match="boom"):
        with ev.recording_stream("save", path=path) as rec:
            ev.log_signals(rec, np.zeros((10, 1)), 10.0, ["a"])
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with ev.recording_stream("save", path=path) as rec:
        ev.log_signals(rec, np.zeros((10, 1)), 10.0, ["a"])
    assert [p.name for p in tmp_path.iterdir()] == ["failed.rrd"]


def test_off_mode_and_none_stream_are_no_ops(tmp_path):
    assert ev.open_stream("off") is None
    ev.log_signals(None, np.zeros((3, 1)), 1.0, ["a"])
    ev.log_steering(None, "s", x=None, u=None, u_tilde=None, K=None, channels=None)
    assert ev.close_stream(None, tmp_path / "x.rrd") is None
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kwargs, match", [
    (dict(mode="bogus"), "rerun mode"),
    (dict(mode="save"), "needs a path"),
    (dict(mode="save", path="out.txt"), r"\.rrd"),
    (dict(mode="connect", path="a.rrd"), "only used"),
])
def test_open_stream_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ev.open_stream(**kwargs)


def test_bad_input_raises_clear_errors(tmp_path):
    rec = ev.open_stream("save", path=tmp_path / "bad.rrd")
    try:
        data = np.ones((5, 2))
        data[3, 1] = np.nan
        with pytest.raises(ValueError, match="data contains non-finite"):
            ev.log_signals(rec, data, 10.0, ["a", "b"])
        with pytest.raises(ValueError, match="channels has 1 names, expected 2"):
            ev.log_signals(rec, np.ones((5, 2)), 10.0, ["a"])
        with pytest.raises(ValueError, match="duplicate"):
            ev.log_network(rec, "/network/x", np.eye(2), ["a", "a"])
        with pytest.raises(ValueError, match="A must have length 2 along axis 1"):
            ev.log_estimates(rec, [0.0, 1.0], np.ones((2, 2)), np.ones((2, 3, 3)), ["a", "b"], sfreq=1.0)
        with pytest.raises(ValueError, match="u_tilde"):
            ev.log_steering(rec, "s", x=np.ones((4, 2)), u=np.ones((3, 1)), u_tilde=np.ones((2, 1)),
                            K=np.ones((1, 2)), channels=["a", "b"])
        with pytest.raises(ValueError, match="sfreq"):
            ev.log_signals(rec, np.ones((5, 2)), 0.0, ["a", "b"])
        with pytest.raises(ValueError, match="t_start is empty"):
            ev.log_stability(rec, [], [], [], sfreq=1.0)
        with pytest.raises(ValueError, match="non-decreasing"):
            ev.log_stability(rec, [1.0, 0.0], [1.0, 1.0], [0.0, 0.0], sfreq=1.0)
    finally:
        ev.close_stream(rec, tmp_path / "bad.rrd")


def test_blueprint():
    bp = ev.default_blueprint(CH, ["a", "b c"])
    assert isinstance(bp, rrb.Blueprint)
    assert isinstance(ev.default_blueprint([f"c{i}" for i in range(40)]), rrb.Blueprint)
    with pytest.raises(ValueError, match="timeline"):
        ev.default_blueprint(CH, timeline="seconds")


def test_spawned_viewer_binds_localhost_only():
    cmd = ev._viewer_command(9876, "75%")
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_live_modes_stream_to_a_local_server():
    """connect/spawn against a local gRPC server bound to 127.0.0.1 (no GUI needed)."""
    port = _free_port()
    exe = ev._viewer_command(port, "1GiB")[0]
    server = subprocess.Popen([exe, "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 15
        while not ev._port_open(port):
            assert time.monotonic() < deadline and server.poll() is None, "gRPC server did not start"
            time.sleep(0.05)
        for mode, kw in (("connect", {"url": f"rerun+http://127.0.0.1:{port}/proxy"}), ("spawn", {"port": port})):
            rec = ev.open_stream(mode, **kw)
            ev.log_signals(rec, np.ones((50, 2)), 10.0, ["a", "b"])
            assert ev.close_stream(rec) is None
        assert server.poll() is None  # the existing server was reused, not replaced
    finally:
        server.terminate()
        server.wait(timeout=10)


def test_bulk_logging_is_fast(tmp_path):
    X = np.random.default_rng(0).standard_normal((50_000, 64))
    rec = ev.open_stream("save", path=tmp_path / "big.rrd")
    t = time.perf_counter()
    ev.log_signals(rec, X, 500.0, [f"c{i}" for i in range(64)])
    ev.close_stream(rec, tmp_path / "big.rrd")
    assert time.perf_counter() - t < 10.0
    rows = sum(c.num_rows for c in _chunks(tmp_path / "big.rrd") if c.entity_path == "/ecog/raw" and not c.is_static)
    assert rows == 50_000
    assert Path(tmp_path / "big.rrd").stat().st_size < 2 * X.nbytes


def test_a_long_recording_is_saved_in_bounded_memory(tmp_path):
    """Issue 22: the .rrd of a long run is written as it goes; the peak RSS (Rust buffers included, measured in
    a fresh process) grows by a small part of the file, where the buffered stream grew by ~2.4× the file."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_rerun", Path(__file__).parents[1] / "benchmarks" /
                                                  "bench_rerun.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    path = tmp_path / "long.rrd"
    got = bench.measure(path, 30, timeout=120)  # 30 × 8192 samples × 64 channels: a ~130 MB .rrd
    assert got["rrd_bytes"] > 100e6
    assert got["peak_growth"] < got["rrd_bytes"] / 4, got
    rows = sum(c.num_rows for c in RrdReader(str(path)).stream().to_chunks() if c.entity_path == "/ecog/raw"
               and not c.is_static)
    assert rows == got["samples"] == 30 * 8192
    path.unlink()


def test_a_write_that_fails_mid_stream_leaves_nothing_and_is_raised_at_close(tmp_path):
    """A full disk while the recording is written: logging goes on (never hangs), the temporary file is removed
    at once, close_stream raises one line naming the cause, and neither the .rrd nor the pipe is left."""
    import errno

    from ecogsteer.errors import OutputError

    class FillsUp:  # the temporary file's handle, on a disk with 64 kB left
        def __init__(self, fh):
            self.fh, self.n = fh, 0

        def write(self, data):
            self.n += len(data)
            if self.n > 64_000:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.fh.write(data)

        def close(self):
            self.fh.close()

    path = tmp_path / "full.rrd"
    rec = ev.open_stream("save", path=path)
    sink = rec._ecogsteer_file
    sink.file.file = FillsUp(sink.file.file)
    X = np.random.default_rng(1).standard_normal((20_000, 8))  # 1.3 MB of signals, logged after the disk filled
    ev.log_signals(rec, X, 100.0, [f"c{i}" for i in range(8)])
    ev.log_event(rec, "after the disk filled", t=1.0, sfreq=100.0)
    assert sink.error is not None and list(tmp_path.iterdir()) == []  # removed at once, not at close
    with pytest.raises(OutputError, match=r"cannot write .*full\.rrd: no space left on the device"):
        ev.close_stream(rec, path)
    assert list(tmp_path.iterdir()) == [] and not sink.fifo.parent.exists()


def test_a_forked_worker_holding_the_pipe_does_not_hold_up_close(tmp_path):
    """Workers forked while the stream is open (batch.process_pool) inherit the pipe's write end: close_stream
    must not wait for them to exit, and the file is complete."""
    import multiprocessing as mp

    path = tmp_path / "forked.rrd"
    rec = ev.open_stream("save", path=path)
    ev.log_signals(rec, np.ones((100, 2)), 10.0, ["a", "b"])
    worker = mp.get_context("fork").Process(target=time.sleep, args=(30,), daemon=True)
    worker.start()
    try:
        t = time.perf_counter()
        assert ev.close_stream(rec, path) == path
        assert time.perf_counter() - t < 5.0
        assert worker.is_alive()  # it still held the pipe while the file was closed
    finally:
        worker.kill()
        worker.join()
    rows = sum(c.num_rows for c in RrdReader(str(path)).stream().to_chunks() if c.entity_path == "/ecog/raw"
               and not c.is_static)
    assert rows == 100 and RrdReader(str(path)).store().schema().entity_paths()
