"""Child process for test_atomic_append: appends large episodes (seeded by their index) until
killed, printing each committed episode count."""

import sys

from hannes_imitation.data.store import StoreWriter

from helpers import authors_episode_arrays

with StoreWriter.open(sys.argv[1]) as writer:
    while True:
        index = writer.n_episodes
        writer.append(authors_episode_arrays([150], seed=index), {"scenario": "table"})
        print(index + 1, flush=True)
