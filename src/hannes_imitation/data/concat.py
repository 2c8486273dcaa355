"""`hannes dataset concat`: one store from several, episodes and labels in order.

Why: a training store may combine collections made apart, e.g. the paper's 15 objects and
random shapes (`hannes sim random-objects`) collected later, or chunks of one design collected
in separate sessions (a collection's seeds depend only on its design, so chunks join into what
one collection would have written). The new store appears only when complete.
"""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from ..errors import HannesError
from .schema import DATA_KEYS, OPTIONAL_KEYS
from .store import DatasetStore, building_store


def concat_stores(
    sources: list[str | Path], out: str | Path, *, overwrite: bool = False, progress: bool = True
) -> int:
    """Write the episodes of `sources` into a new store at `out`; returns how many. An optional
    array (`schema.OPTIONAL_KEYS`) is carried when every source holds it."""
    if len(sources) < 2:
        raise HannesError("concat needs at least two stores")
    stores = [DatasetStore(path) for path in sources]
    total = sum(s.n_episodes for s in stores)
    keys = DATA_KEYS + tuple(k for k in OPTIONAL_KEYS if all(k in s.optional_keys for s in stores))
    with (
        building_store(out, overwrite=overwrite) as writer,
        tqdm(total=total, unit="episode", desc="concat", disable=not progress) as bar,
    ):
        for store in stores:
            for episode in range(store.n_episodes):
                writer.append(store.episode(episode, keys), store.labels[episode])
                bar.update()
        writer.annotate(
            "concatenated_from",
            [{"path": str(s.path), "episodes": s.n_episodes} for s in stores],
        )
    return total
