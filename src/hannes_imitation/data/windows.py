"""Training windows over a dataset store, and the episode-level train/validation split.

A window is `horizon` consecutive steps of one episode: its first `obs_steps` give the
observation, all of them the action chunk. As in Diffusion Policy's SequenceSampler, windows may
start up to To-1 steps before the episode and end up to Ta-1 steps after it, the missing steps
repeating the edge step, so every step of a short episode is trained on; an episode of length L
gives L - (horizon - To - Ta + 2) windows (L - 3 at the paper's 2 / 8 / 4).

The split is keyed on each episode's content (label and low-dimensional arrays), not on its
position in the store, so it is the same whatever order the episodes were written in (the
authors' split followed the file system's listing order).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import HannesError
from .schema import ACTION_KEYS, ENCODER_KEYS, IMAGE_KEY, LOWDIM_KEYS
from .store import DatasetStore


def window_starts(length: int, obs_steps: int, horizon: int, action_steps: int) -> np.ndarray:
    """Window starts relative to the episode's first step (negative: padded before)."""
    pad_before, pad_after = obs_steps - 1, action_steps - 1
    return np.arange(-pad_before, length - horizon + pad_after + 1)


def episode_windows(
    store: DatasetStore, episodes, obs_steps: int, horizon: int, action_steps: int
) -> np.ndarray:
    """(N, 2) int array of (episode, start) for every window of the given episodes."""
    lengths = store.episode_lengths
    parts = [
        np.stack(
            np.broadcast_arrays(
                e, window_starts(int(lengths[e]), obs_steps, horizon, action_steps)
            ),
            axis=1,
        )
        for e in episodes
    ]
    return np.concatenate(parts) if parts else np.zeros((0, 2), dtype=np.int64)


def episode_identities(store: DatasetStore) -> list[str]:
    """A content hash per episode: its label and its actions and encoder readings."""
    ids = []
    for e in range(store.n_episodes):
        h = hashlib.sha256(json.dumps(store.labels[e], sort_keys=True).encode())
        for key, values in store.episode(e, LOWDIM_KEYS).items():
            h.update(key.encode())
            h.update(np.ascontiguousarray(values, dtype=np.float32).tobytes())
        ids.append(h.hexdigest()[:16])
    return ids


def dataset_fingerprint(identities: list[str]) -> str:
    """Names the episodes' content regardless of their order in the store."""
    return hashlib.sha256("\n".join(sorted(identities)).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class EpisodeSplit:
    train: tuple[int, ...]  # episode indices in the store it was made for
    val: tuple[int, ...]
    seed: int
    val_ratio: float

    def to_dict(self, store: DatasetStore, identities: list[str]) -> dict:
        def entries(episodes):
            return [{"index": e, "id": identities[e], "label": store.labels[e]} for e in episodes]

        return {
            "seed": self.seed,
            "val_ratio": self.val_ratio,
            "dataset_fingerprint": dataset_fingerprint(identities),
            "train": entries(self.train),
            "val": entries(self.val),
        }

    def save(self, path: str | Path, store: DatasetStore, identities: list[str]) -> None:
        Path(path).write_text(json.dumps(self.to_dict(store, identities), indent=2))

    @classmethod
    def load(cls, path: str | Path, identities: list[str]) -> EpisodeSplit:
        """Read a saved split and find its episodes in a store by content, in any order."""
        try:
            saved = json.loads(Path(path).read_text())
            groups = {part: [entry["id"] for entry in saved[part]] for part in ("train", "val")}
            seed, val_ratio = int(saved["seed"]), float(saved["val_ratio"])
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise HannesError(f"cannot read the episode split {path}: {exc}") from exc
        where: dict[str, list[int]] = {}
        for index, identity in enumerate(identities):
            where.setdefault(identity, []).append(index)
        found = {}
        for part, ids in groups.items():
            try:
                found[part] = tuple(sorted(where[i].pop(0) for i in ids))
            except (KeyError, IndexError):
                raise HannesError(
                    f"the dataset does not hold all {part} episodes of the split {path}: "
                    "it is not the dataset this run was trained on"
                ) from None
        return cls(found["train"], found["val"], seed, val_ratio)


def split_episodes(identities: list[str], val_ratio: float, seed: int) -> EpisodeSplit:
    """Episode-level split; `round(E * val_ratio)` validation episodes, at least one each."""
    n = len(identities)
    if n < 2:
        raise HannesError(f"a train/validation split needs at least 2 episodes, got {n}")
    n_val = min(max(1, round(n * val_ratio)), n - 1)
    canonical = sorted(range(n), key=lambda e: (identities[e], e))
    chosen = np.random.default_rng(seed).permutation(n)[:n_val]
    val = sorted(canonical[i] for i in chosen)
    train = sorted(set(range(n)) - set(val))
    return EpisodeSplit(tuple(train), tuple(val), seed, val_ratio)


class WindowDataset(Dataset):
    """Streams windows from a store: images are read per item, only the steps a window needs;
    the low-dimensional arrays (a few MB even at the paper's size) are read once and kept.

    Items: ``images`` (To, 3, H, W) uint8, ``encoders`` (To, 2) and ``actions`` (horizon, 3)
    float32 in stored units. The store is opened lazily in each worker process."""

    def __init__(self, store_path: str | Path, windows: np.ndarray, obs_steps: int, horizon: int):
        self.store_path = Path(store_path)
        self.windows = np.asarray(windows, dtype=np.int64)
        self.obs_steps, self.horizon = obs_steps, horizon
        self._store: DatasetStore | None = None
        self._lowdim: dict[str, np.ndarray] = {}

    def __getstate__(self):
        return {**self.__dict__, "_store": None, "_lowdim": {}}

    @property
    def store(self) -> DatasetStore:
        if self._store is None:
            self._store = DatasetStore(self.store_path)
            n = self._store.n_steps
            self._lowdim = {key: self._store.read(key, 0, n) for key in LOWDIM_KEYS}
        return self._store

    def __len__(self) -> int:
        return len(self.windows)

    def _steps(self, episode: int, start: int, length: int) -> np.ndarray:
        """Store rows of a window; steps outside the episode repeat its edge step (padding)."""
        first, stop = self.store.episode_bounds(episode)
        return first + np.clip(np.arange(start, start + length), 0, stop - first - 1)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        episode, start = (int(v) for v in self.windows[index])
        obs_rows = self._steps(episode, start, self.obs_steps)
        lo, hi = int(obs_rows.min()), int(obs_rows.max()) + 1
        images = self.store.read(IMAGE_KEY, lo, hi)[obs_rows - lo]
        act_rows = self._steps(episode, start, self.horizon)
        return {
            "images": torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))),
            "encoders": torch.from_numpy(
                np.concatenate([self._lowdim[k][obs_rows] for k in ENCODER_KEYS], 1)
            ),
            "actions": torch.from_numpy(
                np.concatenate([self._lowdim[k][act_rows] for k in ACTION_KEYS], 1)
            ),
        }
