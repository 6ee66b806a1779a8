"""Rerun streams of recordings, fitted models and steering runs (rerun-sdk 0.41).

Everything here takes plain NumPy arrays and an explicit
:class:`rerun.RecordingStream` (no global recording).  Every logging function
accepts ``rec=None`` and then does nothing, so that ``--rerun off`` needs no
branches in the pipelines.

Time lines
----------
Recording data (raw signals, per-window estimates, stability, events) are
logged on two time lines:

- ``"sample"`` (sequence): the sample index in the recording, ``round(t · sfreq)``;
- ``"time"`` (duration): seconds from the start of the recording.

Steering runs live on their own sequence time line ``"step"`` (the model's
step ``k``), since a steering horizon is not a stretch of the recording.

Entity paths
------------
Recording data live under the recording's own root ``/<recording>`` (the
runner's choice; the functions take ``root=``, default ``""``), so that the
recordings of a cohort never share an entity:

==============================================  =========================================
``<root>/ecog/raw``                             raw signals in µV, one entity, all channels
``<root>/ecog/seizure/<ch>``                    the ictal span as a bracket on each raw panel
``<root>/ecog/heatmap``                         more than 8 channels: channels × time around
                                                the onset (``DepthImage``, µV), with
                                                ``labels``, ``colorbar``, ``onset`` children
``<root>/model/alpha``                          α(t), one series per channel: clean windows
                                                only (flagged ones are NaN, never drawn as data)
``<root>/model/alpha/flagged/<ch>/mode<k>``     flagged channel-windows: every mode of α
                                                (two for an ambiguous window), as crosses
``<root>/model/alpha/model/<pre|ictal>``        the selected models' α over their windows
``<root>/model/alpha_heatmap``                  more than 8 channels: α, channels × windows
``<root>/model/alpha_summary``                  more than 8 channels: median and 10th/90th
                                                percentiles of α over the clean channels
``<root>/model/quality/<flag>``                 channels with each quality flag, per window
``<root>/model/selection``                      text: how each model was made, its warnings
``<root>/model/skill/<predictor>``              held-out error ÷ the predictor's, per window; ``…/verdict`` text
``<root>/model/A``                              A(t) heatmap per window (``DepthImage``, diverging
                                                colour map), with ``labels`` and ``colorbar``
``<root>/model/A_plus_diag_alpha``              optional, A + diag(α) per window
``<root>/model/stability/reed_radius``          ρ(A + diag α), Reed-style one-step test
``<root>/model/stability/long_memory_unstable`` unstable zeros, exact long-memory test
                                                (NaN in windows with a two-valued α)
``<root>/model/stability/ambiguous``            those windows' verdicts, as crosses
``<origin>/seizure``                            onset → offset bracket on each time-series panel
``<root>/events``                               text log (seizure onset/offset, status)
``<root>/network/<pre|ictal>``                  network graphs (:func:`log_network`)
``/failures/<recording>``                       a recording of a cohort that could not be analysed:
                                                its stage and reason (static ``TextLog``, ERROR)
``/steering/<name>/x/achieved``                 trajectory of the original network
``/steering/<name>/x/target``                   trajectory of the target network
``/steering/<name>/x/desired``                  the desired state x_d (markers)
``/steering/<name>/u``, ``.../u_tilde``         applied input u, target-network input ũ
``/steering/<name>/K``                          feedback gain (``Tensor``, step 0)
``/steering/<name>/status``                     status and verified error (``TextLog`` at step T)
``/steering/<name>/verified_error``             verified relative final error (scalar at step T)
``/steering/<name>/amplification``              log10 of the original network's amplification a(k)
==============================================  =========================================

Units: signals and states in µV (the runner converts the recording's volts),
inputs in µV per step, times in seconds.

Opening a saved recording: ``rerun recording.rrd`` (native viewer), or the web
viewer bound to this machine only: ``rerun --serve-web --bind 127.0.0.1
--web-viewer-port 9090 --port 9877 recording.rrd`` and then
``http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9877%2Fproxy``.

Privacy: the live modes only ever talk to 127.0.0.1.  The viewer started by
``mode="spawn"`` is launched with ``--bind 127.0.0.1`` (``rr.spawn`` would
listen on 0.0.0.0).
"""

from __future__ import annotations

import os
import select
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .._validate import as_sfreq
from ..errors import OutputError
from ..estimation.coupling import SKILL_PREDICTORS
from . import as_array, as_names, group_warnings

__all__ = [
    "SAMPLE",
    "TIME",
    "STEP",
    "MODES",
    "open_stream",
    "preflight",
    "close_stream",
    "recording_stream",
    "default_blueprint",
    "send_blueprint",
    "log_signals",
    "log_estimates",
    "log_stability",
    "log_steering",
    "log_network",
    "log_event",
    "log_failure",
    "log_model_windows",
]

SAMPLE = "sample"
TIME = "time"
STEP = "step"
MODES = ("save", "spawn", "connect", "off")

DEFAULT_PORT = 9876
_LOCALHOST = "127.0.0.1"
_BLOCK_VALUES = 1 << 21  # values per send_columns call for long signals
_DIVERGING_MAP = "Spectral"  # Rerun's diverging colour map with a light centre (CyanToYellow is dark at 0)
# Okabe & Ito (2008) colour-blind-safe palette, as RGB.
_OKABE_ITO = np.array(
    [[0, 114, 178], [230, 159, 0], [0, 158, 115], [204, 121, 167],
     [86, 180, 233], [213, 94, 0], [240, 228, 66], [0, 0, 0]], dtype=np.uint8)


# --------------------------------------------------------------------------- streams
#: Longest wait for a live viewer to take the data at :func:`close_stream` (s).
LIVE_FLUSH_TIMEOUT = 60.0


#: Longest wait for the file writer to take the end of a saved recording at :func:`close_stream` (s).
SAVE_CLOSE_TIMEOUT = 60.0


class _RrdFile:
    """Where a ``save`` stream goes: Rerun's own file sink, through a FIFO, into a staging file.

    Rerun's file sink writes one well-formed ``.rrd`` (stream header, chunks,
    and at the end the footer with the manifest), but when a write fails (a
    full disk, a file-size limit) it hangs the process for good.  So the sink
    writes into a FIFO (in a private temporary folder), and a thread of ours
    copies the bytes as they come into :class:`~ecogsteer.atomic.AtomicFile`
    (a hidden temporary file beside ``path``).  A failed write removes the
    temporary file at once and is kept in :attr:`error`; the thread goes on
    reading, and throwing away, so that Rerun never blocks.  :meth:`close`
    then raises the error, or renames the file into place.
    """

    def __init__(self, path: Path):
        from ..atomic import AtomicFile

        self.path = Path(path)
        self.error: OutputError | None = None
        self.written = 0
        self._disconnected = False
        self.file = AtomicFile(self.path)
        try:
            self._dir = Path(tempfile.mkdtemp(prefix="ecogsteer-rrd-"))
            self.fifo = self._dir / "recording.fifo"
            os.mkfifo(self.fifo, 0o600)
        except OSError as exc:
            self.file.discard()
            raise OutputError(f"cannot write {self.path}: no pipe for the Rerun file writer "
                              f"({exc.strerror or exc})") from None
        self._thread = threading.Thread(target=self._copy, name="ecogsteer-rrd-writer", daemon=True)
        self._thread.start()

    def _copy(self) -> None:
        fd = os.open(self.fifo, os.O_RDONLY)  # returns once Rerun's sink (or _unblock) opens the other end
        try:
            while True:
                try:
                    # the end is EOF, or (a forked worker still holding the other end) an empty pipe once
                    # close() has said that Rerun's sink is disconnected (it closes its end before returning)
                    if not select.select([fd], [], [], 0.0 if self._disconnected else 0.2)[0]:
                        if self._disconnected:
                            return
                        continue
                    data = os.read(fd, 1 << 20)
                except OSError as exc:
                    self.error = self.error or OutputError(f"cannot write {self.path}: {exc.strerror or exc}")
                    return
                if not data:
                    return
                if self.error is None:
                    try:
                        self.file.write(data)
                        self.written += len(data)
                    except OutputError as exc:  # the temporary file is removed already
                        self.error = exc
        finally:
            os.close(fd)

    def _unblock(self) -> None:
        """Let :meth:`_copy` return when Rerun never opened the FIFO (open it for writing, close it)."""
        deadline = time.monotonic() + 2.0
        while self._thread.is_alive() and time.monotonic() < deadline:
            try:  # fails (ENXIO) until the thread has begun to open its end
                os.close(os.open(self.fifo, os.O_WRONLY | os.O_NONBLOCK))
                return
            except OSError:
                time.sleep(0.01)

    def close(self, *, discard: bool = False) -> Path | None:
        """After Rerun's sink is disconnected: take the last bytes, then publish or discard the file."""
        self._disconnected = True
        self._thread.join(SAVE_CLOSE_TIMEOUT)
        if self._thread.is_alive():
            self._unblock()
            self._thread.join(1.0)
        alive = self._thread.is_alive()
        shutil.rmtree(self._dir, ignore_errors=True)
        if discard or self.error is not None or alive:
            self.file.discard()
            if discard:
                return None
            if self.error is not None:
                raise self.error
            raise OutputError(f"cannot write {self.path}: the Rerun file writer did not finish within "
                              f"{SAVE_CLOSE_TIMEOUT:g} s")
        return self.file.commit()


class _SavedRecording(rr.RecordingStream):
    """A ``save`` stream: every call is flushed through to the file as it goes.

    Rerun's batcher and sinks queue without limit when the caller logs faster
    than they encode and write, so that a burst of ``send_columns`` calls
    costs its size in memory; a blocking flush after each call (about 0.1 ms
    for a small one) bounds what is in flight to one call's data.
    """

    _ecogsteer_file: _RrdFile

    def log(self, *args, **kwargs) -> None:
        super().log(*args, **kwargs)
        self.flush()

    def send_columns(self, *args, **kwargs) -> None:
        super().send_columns(*args, **kwargs)
        self.flush()


_SCHEMES = {"rerun": 443, "rerun+http": 80, "rerun+https": 443}


def _url_endpoint(url) -> tuple[str, int]:
    """``(host, port)`` of a Rerun gRPC URL, or :class:`OutputError` naming what is malformed."""
    from ..safety import show

    if not isinstance(url, str) or not url.strip():
        raise OutputError(f"rerun connect needs a URL such as rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy, "
                          f"got {show(url)}")
    try:
        parts = urllib.parse.urlsplit(url)
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise OutputError(f"rerun connect: malformed URL {show(url)} ({exc})") from None
    if parts.scheme not in _SCHEMES:
        raise OutputError(f"rerun connect: malformed URL {show(url)}: the scheme must be one of "
                          f"{', '.join(s + '://' for s in _SCHEMES)}")
    if not host:
        raise OutputError(f"rerun connect: malformed URL {show(url)}: no host")
    return host, port if port is not None else _SCHEMES[parts.scheme]


def preflight(mode: str, *, url: str | None = None, port: int = DEFAULT_PORT, timeout: float = 3.0) -> None:
    """Fail fast, with one line, where a live mode cannot work.

    ``"connect"``: a malformed URL, or nothing accepting connections at its
    host and port within ``timeout`` seconds.  ``"spawn"``: no viewer on
    ``port`` and no display to start one on.  Other modes pass.

    Raises
    ------
    ecogsteer.errors.OutputError
    """
    if mode == "connect":
        host, p = _url_endpoint(url)
        try:
            with socket.create_connection((host, p), timeout=timeout):
                pass
        except OSError as exc:
            reason = ("connection refused" if isinstance(exc, ConnectionRefusedError) else
                      f"no answer within {timeout:g} s" if isinstance(exc, TimeoutError) else
                      (exc.strerror or str(exc)))
            raise OutputError(f"rerun connect {url}: nothing listens at {host}:{p} ({reason}); start a viewer "
                              f"(rerun --port {p}) or use rerun save") from None
    elif mode == "spawn" and not _port_open(port):
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise OutputError("rerun spawn needs a display to start the viewer on (DISPLAY and WAYLAND_DISPLAY "
                              "are not set); use rerun save and open the .rrd file elsewhere, or rerun connect URL")


def _port_open(port: int, host: str = _LOCALHOST) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def _viewer_command(port: int, memory_limit: str) -> list[str]:
    """Command line of a local viewer that only listens on 127.0.0.1."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
    except ImportError:  # pragma: no cover - rerun-sdk ships rerun_cli
        exe = None
    if exe is None or not exe.exists():
        found = shutil.which("rerun")
        if found is None:
            raise OutputError("cannot spawn a Rerun viewer: no 'rerun' executable found")
        exe = Path(found)
    return [str(exe), "--port", str(int(port)), "--bind", _LOCALHOST,
            "--memory-limit", memory_limit, "--expect-data-soon"]


def _spawn_viewer(port: int, memory_limit: str = "75%", timeout: float = 15.0) -> None:
    if _port_open(port):
        return  # a viewer already listens there
    cmd = _viewer_command(port, memory_limit)
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, start_new_session=True,
                                env={**os.environ, "RERUN_APP_ONLY": "true"})
    except OSError as exc:
        raise OutputError(f"cannot start the Rerun viewer ({exc.strerror or exc})") from None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if _port_open(port):
            return
        if proc.poll() is not None:
            raise OutputError(f"the Rerun viewer exited at once (code {proc.returncode}); "
                              f"is a display available?  Command: {' '.join(cmd)}")
        time.sleep(0.1)
    raise OutputError(f"the Rerun viewer did not listen on {_LOCALHOST}:{port} within {timeout:.0f} s")


def open_stream(mode: str, *, path=None, url: str | None = None, recording_id: str | None = None,
                blueprint=None, port: int = DEFAULT_PORT) -> rr.RecordingStream | None:
    """Open an explicit Rerun recording stream (``--rerun save|spawn|connect URL|off``).

    Parameters
    ----------
    mode : {"save", "spawn", "connect", "off"}
        ``"save"`` writes an ``.rrd`` file at ``path`` as the data are logged,
        in bounded memory, and publishes it atomically: every call goes
        through to a hidden temporary file (a unique name) in the same folder,
        which :func:`close_stream` renames into place once Rerun has written
        the file's footer.  A write that fails (a full disk, a file-size
        limit) removes the temporary file at once; :func:`close_stream` then
        raises :class:`~ecogsteer.errors.OutputError` naming the cause, and no
        file is left (see :class:`_RrdFile`: Rerun's own file sink would hang
        the process for good).  ``"spawn"`` starts a local viewer bound to
        127.0.0.1 (unless one already listens on ``port``) and streams to it.
        ``"connect"`` streams to a running viewer or server at ``url``
        (default ``rerun+http://127.0.0.1:9876/proxy``).  ``"off"`` returns
        ``None``.
    path : path-like, optional
        The ``.rrd`` file (``mode="save"`` only, required there).
    url : str, optional
        gRPC URL for ``mode="connect"``.
    recording_id : str, optional
        Recording id; streams with the same id merge in the viewer.
    blueprint : rerun.blueprint.Blueprint, optional
        Default layout, e.g. :func:`default_blueprint`.
    port : int
        Viewer port for ``mode="spawn"``.

    Returns
    -------
    rerun.RecordingStream or None
        Close it with :func:`close_stream` (or use :func:`recording_stream`).
    """
    if mode not in MODES:
        raise ValueError(f"rerun mode must be one of {MODES}, got {mode!r}")
    if mode == "off":
        return None
    if mode == "save" and path is None:
        raise ValueError('rerun mode "save" needs a path for the .rrd file')
    if mode != "save" and path is not None:
        raise ValueError(f'path is only used with rerun mode "save", not {mode!r}')
    if mode != "connect" and url is not None:
        raise ValueError(f'url is only used with rerun mode "connect", not {mode!r}')
    if mode == "save":
        path = Path(path)
        if path.suffix != ".rrd":
            raise ValueError(f"a Rerun recording file must end in .rrd, got {path}")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        if not os.access(path.parent, os.W_OK):
            raise OutputError(f"cannot write {path}: the folder is not writable")
    else:
        if mode == "connect" and url is None:
            url = f"rerun+http://{_LOCALHOST}:{DEFAULT_PORT}/proxy"
        preflight(mode, url=url if mode == "connect" else None, port=port)
    if mode == "save":
        return _open_saved(path, recording_id, blueprint)
    rec = rr.RecordingStream("ecogsteer", recording_id=recording_id)
    try:
        if mode == "spawn":
            _spawn_viewer(port)
            rec.connect_grpc(f"rerun+http://{_LOCALHOST}:{int(port)}/proxy", default_blueprint=blueprint)
        else:
            rec.connect_grpc(url, default_blueprint=blueprint)
    except RuntimeError as exc:  # rerun's own refusals (endpoint)
        raise OutputError(f"rerun {mode}: {exc}") from None
    return rec


def _open_saved(path: Path, recording_id, blueprint) -> _SavedRecording:
    """A ``save`` stream written as it goes into a temporary file beside ``path`` (see :class:`_RrdFile`)."""
    sink = _RrdFile(path)
    rec = _SavedRecording("ecogsteer", recording_id=recording_id)
    rec._ecogsteer_file = sink
    try:
        rec.save(str(sink.fifo), default_blueprint=blueprint)
        rec.flush()
    except BaseException as exc:
        sink._unblock()
        sink.close(discard=True)
        if isinstance(exc, RuntimeError):  # rerun's own refusals (the file)
            raise OutputError(f"rerun save: {exc}") from None
        raise
    return rec


def _stream_failure(exc, path) -> str:
    """One line naming why a stream could not be flushed."""
    if path is not None:
        return f"writing {path} failed: {exc}"
    return f"streaming to the Rerun viewer failed: {exc}"


def close_stream(rec: rr.RecordingStream | None, path=None, *, discard: bool = False) -> Path | None:
    """Flush and disconnect ``rec``; for a saved stream, move the file into place.

    Parameters
    ----------
    rec : rerun.RecordingStream or None
        The stream from :func:`open_stream` (``None`` does nothing).
    path : path-like, optional
        The ``path`` given to :func:`open_stream` in ``"save"`` mode.
    discard : bool
        Delete the temporary file instead of publishing it (after a failure).

    Returns
    -------
    Path or None
        The published ``.rrd`` file, if any.
    """
    if rec is None:
        return None
    sink = getattr(rec, "_ecogsteer_file", None)
    try:
        if sink is not None:
            rec.flush()
        else:
            rec.flush(timeout_sec=LIVE_FLUSH_TIMEOUT)
        rec.disconnect()  # a saved stream: Rerun writes the footer and closes the FIFO
    except Exception as exc:  # a viewer that went away, a gRPC timeout
        if sink is not None:
            sink._unblock()
            sink.close(discard=True)
        if discard:
            return None
        raise OutputError(_stream_failure(exc, path)) from None
    if sink is None:
        if path is not None and not discard:
            raise OutputError(f"no Rerun data were kept for {path}: the stream was not opened in save mode")
        return None
    if path is not None and Path(path).absolute() != sink.path.absolute():
        sink.close(discard=True)
        raise ValueError(f"close_stream: the stream was saved to {sink.path}, not {path}")
    # a full disk or a file-size limit while the run went on: OutputError naming the cause, no file left
    return sink.close(discard=discard or path is None)


@contextmanager
def recording_stream(mode: str, *, path=None, **kwargs):
    """Context manager around :func:`open_stream` / :func:`close_stream`.

    On an exception the stream is discarded, so no half-written recording
    is ever published.
    """
    rec = open_stream(mode, path=path, **kwargs)
    try:
        yield rec
    except BaseException:
        close_stream(rec, path if mode == "save" else None, discard=True)
        raise
    close_stream(rec, path if mode == "save" else None)


# --------------------------------------------------------------------------- blueprint
def _entity_part(name: str, what: str = "name") -> str:
    name = str(name)
    if not name:
        raise ValueError(f"{what} must not be empty")
    return rr.escape_entity_path_part(name)


def _root(name) -> str:
    """The entity root of a recording: ``""`` (none) or ``"/<name>"`` (escaped)."""
    return "" if name is None or name == "" else f"/{_entity_part(name, 'recording name')}"


def _seizure_span(onset, offset, t_range=None):
    """``(onset, offset)`` for the brackets; an open seizure ends at the end of the data (or onset + 60 s)."""
    if onset is None:
        return None
    end = offset if offset is not None else (t_range[1] if t_range else float(onset) + 60.0)
    return float(onset), float(max(end, onset))


def _raw_time_range(onset, t_range, raw_window) -> dict:
    """Raw panels: a fixed window around the onset (so the viewer opens on it), else around the cursor."""
    if onset is None:
        return {"time_ranges": rrb.VisibleTimeRange(
            TIME, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-raw_window / 2),
            end=rrb.TimeRangeBoundary.cursor_relative(seconds=raw_window / 2))}
    lo, hi = float(onset) - raw_window / 3, float(onset) + 2 * raw_window / 3
    if t_range is not None:
        lo, hi = max(lo, float(t_range[0])), min(hi, float(t_range[1]))
    return _fixed_axis(lo, hi)


def _fixed_axis(lo: float, hi: float) -> dict:
    """``time_ranges`` and ``axis_x`` of a time-series view that shows exactly ``[lo, hi]`` s of the time line,
    whatever the cursor (the data query and the x axis are set apart in 0.41)."""
    start, end = rrb.TimeRangeBoundary.absolute(seconds=float(lo)), rrb.TimeRangeBoundary.absolute(seconds=float(hi))
    return {"time_ranges": rrb.VisibleTimeRange(TIME, start=start, end=end),
            "axis_x": rrb.TimeAxis(link="Independent", view_range=rrb.components.TimeRange(start=start, end=end))}


def _whole_range(t_range) -> dict:
    """Per-window panels show the whole analysed span (so the seizure is in view whatever the cursor)."""
    if t_range is None:
        return {}
    pad = 0.01 * (float(t_range[1]) - float(t_range[0]))
    return _fixed_axis(float(t_range[0]) - pad, float(t_range[1]) + pad)


_NO_LEGEND = rrb.PlotLegend(visible=False)


def graph_radius(n: int) -> float:
    """Radius of the circle the nodes of an ``n``-node graph sit on (scene units; labels about 14 wide)."""
    return max(40.0, 16.0 * n / (2 * np.pi))


def _graph_bounds(n: int):
    r = 1.45 * graph_radius(n)
    return rrb.VisualBounds2D(x_range=[-r, r], y_range=[-r, r])


def _recording_tab(layout: dict, raw_window: float, max_raw_panels: int, single: bool):
    root = _root(layout.get("name"))
    names = as_names(layout.get("channels") or [])
    soz = set(layout.get("soz") or ())
    onset, t_range = layout.get("onset"), layout.get("t_range")
    window = _raw_time_range(onset, t_range, raw_window)
    whole = _whole_range(t_range)
    tag = "" if single else f"{layout['name']}: "
    if len(names) <= max_raw_panels:
        raw = rrb.Vertical(*[
            rrb.TimeSeriesView(
                origin=f"{root}/ecog", name=f"{tag}raw {c} (µV); orange: seizure onset → offset", **window,
                plot_legend=_NO_LEGEND,
                contents=[f"+ {root}/ecog/raw", f"+ {root}/ecog/seizure/{_entity_part(c)}"],
                overrides={f"{root}/ecog/raw": rr.SeriesLines.from_fields(
                    visible_series=[j == i for j in range(len(names))])},
            )
            for i, c in enumerate(names)
        ], name="raw signals")
        alpha = rrb.TimeSeriesView(origin=f"{root}/model/alpha", **whole,
                                   plot_legend=rrb.PlotLegend(corner="LeftTop"),
                                   name=f"{tag}α(t) per channel (crosses: flagged windows; bracket: seizure; "
                                        "thick flat lines: the models)")
    else:
        shown = [i for i, c in enumerate(names) if c in soz][:max_raw_panels] or list(range(max_raw_panels))
        raw = rrb.Horizontal(
            rrb.Spatial2DView(origin=f"{root}/ecog", contents=[f"+ {root}/ecog/heatmap/**"],
                              name=f"{tag}raw signals around the onset, all {len(names)} channels (µV)"),
            rrb.TimeSeriesView(
                origin=f"{root}/ecog", name=("onset-zone channels" if soz else f"first {len(shown)} channels")
                + " (µV)", **window, contents=[f"+ {root}/ecog/raw", f"+ {root}/ecog/seizure/all"],
                plot_legend=_NO_LEGEND,
                overrides={f"{root}/ecog/raw": rr.SeriesLines.from_fields(
                    visible_series=[j in shown for j in range(len(names))])}),
            column_shares=[3, 2], name="raw signals")
        alpha = rrb.Horizontal(
            rrb.Spatial2DView(origin=f"{root}/model", contents=[f"+ {root}/model/alpha_heatmap/**"],
                              name=f"{tag}α per channel and window (grey: flagged)"),
            rrb.TimeSeriesView(origin=f"{root}/model/alpha_summary", **whole, plot_legend=_NO_LEGEND,
                               name="α over channels: median (green), 10th and 90th percentiles (blue)"),
            column_shares=[3, 2])
    rows = [raw, alpha]
    if layout.get("control"):  # the [control] stage: per-electrode bars, the channels × time map, the energies
        rows.append(rrb.Horizontal(
            rrb.BarChartView(origin=f"{root}/control/average_controllability",
                             name=f"{tag}log10 average controllability per electrode (channel order)"),
            rrb.Spatial2DView(origin=f"{root}/control", contents=[f"+ {root}/control/map/**"],
                              name="log10 average controllability per channel and window"),
            rrb.TimeSeriesView(origin=f"{root}/control/energy", **whole, plot_legend=_NO_LEGEND,
                               name="log10 energy into the ictal model (blue) and back (orange)"),
            column_shares=[2, 3, 2], name="network control"))
    return rrb.Vertical(
        *rows,
        rrb.Horizontal(
            rrb.Spatial2DView(origin=f"{root}/model", contents=[f"+ {root}/model/A/**"],
                              name="A(t): row = target, column = source (colour bar: values)"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin=f"{root}/model/stability", **whole, plot_legend=_NO_LEGEND,
                                   name="stability: Reed ρ(A + diag α) (blue), long-memory unstable zeros (red)"),
                rrb.TimeSeriesView(origin=f"{root}/model/quality", **whole, plot_legend=_NO_LEGEND,
                                   name="quality flags: channels flagged per window"),
                rrb.TimeSeriesView(origin=f"{root}/model/skill", **whole, plot_legend=_NO_LEGEND,
                                   name="held-out error ÷ predictor's (< 1: the model wins): persistence, linear "
                                        "extrapolation, uncoupled, ridge VAR(1)")),
            rrb.Vertical(*[rrb.GraphView(origin=f"{root}/network/{k}", name=f"{label} network (supported couplings)",
                                         visual_bounds=_graph_bounds(len(names)))
                           for k, label in (("pre", "pre-ictal"), ("ictal", "ictal"))]),
            column_shares=[3, 2, 3],
        ),
        row_shares=[3, 2, 3, 4] if layout.get("control") else [3, 2, 4],
        name="Recording & model" if single else f"{layout['name']}: recording & model",
    )


def _steering_tab(entry, graphs=()):
    """One steering tab; ``entry`` is a name, or ``{"name", "seconds"}`` (the horizon on the time line)."""
    name, seconds = (entry, None) if isinstance(entry, str) else (entry["name"], entry.get("seconds"))
    p = f"/steering/{_entity_part(name, 'steering name')}"
    axis = _fixed_axis(0.0, float(seconds)) if seconds else {}
    unit = " (µV)" if seconds else ""
    rows = [rrb.TimeSeriesView(origin=f"{p}/x", name=f"{name}: x{unit}: thick = achieved, thin light = target "
                                                     "network, diamonds = x_d", **axis),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin=f"{p}/u", name=f"u, applied to the original network{unit}", **axis),
                rrb.TimeSeriesView(origin=f"{p}/u_tilde", name="ũ, input of the target network", **axis),
            )]
    shares = [3, 2]
    bottom = [rrb.TensorView(origin=f"{p}/K", name="feedback gain K"),
              rrb.TimeSeriesView(origin=f"{p}/amplification", name="log10 amplification of the original network",
                                 **axis),
              rrb.TextLogView(origin=f"{p}/status", name="status and verified error")]
    if name in (graphs or ()):
        bottom.append(rrb.GraphView(origin=f"/network/{_entity_part(name)}", name="network graph",
                                    visual_bounds=_graph_bounds(graphs[name]) if isinstance(graphs, dict)
                                    else None))
    rows.append(rrb.Horizontal(*bottom) if len(bottom) > 1 else bottom[0])
    shares.append(2)
    return rrb.Vertical(*rows, row_shares=shares, name=f"steering: {name}")


def _steering_name(entry) -> str:
    return entry if isinstance(entry, str) else entry["name"]


def _tab_index(tabs, name):
    """Index of the tab called ``name`` (rerun matches containers by index only)."""
    if name is None:
        return None
    names = [str(getattr(t, "name", "")) for t in tabs]
    if name not in names:
        raise ValueError(f"no tab named {name!r}; the tabs are {names}")
    return names.index(name)


def default_blueprint(channels=(), steering_names=(), *, raw_window: float = 15.0,
                      max_raw_panels: int = 8, timeline: str | None = None, onset=None, offset=None,
                      soz=(), t_range=None, recordings=None, graphs=(), active_tab: str | None = None) -> rrb.Blueprint:
    """Viewer layout for an ecogsteer recording (or a cohort of them).

    Per recording, a "recording & model" tab: the raw signals in a fixed
    window around the seizure onset (one panel per channel up to
    ``max_raw_panels`` channels; above that a channels × time heatmap of all
    channels beside the onset-zone traces), α(t) (a heatmap and its
    percentiles above ``max_raw_panels`` channels), the A(t) heatmap with
    its colour bar and channel labels, the stability and quality indicators,
    and the network graph.  Every time-series panel carries a bracket from
    onset to offset.  Then one tab per steering problem of that recording:
    trajectories (achieved thick, target network thin and light, x_d as
    markers), u and ũ, and the gain K; and a text log beside the tabs.

    Parameters
    ----------
    channels : sequence of str
        Channel names of a single recording logged with ``root=""``.
    steering_names : sequence of str
        Names given to :func:`log_steering` (single recording or steering only).
    raw_window : float
        Width of the raw window in seconds (a third before the onset).
    max_raw_panels : int
        Up to this many channels, each raw channel gets its own panel.
    timeline : {"time", "sample", "step"}, optional
        Time line selected when the viewer opens: default ``"time"`` (steering
        runs are on it too, when logged with ``dt``).
    onset, offset, soz, t_range :
        Seizure marks (s), onset-zone channels and the analysed span (s) of
        the single recording.
    recordings : list of dict, optional
        A cohort: one dict per recording with ``name`` (its root
        ``/<name>``), ``channels``, and optionally ``onset``, ``offset``,
        ``soz``, ``t_range`` and ``steering`` (its problems' names).
        Replaces ``channels``/``steering_names``/``onset``/….
    graphs : sequence of str
        Steering problems with a graph at ``/network/<name>`` (topologies).
    active_tab : str, optional
        Name of the tab shown first (default the first), e.g. ``"steering: pre_to_ictal"``.
    """
    if timeline is None:
        timeline = TIME
    if timeline not in (TIME, SAMPLE, STEP):
        raise ValueError(f"timeline must be one of {(TIME, SAMPLE, STEP)}, got {timeline!r}")
    if raw_window <= 0:
        raise ValueError(f"raw_window must be positive, got {raw_window}")
    if recordings is None:
        names = as_names(channels)
        recordings = [{"name": None, "channels": names, "onset": onset, "offset": offset, "soz": soz,
                       "t_range": t_range, "steering": list(steering_names)}] if names else []
        extra = [] if names else list(steering_names)
    else:
        extra = list(steering_names)
    tabs = []
    single = len(recordings) == 1
    for lay in recordings:
        if lay.get("channels"):
            tabs.append(_recording_tab(lay, raw_window, max_raw_panels, single))
        tabs += [_steering_tab(s, graphs) for s in lay.get("steering") or ()]
    tabs += [_steering_tab(s, graphs) for s in extra]
    first = next((r for r in recordings if r.get("onset") is not None), None)
    span = _seizure_span(first["onset"], first.get("offset"), first.get("t_range")) if first else None
    panel = dict(timeline=timeline, play_state="paused")
    if span is not None and timeline == TIME and span[1] > span[0]:
        panel["time_selection"] = rrb.components.AbsoluteTimeRange(int(span[0] * 1e9), int(span[1] * 1e9))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Tabs(*tabs, active_tab=_tab_index(tabs, active_tab)) if tabs
                       else rrb.TextLogView(origin="/", name="log"),
                       rrb.TextLogView(origin="/", name="log"), column_shares=[5, 1]),
        rrb.TimePanel(**panel),
        collapse_panels=False,
    )


def send_blueprint(rec, blueprint: rrb.Blueprint) -> None:
    """Make ``blueprint`` the active and default layout of an open stream (no-op for ``None``).

    For a layout that depends on results, e.g. the steering tabs of a cohort,
    whose problems are named only once the models are selected; a saved
    ``.rrd`` keeps both layouts and the viewer opens on this one.
    """
    if rec is None:
        return
    rec.send_blueprint(blueprint, make_active=True, make_default=True)


# --------------------------------------------------------------------------- helpers
def _colors(n: int) -> np.ndarray:
    return _OKABE_ITO[np.arange(n) % len(_OKABE_ITO)]


def _recording_index(t: np.ndarray, sfreq: float) -> list:
    return [rr.TimeColumn(SAMPLE, sequence=np.rint(t * sfreq).astype(np.int64)),
            rr.TimeColumn(TIME, duration=t)]


def _check_sfreq(sfreq) -> float:
    return as_sfreq(sfreq)


def _send_series(rec, entity: str, index: list, values: np.ndarray) -> None:
    """Send a (rows, n) block of scalars in one ``send_columns`` call."""
    rows, n = values.shape
    rec.send_columns(entity, indexes=index,
                     columns=rr.Scalars.columns(scalars=values).partition(np.full(rows, n)),
                     strict=True)


def _series(rec, entity: str, index: list, values: np.ndarray, names, *, colors=None, width=None) -> None:
    fields = {"names": list(names)}
    if colors is not None:
        fields["colors"] = colors
    if width is not None:
        fields["widths"] = np.full(len(names), float(width))
    rec.log(entity, rr.SeriesLines(**fields), static=True, strict=True)
    _send_series(rec, entity, index, values)


def _times(t_start, name: str = "t_start") -> np.ndarray:
    t = as_array(t_start, name, ndim=1)
    if t.size == 0:
        raise ValueError(f"{name} is empty: there are no windows to log")
    if np.any(np.diff(t) < 0):
        raise ValueError(f"{name} must be non-decreasing")
    return t


def _log_heatmaps(rec, entity: str, index: list, M: np.ndarray, colormap: str) -> float:
    """A stack of square matrices ``M`` (W, n, n) as colour-mapped depth images; returns the colour limit.

    The colour range is ±(99th percentile of the off-diagonal |M[w, i, j]|)
    (±max|M| for 1 × 1 matrices or an all-zero off-diagonal): the diagonal of
    a coupling matrix is often much larger and would otherwise wash the
    couplings out.  Values beyond it take the end colours; the data are unchanged.
    """
    W, rows, cols = M.shape
    off = ~np.eye(rows, cols, dtype=bool)
    vals = np.abs(M[:, off]) if off.any() else np.abs(M).ravel()
    vmax = float(np.percentile(vals, 99)) if vals.size else 0.0
    vmax = vmax if vmax > 0 else (float(np.max(np.abs(M))) if M.size else 0.0)
    vmax = vmax if vmax > 0 else 1.0
    fmt = rr.components.ImageFormat(width=cols, height=rows, channel_datatype="F32")
    rec.log(entity, rr.DepthImage.from_fields(format=fmt, colormap=colormap, depth_range=(-vmax, vmax)),
            static=True, strict=True)
    buf = np.ascontiguousarray(M, dtype=np.float32).reshape(W, -1).view(np.uint8)
    rec.send_columns(entity, indexes=index, columns=rr.DepthImage.columns(buffer=buf), strict=True)
    return vmax


_SEIZURE_RGBA = [213, 94, 0, 200]


def _bracket(rec, entity: str, onset, offset, lo, hi, sfreq, label: str = "seizure: onset → offset") -> None:
    """Vertical strokes at onset and offset joined at ``hi``, logged at ``entity``."""
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"bracket limits must be finite, got {lo}, {hi}")
    if hi <= lo:
        hi = lo + 1.0
    on = float(onset)
    if offset is None:
        t, v = np.array([on, on]), np.array([lo, hi])
    else:
        off = float(offset)
        t, v = np.array([on, on, off, off]), np.array([lo, hi, hi, lo])
    rec.log(entity, rr.SeriesLines(names=[label], colors=[_SEIZURE_RGBA], widths=[2.5], aggregation_policy="off"),
            static=True, strict=True)
    _send_series(rec, entity, _recording_index(t, _check_sfreq(sfreq)), v[:, None])


def log_seizure_bracket(rec, origin: str, onset, offset, lo: float, hi: float, *, sfreq: float) -> None:
    """Mark the ictal span on a time-series panel: vertical lines at onset and offset, joined at ``hi``.

    Logged to ``<origin>/seizure`` (so every panel whose origin is ``origin``
    shows it), on the recording time lines, with aggregation off so that the
    two vertical strokes stay vertical.  ``offset=None`` draws the onset only.
    """
    if rec is None or onset is None:
        return
    _bracket(rec, f"{origin}/seizure", onset, offset, lo, hi, sfreq)


def _aspect_scale(h: int, w: int, lo: float = 1.0, hi: float = 2.2) -> list:
    """Scale ``[sx, sy, 1]`` that shows an ``h × w`` pixel image with a width/height ratio within [lo, hi]."""
    r = w / max(h, 1)
    if r > hi:
        return [1.0, r / hi, 1.0]
    if r < lo:
        return [lo / r, 1.0, 1.0]
    return [1.0, 1.0, 1.0]


def _log_image_decor(rec, entity: str, rows, cols, *, vmin: float, vmax: float, colormap: str,
                     unit: str = "", vlines=(), width: int | None = None, x_ticks=None, max_rows: int = 12) -> None:
    """Channel labels, a colour bar (with its values) and vertical marks for an image at ``entity``.

    The image is ``len(rows)`` pixels high and ``width`` (default
    ``len(cols)``) wide, pixel (x, y) at column x, row y; it is shown with a
    width/height ratio between 1 and 2.2 (a static ``Transform3D`` scale on
    ``entity``, inherited by the decorations).  Labels go to ``<entity>/labels``
    (at most ``max_rows`` row labels on the left, the column labels below),
    the colour bar to ``<entity>/colorbar`` (a 1 × 64 ``DepthImage`` right of the
    image, same colour map and range, with its end and middle values) and
    ``vlines`` (x positions, e.g. the seizure onset) to ``<entity>/marks``.
    """
    h = len(rows)
    w = int(width if width is not None else len(cols))
    sx, sy, _ = _aspect_scale(h, w)
    rec.log(entity, rr.Transform3D(scale=[sx, sy, 1.0]), static=True, strict=True)
    pos, text = [], []
    step = max(1, int(np.ceil(h / max_rows)))
    dx = max(0.6, 0.03 * w)
    for i in range(0, h, step):
        pos.append([-dx, i + 0.5]); text.append(str(rows[i]))
    if cols is not None and len(cols):
        cstep = max(1, int(np.ceil(len(cols) / 6)))
        xs = x_ticks if x_ticks is not None else np.arange(len(cols)) + 0.5
        for j in range(0, len(cols), cstep):
            pos.append([float(xs[j]), h + max(0.8, 0.04 * h)]); text.append(str(cols[j]))
    bar_x = w + max(1.0, 0.04 * w)
    bw = max(1.0, 0.05 * w)
    for val, y in ((vmax, 0.03 * h), (0.5 * (vmin + vmax), h / 2), (vmin, 0.97 * h)):
        pos.append([bar_x + bw + max(1.0, 0.07 * w), y]); text.append(f"{val:+.3g}{(' ' + unit) if unit else ''}")
    rec.log(f"{entity}/labels", rr.Points2D(pos, labels=text, radii=-0.5, colors=[[30, 30, 30]] * len(pos),
                                            show_labels=True), static=True, strict=True)
    bar = np.linspace(vmax, vmin, 64, dtype=np.float32)[:, None]
    rec.log(f"{entity}/colorbar", rr.DepthImage(bar, colormap=colormap, depth_range=(float(vmin), float(vmax))),
            rr.Transform3D(translation=[bar_x, 0.0, 0.0], scale=[bw, h / 64.0, 1.0]), static=True, strict=True)
    if len(vlines):
        rec.log(f"{entity}/marks", rr.LineStrips2D([[[float(x), -0.5], [float(x), h + 0.5]] for x in vlines],
                                                   colors=[_SEIZURE_RGBA] * len(vlines), radii=-1.5),
                static=True, strict=True)


def log_raw_heatmap(rec, data, sfreq, channels, *, t0: float = 0.0, onset=None, offset=None, soz=(),
                    root: str = "", max_columns: int = 1500) -> None:
    """Raw signals (µV) of many channels as one static channels × time heatmap at ``<root>/ecog/heatmap``.

    For recordings with more channels than overlaid traces can show: rows are
    channels (onset-zone channels marked "(SOZ)"), columns time, binned to at
    most ``max_columns`` columns by taking, in each bin, the sample of largest
    magnitude (so spikes survive); a diverging colour map symmetric about 0 at
    the 99th percentile of |x|, with a colour bar, channel labels, times along
    the bottom and onset/offset as vertical lines.
    """
    if rec is None:
        return
    X = as_array(data, "data", ndim=2)
    K, n = X.shape
    names = as_names(channels, n)
    sfreq = _check_sfreq(sfreq)
    b = max(1, int(np.ceil(K / max_columns)))
    m = K // b
    blocks = X[: m * b].reshape(m, b, n)
    idx = np.abs(blocks).argmax(axis=1)
    img = np.take_along_axis(blocks, idx[:, None, :], axis=1)[:, 0, :].T.astype(np.float32)  # (n, m)
    vmax = float(np.percentile(np.abs(X), 99)) or 1.0
    ent = f"{root}/ecog/heatmap"
    rec.log(ent, rr.DepthImage(img, colormap=_DIVERGING_MAP, depth_range=(-vmax, vmax)), static=True, strict=True)
    times = t0 + (np.arange(m) * b + b / 2) / sfreq
    soz = set(soz or ())
    ticks = np.linspace(0, m - 1, min(m, 7)).astype(int)
    marks = [(w - t0) * sfreq / b for w in (onset, offset) if w is not None and t0 <= w <= t0 + K / sfreq]
    _log_image_decor(rec, ent, [f"{c} (SOZ)" if c in soz else c for c in names], [f"{times[j]:.1f} s" for j in ticks],
                     vmin=-vmax, vmax=vmax, colormap=_DIVERGING_MAP, unit="µV", vlines=marks, width=m,
                     x_ticks=ticks + 0.5)


# --------------------------------------------------------------------------- logging
def log_signals(rec, data, sfreq, channels, *, t0: float = 0.0, entity: str | None = None, root: str = "",
                onset=None, offset=None, window: tuple | None = None, bracket_channels=None) -> None:
    """Log raw signals ``data`` (K, n), in µV, as one entity holding all channels.

    Sent in bulk with ``send_columns`` (in blocks of about 2·10⁶ values) on
    the ``sample`` and ``time`` time lines; sample ``k`` is at ``t0 + k/sfreq``.
    The entity is ``<root>/ecog/raw`` unless given.  With ``onset``, each
    channel's panel gets a seizure bracket ``<root>/ecog/seizure/<ch>`` spanning
    that channel's range within ``window`` (s; default the whole data); with
    ``bracket_channels`` (indices), one bracket ``<root>/ecog/seizure/all`` spans
    those channels together.
    """
    if rec is None:
        return
    entity = entity or f"{root}/ecog/raw"
    X = as_array(data, "data", ndim=2)
    names = as_names(channels, X.shape[1])
    sfreq = _check_sfreq(sfreq)
    if not np.isfinite(t0):
        raise ValueError(f"t0 must be finite, got {t0}")
    rec.log(entity, rr.SeriesLines(names=names, colors=_colors(len(names))), static=True, strict=True)
    block = max(1, _BLOCK_VALUES // max(1, X.shape[1]))
    k0 = int(np.rint(t0 * sfreq))
    for s in range(0, X.shape[0], block):
        k = np.arange(s, min(s + block, X.shape[0]))
        _send_series(rec, entity, [rr.TimeColumn(SAMPLE, sequence=k0 + k),
                                   rr.TimeColumn(TIME, duration=t0 + k / sfreq)], X[k])
    if onset is not None and X.shape[0]:
        t = t0 + np.arange(X.shape[0]) / sfreq
        sel = (t >= window[0]) & (t <= window[1]) if window is not None else np.ones(t.size, bool)
        Y = X[sel] if sel.any() else X
        if bracket_channels is not None:
            cols = list(bracket_channels)
            _bracket(rec, f"{root}/ecog/seizure/all", onset, offset, Y[:, cols].min(), Y[:, cols].max(), sfreq)
        else:
            for i, c in enumerate(names):
                _bracket(rec, f"{root}/ecog/seizure/{_entity_part(c)}", onset, offset, Y[:, i].min(),
                         Y[:, i].max(), sfreq)


def log_event(rec, text: str, *, t: float, sfreq: float, level: str = "INFO", entity: str | None = None,
              root: str = "") -> None:
    """Log one text message at time ``t`` (seconds) on the recording time lines (``<root>/events``)."""
    if rec is None:
        return
    entity = entity or f"{root}/events"
    t = as_array([t], "t", ndim=1)
    rec.send_columns(entity, indexes=_recording_index(t, _check_sfreq(sfreq)),
                     columns=rr.TextLog.columns(text=[str(text)], level=[level]), strict=True)


def log_failure(rec, row: dict) -> None:
    """Log one row of a run's failures table (``recording``, ``file``, ``stage``, ``reason``, ``error``) as a
    static ERROR text at ``/failures/<recording>``, shown by the run's text log whatever the time."""
    if rec is None:
        return
    text = (f"{row['recording']} ({row['file']}) failed in the {row['stage']} stage, not analysed "
            f"[{row['error']}]: {row['reason']}")
    rec.log(f"/failures/{_entity_part(row['recording'], 'recording name')}", rr.TextLog(text, level="ERROR"),
            static=True, strict=True)


def log_estimates(rec, t_start, alpha, A, channels, *, sfreq, onset=None, offset=None,
                  log_effective: bool = False, quality=None, alpha_modes=None, soz_channels=(), root: str = "",
                  heatmap_channels: int = 8) -> None:
    """Log per-window model estimates, each at its window's start time.

    Parameters
    ----------
    rec : rerun.RecordingStream or None
    t_start : (W,) array
        Window starts in seconds (``estimates.npz`` ``t_start``).
    alpha : (W, n) array
        Fractional orders; ``/model/alpha``, one series per channel.
    A : (W, n, n) array
        Coupling matrices; ``/model/A``, a heatmap per window (row = target
        channel i, column = source j), diverging colour map symmetric about 0.
    channels : sequence of str
    sfreq : float
        Sampling rate, for the ``sample`` time line.
    onset, offset : float, optional
        Seizure onset/offset in seconds; logged as warnings on ``/events``.
    log_effective : bool
        Also log ``A + diag(α)`` (the lag-1 matrix, the only combination
        that is well determined at lag 1) to ``/model/A_plus_diag_alpha``.
    quality : (W, n) uint8 array, optional
        Quality bitmask (:data:`ecogsteer.estimation.window.QUALITY_FLAGS`).  Flagged
        channel-windows are left out of the α lines (NaN: a gap, never a value
        drawn as data) and shown as crosses at every mode of α under
        ``/model/alpha/flagged/<channel>/mode<k>``; per-flag counts go to
        ``/model/quality/<flag>``.
    alpha_modes : (W, n, M) array, optional
        Modes of α per channel-window (NaN-padded); default ``alpha`` itself.
    soz_channels : sequence of str
        Seizure-onset-zone channels: their series are named ``"<channel> (SOZ)"``.
    root : str
        Entity root of the recording (``"/<recording>"``; default none).
    heatmap_channels : int
        Above this many channels α is also logged as a static channels ×
        windows heatmap (``<root>/model/alpha_heatmap``, flagged cells NaN) and
        as its median and 10th/90th percentiles over the clean channels
        (``<root>/model/alpha_summary``), since overlaid lines are unreadable.

    The A(t) heatmap's colour range is ±(99th percentile of the off-diagonal
    |A[i, j]|) over all windows, so that the couplings, not the large
    diagonal, set the scale; the colour bar beside it gives the values.
    Every time-series origin gets a seizure bracket (:func:`log_seizure_bracket`).
    """
    if rec is None:
        return
    t = _times(t_start)
    W = t.size
    al = as_array(alpha, "alpha", ndim=2, shape=(W, None))
    n = al.shape[1]
    AA = as_array(A, "A", ndim=3, shape=(W, n, n))
    names = as_names(channels, n)
    soz = set(soz_channels or ())
    labels = [f"{c} (SOZ)" if c in soz else c for c in names]
    sfreq = _check_sfreq(sfreq)
    index = _recording_index(t, sfreq)
    q = np.zeros((W, n), np.uint8) if quality is None else np.asarray(quality, np.uint8)
    if q.shape != (W, n):
        raise ValueError(f"quality must have shape {(W, n)}, got {q.shape}")
    modes = al[:, :, None] if alpha_modes is None else np.asarray(alpha_modes, float)
    if modes.shape[:2] != (W, n):
        raise ValueError(f"alpha_modes must have shape ({W}, {n}, M), got {modes.shape}")
    flagged = q != 0
    clean = np.where(flagged, np.nan, al)
    _series(rec, f"{root}/model/alpha", index, clean, labels, colors=_colors(n))
    span_hi = float(np.nanmax(modes)) if np.isfinite(modes).any() else 1.0
    span_lo = float(np.nanmin(modes)) if np.isfinite(modes).any() else 0.0
    log_seizure_bracket(rec, f"{root}/model/alpha", onset, offset, span_lo, span_hi, sfreq=sfreq)
    if n > heatmap_channels:
        img = clean.T.astype(np.float32)  # (n, W); flagged: NaN (drawn as nothing)
        ok = np.isfinite(img)
        lo, hi = (float(img[ok].min()), float(img[ok].max())) if ok.any() else (0.0, 1.0)
        hi = hi if hi > lo else lo + 1.0
        ent = f"{root}/model/alpha_heatmap"
        rec.log(ent, rr.DepthImage(np.where(ok, img, np.float32(lo)), colormap="Viridis", depth_range=(lo, hi),
                                   draw_order=0.0), static=True, strict=True)
        grey = np.zeros(img.shape + (4,), np.uint8)
        grey[~ok] = [190, 190, 190, 255]  # flagged cells: opaque grey over the image, never a colour of α
        rec.log(f"{ent}/flagged", rr.Image(grey, color_model="RGBA", draw_order=1.0), static=True, strict=True)
        ticks = np.linspace(0, W - 1, min(W, 7)).astype(int)
        marks = [float(np.searchsorted(t, w)) for w in (onset, offset) if w is not None and t[0] <= w <= t[-1]]
        _log_image_decor(rec, ent, labels, [f"{t[j]:.4g} s" for j in ticks], vmin=lo, vmax=hi, colormap="Viridis",
                         vlines=marks, width=W, x_ticks=ticks + 0.5)
        pct = np.full((W, 3), np.nan)
        rows_ok = np.isfinite(clean).any(axis=1)
        if rows_ok.any():
            pct[rows_ok] = np.nanpercentile(clean[rows_ok], [10, 50, 90], axis=1).T
        _series(rec, f"{root}/model/alpha_summary", index, pct, ["10th percentile", "median", "90th percentile"],
                colors=_colors(3)[[0, 2, 0]], width=1.5)
        log_seizure_bracket(rec, f"{root}/model/alpha_summary", onset, offset, span_lo, span_hi, sfreq=sfreq)
    cols = _colors(n)
    for i in np.flatnonzero(flagged.any(axis=0)):
        w = np.flatnonzero(flagged[:, i])
        for k in range(modes.shape[2]):
            ok = w[np.isfinite(modes[w, i, k])]
            if ok.size == 0:
                continue
            ent = f"{root}/model/alpha/flagged/{_entity_part(names[i])}/mode{k}"
            rec.log(ent, rr.SeriesPoints(names=[f"{labels[i]} flagged" + (f" (mode {k + 1})" if k else "")],
                                         colors=cols[i:i + 1], markers=["cross"], marker_sizes=[4.0]),
                    static=True, strict=True)
            _send_series(rec, ent, _recording_index(t[ok], sfreq), modes[ok, i, k][:, None])
    if quality is not None:
        from ..estimation.window import QUALITY_FLAGS

        for k, flag in enumerate(QUALITY_FLAGS):
            count = (q >> k & 1).sum(axis=1).astype(float)
            if count.any():
                _series(rec, f"{root}/model/quality/{flag}", index, count[:, None], [f"channels flagged {flag}"],
                        colors=_colors(len(QUALITY_FLAGS))[k:k + 1])
    if quality is not None and q.any():
        log_seizure_bracket(rec, f"{root}/model/quality", onset, offset, 0.0, float(n), sfreq=sfreq)
    vmax = _log_heatmaps(rec, f"{root}/model/A", index, AA, _DIVERGING_MAP)
    _log_image_decor(rec, f"{root}/model/A", labels, labels, vmin=-vmax, vmax=vmax, colormap=_DIVERGING_MAP)
    if log_effective:
        idx = np.arange(n)
        E = AA.copy()
        E[:, idx, idx] += al
        _log_heatmaps(rec, f"{root}/model/A_plus_diag_alpha", index, E, _DIVERGING_MAP)
    for when, what in ((onset, "seizure onset"), (offset, "seizure offset")):
        if when is not None:
            log_event(rec, f"{what} at {float(when):.3f} s", t=when, sfreq=sfreq, level="WARN", root=root)


def log_stability(rec, t_start, reed_radius, long_memory_unstable=None, *, sfreq, ambiguous=None, root: str = "",
                  onset=None, offset=None) -> None:
    """Log both stability indicators per window under ``/model/stability``.

    ``reed_radius`` (W,) is the spectral radius of ``A + diag(α)`` — the
    Reed-style one-step approximation, stable-looking when < 1.
    ``long_memory_unstable`` (W,) is the number of zeros of
    ``det(diag(z(1 − z⁻¹)^α) − A)`` with ``|z| >= 1`` — the exact test of the
    long-memory model (0 means asymptotically stable); see
    :func:`ecogsteer.core.model.stability_long_memory`.
    ``ambiguous`` (W,) bool marks windows with a two-valued α: their verdicts
    are left out of the lines (NaN) and drawn as crosses under
    ``/model/stability/ambiguous``, since they rest on one of two branches.  Without ``long_memory_unstable``
    (not computed, e.g. for many channels) only ρ is logged.  With ``onset``
    the panel gets a seizure bracket.
    """
    if rec is None:
        return
    t = _times(t_start)
    rho = as_array(reed_radius, "reed_radius", ndim=1, shape=(t.size,))
    nun = (None if long_memory_unstable is None else
           as_array(long_memory_unstable, "long_memory_unstable", ndim=1, shape=(t.size,)))
    sfreq = _check_sfreq(sfreq)
    index = _recording_index(t, sfreq)
    amb = np.zeros(t.size, bool) if ambiguous is None else np.asarray(ambiguous, bool)
    if amb.shape != t.shape:
        raise ValueError(f"ambiguous must have shape {t.shape}, got {amb.shape}")
    base = f"{root}/model/stability"
    _series(rec, f"{base}/reed_radius", index, np.where(amb, np.nan, rho)[:, None],
            ["Reed one-step ρ(A + diag α) (approximation)"], colors=_colors(1))
    if nun is not None:
        _series(rec, f"{base}/long_memory_unstable", index, np.where(amb, np.nan, nun)[:, None],
                ["long-memory unstable zeros (exact test)"], colors=_colors(6)[5:6])
    if amb.any():
        cols = [rho[amb]] + ([nun[amb]] if nun is not None else [])
        rec.log(f"{base}/ambiguous", rr.SeriesPoints(
            names=["ρ, two-valued α", "unstable zeros, two-valued α"][:len(cols)],
            colors=_colors(6)[[0, 5]][:len(cols)], markers=["cross"] * len(cols),
            marker_sizes=[4.0] * len(cols)), static=True, strict=True)
        _send_series(rec, f"{base}/ambiguous", _recording_index(t[amb], sfreq), np.column_stack(cols))
    top = max(float(rho.max()), float(nun.max()) if nun is not None else 0.0, 1.0)
    log_seizure_bracket(rec, base, onset, offset, 0.0, top, sfreq=sfreq)


#: The series of :func:`log_skill`: key of ``rel_err_<key>``, series name.
_SKILL_SERIES = tuple((key, f"error ÷ that of {name}") for key, name, _ in SKILL_PREDICTORS)


def log_skill(rec, t_start, errors: dict, *, sfreq, verdict: str | None = None, loses: bool = False,
              root: str = "") -> None:
    """The held-out skill of every window against the predictors without coupling, and the verdict.

    ``errors`` maps ``"persistence"``, ``"linear"``, ``"uncoupled"``,
    ``"var1"`` to the window's ``rel_err_<key>`` (W,) (model error ÷ the
    predictor's; absent keys are left out): one line each under
    ``<root>/model/skill/<key>`` with the reference 1 as ``…/one``.  The
    ``verdict`` (which predictor wins, whether the data support coupling) is a
    text row at the first window on ``<root>/model/skill/verdict``, WARN when
    ``loses`` (the model loses to a predictor without parameters).
    """
    if rec is None:
        return
    t0 = _times(t_start)
    sfreq = _check_sfreq(sfreq)
    index = _recording_index(t0, sfreq)
    colors = _colors(len(_SKILL_SERIES))
    for (key, name), col in zip(_SKILL_SERIES, colors):
        v = errors.get(key)
        if v is None:
            continue
        v = np.asarray(v, float).reshape(-1)
        if v.shape != t0.shape:
            raise ValueError(f"errors[{key!r}] must have shape {t0.shape}, got {v.shape}")
        _series(rec, f"{root}/model/skill/{key}", index, v[:, None], [name], colors=[col])
    _series(rec, f"{root}/model/skill/one", index, np.ones((t0.size, 1)), ["1: as good as the predictor"],
            colors=[[120, 120, 120]])
    if verdict:
        log_event(rec, verdict, t=float(t0[0]), sfreq=sfreq, level="WARN" if loses else "INFO",
                  entity=f"{root}/model/skill/verdict")


def log_model_windows(rec, t_start, t_stop, models: dict, *, sfreq, root: str = "") -> None:
    """Mark the windows each selected model came from, and say how it was made.

    ``models`` maps ``"pre"``/``"ictal"`` to dicts with ``alpha`` (n,),
    ``windows`` (indices), ``description`` and optionally ``warnings`` (the
    runner's selected models).  The model's α is drawn over its windows as
    ``/model/alpha/model/<key>`` (flat lines in the α(t) panel), and a text
    row at its first window goes to ``/model/selection`` (WARN when the model
    is flagged, one row per warning).
    """
    if rec is None:
        return
    t0 = _times(t_start)
    t1 = as_array(t_stop, "t_stop", ndim=1, shape=(t0.size,))
    sfreq = _check_sfreq(sfreq)
    labels = {"pre": "pre-ictal", "ictal": "ictal"}
    for key, m in models.items():
        w = np.asarray(m["windows"], int)
        if w.size == 0:
            continue
        a = as_array(m["alpha"], f"models[{key!r}]['alpha']", ndim=1)
        ent = f"{root}/model/alpha/model/{_entity_part(key)}"
        tt = np.array([t0[w].min(), t1[w].max()])
        _series(rec, ent, _recording_index(tt, sfreq), np.vstack([a, a]),
                [f"{labels.get(key, key)} model α, {c}" for c in as_names(m.get("channels") or
                                                                         [f"ch{j + 1}" for j in range(a.size)], a.size)],
                colors=_colors(a.size), width=3.0)
        level = "WARN" if m.get("flagged") or m.get("warnings") else "INFO"
        log_event(rec, f"{labels.get(key, key)} model: {m.get('description', '')}", t=float(t0[w].min()),
                  sfreq=sfreq, level=level, entity=f"{root}/model/selection")
        for text in group_warnings(m.get("warnings", ())):
            log_event(rec, text, t=float(t0[w].min()), sfreq=sfreq, level="WARN", entity=f"{root}/model/selection")


def log_steering(rec, name: str, *, x, u, u_tilde, K, channels, x_target=None, xd=None,
                 input_names=None, summary=None, amplification=None, dt: float | None = None) -> None:
    """Log one steering run on the ``step`` time line under ``/steering/<name>``.

    Parameters
    ----------
    rec : rerun.RecordingStream or None
    name : str
        Name of the steering problem (escaped into one entity-path part).
    x : (T+1, n) array
        Trajectory of the original network under ``u`` → ``x/achieved``.
    u, u_tilde : (T, p) arrays
        Applied input and the target network's input → ``u``, ``u_tilde``.
    K : (p, n) array
        Feedback gain → ``K`` (a ``Tensor`` at step 0).
    channels : sequence of str
        State (channel) names, ``n`` of them.
    x_target : (T+1, n) array, optional
        Trajectory of the target network → ``x/target`` (same colours, thinner).
    xd : (n,) array, optional
        Desired final state → ``x/desired``, a flat line over steps 0..T.
    input_names : sequence of str, optional
        Names of the ``p`` inputs (default ``u1 … up``).
    summary : dict, optional
        The run's ``summary.json``: its ``status`` and verified final error go
        to ``status`` (a ``TextLog``, level WARN unless ``ok``) and
        ``verified_error`` at step ``T``.
    amplification : (T+1,) array, optional
        The original network's amplification ``a(k)`` (``log10`` is logged).
    dt : float, optional
        Seconds per step (``1/f_s`` of the model).  Then every series is also
        on the ``time`` time line (``k·dt``, seconds from the start of the
        horizon), so the steering tabs show data on the viewer's default time line.

    Achieved, target and x_d are told apart by more than colour: the achieved
    trajectory is a thick line in the channel's colour, the target network's a
    thin line in a light tint of it, and x_d a row of diamond markers.
    """
    if rec is None:
        return
    xa = as_array(x, "x", ndim=2)
    T, n = xa.shape[0] - 1, xa.shape[1]
    if T < 1:
        raise ValueError(f"x must have at least 2 rows (T+1), got shape {xa.shape}")
    uu = as_array(u, "u", ndim=2, shape=(T, None))
    p = uu.shape[1]
    ut = as_array(u_tilde, "u_tilde", ndim=2, shape=(T, p))
    KK = as_array(K, "K", ndim=2, shape=(p, n))
    names = as_names(channels, n)
    inputs = as_names(input_names if input_names is not None else [f"u{i + 1}" for i in range(p)], p, "input_names")
    root = f"/steering/{_entity_part(name, 'steering name')}"
    steps = np.arange(T + 1)
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")

    def index(k):
        cols = [rr.TimeColumn(STEP, sequence=k)]
        return cols + ([rr.TimeColumn(TIME, duration=np.asarray(k) * float(dt))] if dt is not None else [])

    idx_x, idx_u = index(steps), index(steps[:-1])
    col = _colors(n)
    light = np.rint(255 - 0.45 * (255 - col.astype(float))).astype(np.uint8)
    _series(rec, f"{root}/x/achieved", idx_x, xa, [f"{c} (achieved)" for c in names], colors=col, width=2.5)
    if x_target is not None:
        xt = as_array(x_target, "x_target", ndim=2, shape=(T + 1, n))
        _series(rec, f"{root}/x/target", idx_x, xt, [f"{c} (target network)" for c in names], colors=light,
                width=1.0)
    if xd is not None:
        d = as_array(xd, "xd", ndim=1, shape=(n,))
        ks = np.unique(np.linspace(0, T, min(T + 1, 11)).round().astype(int))
        rec.log(f"{root}/x/desired", rr.SeriesPoints(names=[f"{c} (x_d)" for c in names], colors=col,
                                                      markers=["diamond"] * n, marker_sizes=[3.5] * n),
                static=True, strict=True)
        _send_series(rec, f"{root}/x/desired", index(ks), np.tile(d, (ks.size, 1)))
    _series(rec, f"{root}/u", idx_u, uu, inputs, colors=_colors(p))
    _series(rec, f"{root}/u_tilde", idx_u, ut, [f"{c}~" for c in inputs], colors=_colors(p))
    if amplification is not None:
        amp = as_array(amplification, "amplification", ndim=1, shape=(T + 1,))
        with np.errstate(divide="ignore"):
            _series(rec, f"{root}/amplification", idx_x, np.log10(np.maximum(amp, 1e-300))[:, None],
                    ["log10 amplification of the original network"])
    rec.set_time(STEP, sequence=0)
    if dt is not None:
        rec.set_time(TIME, duration=0.0)
    try:
        rec.log(f"{root}/K", rr.Tensor(KK, dim_names=["input", "state"]), strict=True)
        if summary is not None:
            status = str(summary.get("status", "unknown"))
            rel = summary.get("final_error_relative")
            tol = summary.get("tolerance")
            rec.set_time(STEP, sequence=T)
            if dt is not None:
                rec.set_time(TIME, duration=T * float(dt))
            text = (f"{name}: status {status}; verified final error "
                    f"{'n/a' if rel is None else format(rel, '.3g')} relative"
                    + ("" if tol is None else f" (tolerance {tol:g})"))
            orig = summary.get("amplification_original") or {}
            if orig.get("growth") is not None:
                text += f"; original network amplifies by {orig['growth']:.3g}"
            if summary.get("feedback"):
                fb = summary["feedback"]
                text += f"; feedback form {fb.get('status')} ({fb.get('final_error_relative', float('nan')):.3g})"
            rec.log(f"{root}/status", rr.TextLog(text, level="INFO" if status == "ok" else "WARN"), strict=True)
            if rel is not None:
                rec.log(f"{root}/verified_error", rr.Scalars([float(rel)]), strict=True)
    finally:
        rec.reset_time()


def _diverging_rgb(v: np.ndarray, vmax: float) -> np.ndarray:
    """Blue (negative) – light grey (0) – vermillion (positive) colours for ``v``."""
    s = np.clip(v / vmax, -1.0, 1.0)[:, None] if vmax > 0 else np.zeros((v.size, 1))
    mid, neg, pos = np.array([225, 225, 225.]), np.array([0, 114, 178.]), np.array([213, 94, 0.])
    rgb = np.where(s < 0, mid + (-s) * (neg - mid), mid + s * (pos - mid))
    return np.rint(rgb).astype(np.uint8)


def log_network(rec, entity: str, A, channels, *, threshold: float = 0.0, max_edges: int | str | None = "auto",
                radius: float | None = None, supported=None, support_rule: str | None = None) -> None:
    """Log the directed network of ``A`` (static) as graph nodes and edges.

    An edge ``j → i`` (source ``channels[j]``, target ``channels[i]``) is drawn
    for an off-diagonal ``|A[i, j]| > threshold``: ``x_i[k+1]`` depends on
    ``A[i, j] x_j[k]``.  Of those, only the ``max_edges`` strongest are kept
    (``"auto"``: all up to 8 nodes, else ``min(n, 40)``; ``None``: all), so that a
    large network is not a hairball; the number kept and the weakest weight
    drawn are logged with the edges (``shown_edges``, ``edge_threshold``).
    Nodes sit on a circle (two nodes side by side), coloured by the
    self-coupling ``A[i, i]`` (blue < 0 < vermillion) and sized by
    ``|A[i, i]|``.  The edge weights travel with the edges on the same entity
    as the components ``weight``, ``source`` and ``target`` (one value per
    edge, same order), visible in the viewer's selection panel.  With
    ``supported`` (``(n, n)`` bool, e.g. :attr:`~ecogsteer.estimation.selection.SelectedModel.supported_edges`)
    only the supported couplings are drawn, and ``support_rule`` (the
    threshold in words) is logged with them as ``edge_rule``, with the
    numbers supported and estimated.  Use ``entity="<root>/network/<name>"``
    to have it shown by :func:`default_blueprint`.
    """
    if rec is None:
        return
    M = as_array(A, "A", ndim=2)
    n = M.shape[0]
    if M.shape != (n, n):
        raise ValueError(f"A must be square, got shape {M.shape}")
    names = as_names(channels, n)
    if not np.isfinite(threshold) or threshold < 0:
        raise ValueError(f"threshold must be a non-negative number, got {threshold}")
    drawn = (np.abs(M) > threshold) & ~np.eye(n, dtype=bool)
    estimated = int(np.count_nonzero(drawn))
    if supported is not None:
        sup = np.asarray(supported, bool)
        if sup.shape != (n, n):
            raise ValueError(f"supported must have shape ({n}, {n}), got {sup.shape}")
        drawn &= sup
    tgt, src = np.nonzero(drawn)
    limit = (None if n <= 8 else min(n, 40)) if max_edges == "auto" else max_edges
    if limit is not None:
        if isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 0:
            raise ValueError(f'max_edges must be a non-negative integer, "auto" or None, got {max_edges!r}')
        keep = np.argsort(-np.abs(M[tgt, src]), kind="stable")[:limit]
        keep.sort()
        tgt, src = tgt[keep], src[keep]
    weights = M[tgt, src]
    radius = graph_radius(n) if radius is None else float(radius)
    if n == 2:
        positions = radius * np.array([[-1.0, 0.0], [1.0, 0.0]])
    else:
        phi = np.pi / 2 - 2 * np.pi * np.arange(n) / max(n, 1)
        positions = radius * np.column_stack([np.cos(phi), -np.sin(phi)])
    diag = np.diag(M)
    dmax = float(np.max(np.abs(diag))) if n else 0.0
    base, extra = (5.0, 6.0) if n <= 24 else (2.5, 3.0)
    radii = base + (extra * np.abs(diag) / dmax if dmax > 0 else np.zeros(n))
    parts = [
        rr.GraphNodes(names, labels=names, positions=positions, colors=_diverging_rgb(diag, dmax),
                      radii=radii, show_labels=True),
        rr.GraphEdges([(names[j], names[i]) for i, j in zip(tgt, src)], graph_type="directed"),
    ]
    if weights.size:
        parts.append(rr.AnyValues(weight=weights.astype(float), source=[names[j] for j in src],
                                  target=[names[i] for i in tgt]))
        parts.append(rr.AnyValues(shown_edges=[int(weights.size)], edge_threshold=[float(np.abs(weights).min())]))
    if supported is not None:
        rule = support_rule or "supported couplings only"
        parts.append(rr.AnyValues(edge_rule=[f"{rule}: {int(np.count_nonzero(drawn))} of {estimated} "
                                             "estimated couplings drawn"],
                                  supported_edges=[int(np.count_nonzero(drawn))], estimated_edges=[estimated]))
    rec.log(entity, *parts, static=True, strict=True)


def log_control(rec, control: dict, *, root: str = "", sfreq=None) -> None:
    """Network-control results of one recording under ``<root>/control`` (``ecogsteer control``, ``[control]``).

    * ``<root>/control/average_controllability`` and ``…/modal_controllability``: static bar charts, one bar
      per electrode in channel order (log10 of the average controllability; the channel names, the
      onset-zone flags and the raw values travel as ``AnyValues`` on the same entity);
    * ``<root>/control/map``: the channels × windows map of log10 average controllability (a static depth
      image with channel labels, colour bar and the seizure onset marked), the network-control analogue of a
      fragility heatmap;
    * ``<root>/control/energy``: each window's verified energy into the ictal model (and back) on the time
      line, log10 (unverified windows are gaps).

    ``control`` is :func:`ecogsteer.pipeline.control.control_report_data`.
    """
    if rec is None or control is None:
        return
    names = as_names(control["channels"])
    n = len(names)
    soz = control.get("onset_zone")
    soz = np.zeros(n, bool) if soz is None else np.asarray(soz, bool)
    labels = [f"{c} (SOZ)" if s else c for c, s in zip(names, soz)]
    base = f"{root}/control"
    for key, take_log in (("average", True), ("modal", False)):
        v = control.get(key)
        if v is None:
            continue
        v = np.asarray(v, float)
        shown = np.log10(np.maximum(v, 1e-300)) if take_log else v
        colors = np.where(soz[:, None], np.array([[213, 94, 0]]), np.array([[0, 114, 178]])).astype(np.uint8)
        entity = f"{base}/{key}_controllability"
        rec.log(entity, rr.BarChart(shown, color=[0, 114, 178] if not soz.any() else None),
                rr.AnyValues(channels=labels, onset_zone=soz.tolist(), values=v.tolist(),
                             bar_colors=[f"#{r:02x}{g:02x}{b:02x}" for r, g, b in colors],
                             scale=["log10" if take_log else "linear"]), static=True, strict=True)
    m = control.get("map")
    if not m or m.get("t_start") is None:
        return
    t = _times(m["t_start"])
    ac = np.asarray(m["average_controllability"], float)
    W = t.size
    img = np.log10(np.where(np.isfinite(ac) & (ac > 0), ac, np.nan)).T.astype(np.float32)  # (n, W)
    ok = np.isfinite(img)
    lo, hi = (float(img[ok].min()), float(img[ok].max())) if ok.any() else (0.0, 1.0)
    hi = hi if hi > lo else lo + 1.0
    rec.log(f"{base}/map", rr.DepthImage(np.where(ok, img, np.float32(hi)), colormap="Viridis", depth_range=(lo, hi),
                                         draw_order=0.0), static=True, strict=True)
    ticks = np.linspace(0, W - 1, min(W, 7)).astype(int)
    onset = (control.get("summary") or {}).get("source", {}).get("onset")
    marks = [float(np.searchsorted(t, onset))] if onset is not None and t[0] <= onset <= t[-1] else []
    _log_image_decor(rec, f"{base}/map", labels, [f"{t[j]:.4g} s" for j in ticks], vmin=lo, vmax=hi,
                     colormap="Viridis", unit="log10", vlines=marks, width=W, x_ticks=ticks + 0.5)
    if m.get("energy_to_target") is not None and sfreq:
        sf = _check_sfreq(sfreq)
        to = np.asarray(m["energy_to_target"], float)
        fr = np.asarray(m["energy_from_target"], float)
        E = np.log10(np.where(np.isfinite(np.column_stack([to, fr])) & (np.column_stack([to, fr]) > 0),
                              np.column_stack([to, fr]), np.nan))
        _series(rec, f"{base}/energy", _recording_index(t, sf), E,
                ["log10 energy into the ictal model (µV²)", "log10 energy back to the window's model (µV²)"],
                colors=_colors(2))
