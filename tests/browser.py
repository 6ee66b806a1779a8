"""Headless Chromium for tests, through Playwright's Python API and the SYSTEM browser.

Install the browser with ``apt-get install chromium`` (Debian packages; never
``playwright install``).  A missing browser makes the tests FAIL, not skip.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]


def require_chromium() -> str:
    """The Chromium executable; fails the test (no skip) when it is missing."""
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"{CHROMIUM} not found: the browser tests need the system Chromium; "
                    "install it with `apt-get install chromium`", pytrace=False)
    return CHROMIUM


@contextmanager
def chromium_browser():
    """A headless Chromium ``Browser`` (use one per test module)."""
    from playwright.sync_api import sync_playwright

    exe = require_chromium()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, headless=True)
        try:
            yield browser
        finally:
            browser.close()


def open_page(browser, url: str):
    """Open ``url`` in a fresh page; return ``(page, errors)``.

    ``errors`` collects console errors, uncaught page errors and failed
    requests as they happen.
    """
    page = browser.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"console: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    page.on("requestfailed", lambda r: errors.append(f"requestfailed: {r.url}"))
    page.goto(url, wait_until="load")
    return page, errors
