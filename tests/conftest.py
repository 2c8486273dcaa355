"""Shared fixtures; the store-writing helpers live in helpers.py."""

import os
from pathlib import Path

import pytest

from helpers import write_authors_store

# The package sets this default when `hannes_imitation.sim` is imported; a test module that
# imports mujoco itself first would otherwise get MuJoCo's windowed default (GLFW) when it runs
# alone or first.
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def authors_store(tmp_path) -> Path:
    return write_authors_store(tmp_path / "authors.zarr")


@pytest.fixture(scope="module")
def cache_in_tmp_one_thread(tmp_path_factory):
    """Built C++ loops and exported graphs go to a temporary cache, not the user's; one torch
    thread (these tests check results, and two threads crawl on a loaded 2-core machine)."""
    import torch  # heavy: only for the modules that use this fixture

    mp = pytest.MonkeyPatch()
    mp.setenv("HANNES_IMITATION_CACHE", str(tmp_path_factory.mktemp("cache")))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
    mp.undo()
