"""Shared fixtures.

The real recordings (``docs/data.md``) are found, in this order:

1. the folder named by ``ECOGSTEER_DATA`` (a local mirror, used without network);
2. a ``shared/data`` folder beside the checkout (``../shared/data``: how CI
   provides the mirror); it is then exported as ``ECOGSTEER_DATA`` so that the
   code under test (pipelines, CLI subprocesses) finds it the same way;
3. the dataset cache, downloading into it once per session with a short timeout.

When none works, every test that needs the recordings is skipped with a reason
that says how to provide them.  A mirror that is set but incomplete or altered
fails those tests instead: it is a broken set-up, not missing data.
"""

import os
from pathlib import Path

import pytest

from ecogsteer.datasets import DATA_ENV, fetch_all
from ecogsteer.errors import DatasetError

SIBLING_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

if not os.environ.get(DATA_ENV) and SIBLING_DATA.is_dir():
    os.environ[DATA_ENV] = str(SIBLING_DATA)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """Folder of the real test recordings, one sub-folder per dataset (layout of docs/data.md)."""
    if os.environ.get(DATA_ENV):
        try:
            return fetch_all(progress=False)  # checks every file of the mirror, no network
        except DatasetError as exc:
            pytest.fail(f"the data mirror is broken: {exc}", pytrace=False)
    try:
        return fetch_all(progress=False, timeout=10.0)
    except DatasetError as exc:
        pytest.skip(f"real recordings unavailable: set {DATA_ENV} to a folder holding them (layout in "
                    f"docs/data.md), put them in ../shared/data beside the checkout, or run once with network "
                    f"access to download them into the cache [{exc}]")


@pytest.fixture
def read_calls(monkeypatch) -> list:
    """The ``(start, stop)`` of every ``Recording.get_data`` call made while the test runs, in order."""
    from ecogsteer.io.recording import Recording

    calls = []
    original = Recording.get_data

    def spy(self, start=0, stop=None):
        calls.append((start, stop))
        return original(self, start, stop)

    monkeypatch.setattr(Recording, "get_data", spy)
    return calls
