"""Child process for test_atomic_append: appends one episode to a store and SIGKILLs itself
at the K-th file write of that append, either before the write starts (`set`) or after the
temporary file is complete but before its atomic rename (`rename`). K = 0 never kills and
prints how many writes the append made."""

import os
import signal
import sys
from pathlib import Path

from zarr.storage import LocalStore

from hannes_imitation.data.store import StoreWriter

from helpers import authors_episode_arrays

path, mode, kill_at = sys.argv[1], sys.argv[2], int(sys.argv[3])
calls = 0


def _tick():
    global calls
    calls += 1
    if calls == kill_at:
        os.kill(os.getpid(), signal.SIGKILL)


original_set, original_replace = LocalStore.set, Path.replace


async def counting_set(self, key, value):
    if mode == "set":
        _tick()
    return await original_set(self, key, value)


def counting_replace(self, target):
    if mode == "rename" and self.name.endswith(".partial"):
        _tick()
    return original_replace(self, target)


with StoreWriter.open(path) as writer:
    LocalStore.set, Path.replace = counting_set, counting_replace
    episode = authors_episode_arrays([6], seed=writer.n_episodes)
    writer.append(episode, {"scenario": "shelf", "object": "killed"})
print(calls)
