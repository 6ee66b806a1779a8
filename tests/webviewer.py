"""The Rerun web viewer in headless Chromium: serve an .rrd on 127.0.0.1, screenshot it, measure the pixels.

Used by the screenshot tests and by ``make demo-screenshots`` (``tests/demo_screenshots.py``).

- :func:`serve_rrd` starts ``rerun --serve-web --bind 127.0.0.1`` on free ports (never 0.0.0.0: patient
  data must not be served to the network) and stops the whole process group afterwards (``bin/rerun`` is a
  Python shim around the real binary).
- :func:`viewer_browser` launches the system Chromium with software WebGL (SwiftShader through ANGLE), the
  only renderer available without a GPU.
- :func:`screenshot_rrd` opens the viewer on a recording and waits until the picture stops changing.
- :func:`panel_stats` / :func:`chromatic_fraction` / :func:`colour_pixels` say whether a screenshot shows data.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest

from browser import chromium_browser

VIEWER_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--no-first-run", "--disable-quic"]
LOCALHOST = "127.0.0.1"


def rerun_executable() -> str:
    exe = Path(sys.executable).parent / "rerun"
    if not exe.exists():  # a dependency of the project: its absence is a broken install, not a reason to skip
        pytest.fail(f"no rerun executable beside {sys.executable}: rerun-sdk (a dependency) installs bin/rerun; "
                    "reinstall with `make install`", pytrace=False)
    return str(exe)


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOCALHOST, 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"rerun --serve-web exited at once (code {proc.returncode})")
        try:
            socket.create_connection((LOCALHOST, port), 0.2).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"rerun --serve-web did not listen on {LOCALHOST}:{port} within {timeout:.0f} s")


@contextmanager
def serve_rrd(rrd, log=None, extra=()):
    """Serve ``rrd`` (and ``extra`` files, e.g. a ``.rbl`` layout) in the Rerun web viewer on 127.0.0.1;
    yields the page URL."""
    web, grpc = free_port(), free_port()
    cmd = [rerun_executable(), "--serve-web", "--bind", LOCALHOST, "--web-viewer-port", str(web),
           "--port", str(grpc), str(rrd), *[str(f) for f in extra]]
    out = open(log, "w") if log else subprocess.DEVNULL
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        _wait_port(web, proc)
        _wait_port(grpc, proc)
        proxy = quote(f"rerun+http://{LOCALHOST}:{grpc}/proxy", safe="")
        yield f"http://{LOCALHOST}:{web}/?url={proxy}&renderer=webgl"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if log:
            out.close()


def viewer_browser():
    """Headless system Chromium with software WebGL (skips, saying why, without Chromium)."""
    return chromium_browser(VIEWER_ARGS)


def _grab(page) -> np.ndarray:
    from io import BytesIO

    from PIL import Image

    # software WebGL on a busy 2-core machine can hold a frame for more than Playwright's default 30 s
    return np.asarray(Image.open(BytesIO(page.screenshot(timeout=120_000))).convert("RGB"))


def _settled(page, settle: float, deadline: float) -> np.ndarray:
    """Grab until two pictures ``settle`` s apart agree and show data (the viewer draws progressively; an
    empty viewer has almost no coloured pixel)."""
    last = None
    while True:
        img = _grab(page)
        if last is not None and np.mean(np.any(img != last, axis=-1)) < 0.002 and chromatic_fraction(img) > 0.005:
            return img
        if time.monotonic() > deadline:
            return img
        last = img
        time.sleep(settle)


def screenshot_rrd(browser, rrd, shots, *, viewport=(1600, 1000), settle: float = 4.0, timeout: float = 120.0,
                   recording_id=None, log=None) -> list:
    """Open ``rrd`` in the web viewer once and take one picture per ``(png, blueprint)`` of ``shots``.

    ``blueprint`` ``None`` keeps the recording's own layout; a ``rerun.blueprint.Blueprint`` (e.g. the run's
    layout with another ``active_tab``) is sent to the viewer and made active first (the canvas has no DOM in
    which to click a tab).  Each picture is taken once two grabs ``settle`` s apart agree; returns the RGB
    arrays.
    """
    images = []
    with serve_rrd(rrd, log=log) as url:
        page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
        try:
            page.goto(url, wait_until="load")
            page.wait_for_selector("canvas", timeout=30_000)
            time.sleep(settle * 2)
            for png, blueprint in shots:
                if blueprint is not None:
                    _switch_layout(page, url, blueprint, recording_id, images[-1] if images else None, settle,
                                   time.monotonic() + timeout)
                img = _settled(page, settle, time.monotonic() + timeout)
                if png is not None:
                    page.screenshot(path=str(png), timeout=120_000)
                images.append(img)
        finally:
            page.close()
    return images


def _switch_layout(page, url, blueprint, recording_id, before, settle: float, deadline: float) -> None:
    """Send ``blueprint`` and wait until the picture leaves ``before`` (a busy software-WebGL viewer can take
    many seconds to apply it; the blueprint is sent again every 5 settle periods until then)."""
    sent = 0.0
    while True:
        if time.monotonic() - sent > 5 * settle:
            send_layout(url, blueprint, recording_id)
            sent = time.monotonic()
        time.sleep(settle)
        if before is None or time.monotonic() > deadline:
            return
        if np.mean(np.any(_grab(page) != before, axis=-1)) > 0.02:
            return


def send_layout(page_url: str, blueprint, recording_id=None) -> None:
    """Make ``blueprint`` the active layout of the viewer serving ``page_url`` (application ``ecogsteer``)."""
    from urllib.parse import parse_qs, unquote, urlparse

    import rerun as rr

    proxy = unquote(parse_qs(urlparse(page_url).query)["url"][0])
    rec = rr.RecordingStream("ecogsteer", recording_id=recording_id)
    rec.connect_grpc(proxy)
    rec.send_blueprint(blueprint, make_active=True, make_default=False)
    rec.flush()
    rec.disconnect()


def chromatic_fraction(img: np.ndarray, sat: int = 60) -> float:
    """Share of pixels with a clear colour (max − min channel above ``sat``): lines, heatmaps, markers."""
    img = img.astype(int)
    return float(np.mean(img.max(axis=-1) - img.min(axis=-1) > sat))


def colour_pixels(img: np.ndarray, rgb, tol: int = 40) -> int:
    """Pixels within ``tol`` of ``rgb`` in every channel."""
    return int(np.count_nonzero(np.all(np.abs(img.astype(int) - np.asarray(rgb)[None, None, :]) <= tol, axis=-1)))


def panel_stats(img: np.ndarray, grid=(3, 3), box=(0.13, 0.05, 0.82, 0.85)) -> np.ndarray:
    """Chromatic share per cell of a grid laid over the main area ``box`` = (x0, y0, x1, y1) fractions."""
    h, w, _ = img.shape
    x0, y0, x1, y1 = int(box[0] * w), int(box[1] * h), int(box[2] * w), int(box[3] * h)
    area = img[y0:y1, x0:x1]
    rows = np.array_split(np.arange(area.shape[0]), grid[0])
    cols = np.array_split(np.arange(area.shape[1]), grid[1])
    return np.array([[chromatic_fraction(area[np.ix_(r, c)]) for c in cols] for r in rows])


def report_screenshots(browser, html, first_png=None, full_png=None, width: int = 1280, height: int = 1000):
    """The report's first screen and full page in Chromium; returns (first RGB, page height px, image widths)."""
    from io import BytesIO

    from PIL import Image

    from browser import open_page

    page, errors = open_page(browser, Path(html).resolve().as_uri())
    try:
        page.set_viewport_size({"width": width, "height": height})
        widths = page.eval_on_selector_all("img", "els => els.map(e => e.complete ? e.naturalWidth : 0)")
        first = np.asarray(Image.open(BytesIO(page.screenshot())).convert("RGB"))
        if first_png is not None:
            Image.fromarray(first).save(first_png)
        if full_png is not None:
            page.screenshot(path=str(full_png), full_page=True)
        h = page.evaluate("document.documentElement.scrollHeight")
        text = page.inner_text("body")
    finally:
        page.close()
    if errors:
        raise AssertionError(f"the report page reported errors: {errors}")
    return first, h, widths, text
