"""Shared fixtures.  The real recordings live in ``../shared/data`` (read-only)."""

from pathlib import Path

import pytest

DATA_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """Folder of the real test recordings (see its README.md)."""
    return DATA_DIR
