"""Shared fixtures; the store-writing helpers live in helpers.py."""

from pathlib import Path

import pytest

from helpers import write_authors_store


@pytest.fixture
def authors_store(tmp_path) -> Path:
    return write_authors_store(tmp_path / "authors.zarr")
