"""SIGKILL during an append: real subprocesses killed at every file write of an append, and at
random moments of a long run of appends."""

import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import zarr

from hannes_imitation.data.check import check_store
from hannes_imitation.data.store import DatasetStore, StoreWriter

from helpers import authors_episode_arrays

TESTS = Path(__file__).parents[1]


def _child(script, *args, **kwargs):
    """Run tests/helpers/<script> as `python -m helpers.<name>` from tests/, so that it imports
    the shared helpers as the tests do."""
    return subprocess.Popen(
        [sys.executable, "-m", f"helpers.{Path(script).stem}", *map(str, args)],
        cwd=TESTS,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def _assert_holds(path, n_episodes, lengths):
    store = DatasetStore(path)
    assert store.n_episodes == n_episodes
    for i in range(n_episodes):
        expected = authors_episode_arrays([lengths[i]], seed=i)
        got = store.episode(i)
        for key, values in expected.items():
            np.testing.assert_array_equal(got[key], values.astype(got[key].dtype), err_msg=key)


def _base_store(path, n=2, length=5):
    with StoreWriter.create(path) as writer:
        for i in range(n):
            writer.append(authors_episode_arrays([length], seed=i), {"scenario": "table"})
    return path


def _kill_case(base, workdir, mode, kill_at):
    case = workdir / f"{mode}-{kill_at}.zarr"
    shutil.copytree(base, case)
    child = _child("kill_during_append.py", case, mode, kill_at)
    _, err = child.communicate(timeout=60)
    return case, child.returncode, err


def test_sigkill_at_every_write_of_an_append(tmp_path):
    base = _base_store(tmp_path / "base.zarr")
    probe = shutil.copytree(base, tmp_path / "probe.zarr")
    out, err = _child("kill_during_append.py", probe, "set", 0).communicate(timeout=60)
    writes = int(out)
    assert writes > 10, err  # data arrays, episode end, and the commit
    cases = [(mode, k) for mode in ("set", "rename") for k in range(1, writes + 1)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda c: _kill_case(base, tmp_path, *c), cases))
    committed = leftovers_seen = 0
    for (mode, k), (case, returncode, err) in zip(cases, results, strict=True):
        assert returncode == -signal.SIGKILL, (mode, k, err)
        store = DatasetStore(case)  # opens, whatever moment the kill hit
        leftovers_seen += any("uncommitted" in note for note in store.check.notes)
        if store.n_episodes == 3:  # killed after the commit (only the last writes)
            committed += 1
            _assert_holds(case, 3, [5, 5, 6])
            continue
        _assert_holds(case, 2, [5, 5])
        with StoreWriter.open(case) as writer:  # the next writer cleans up and appends
            assert not list(case.rglob("*.partial"))
            writer.append(authors_episode_arrays([6], seed=2), {"scenario": "shelf"})
        _assert_holds(case, 3, [5, 5, 6])
        assert not check_store(zarr.open_group(str(case), mode="r")).notes
    assert committed <= 2  # the commit is one of the last writes, never an early one
    assert leftovers_seen > writes  # most kills leave rows that readers must ignore


@pytest.mark.parametrize("delay", [0.8, 1.3, 2.1])
def test_sigkill_at_a_random_moment_of_many_appends(tmp_path, delay):
    path = _base_store(tmp_path / "s.zarr", n=1, length=150)
    child = _child("append_forever.py", path)
    time.sleep(delay)
    child.send_signal(signal.SIGKILL)
    out, err = child.communicate(timeout=60)
    reported = [int(line) for line in out.split()]
    n = DatasetStore(path).n_episodes
    assert n >= (reported[-1] if reported else 1), err
    assert n <= (reported[-1] if reported else 1) + 1  # at most one commit not yet printed
    _assert_holds(path, n, [150] * n)
