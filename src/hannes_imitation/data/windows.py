"""Training windows over a dataset store, and the episode-level train/validation split.

A window is `horizon` consecutive steps of one episode: all of them give the action chunk, and
its step To-1 the newest observation, with the To-1 older ones `obs_stride` steps apart before
it (`observation_offsets`; with stride 1, the window's first To steps). As in Diffusion
Policy's SequenceSampler, windows may
start up to To-1 steps before the episode and end up to Ta-1 steps after it, the missing steps
repeating the edge step, so every step of a short episode is trained on; an episode of length L
gives L - (horizon - To - Ta + 2) windows (L - 3 at the paper's 2 / 8 / 4).

Training reads windows one of two ways: `BatchWindows` gathers whole batches by array indexing
from the store's frames decoded once into RAM (`frames_in_memory`, when they fit), and
`WindowDataset` streams each window's frames from disk (a store too large for RAM).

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
from .ps_turn import episode_ps_turn
from .schema import ACTION_KEYS, ENCODER_KEYS, GRAVITY_KEY, IMAGE_KEY, LOWDIM_KEYS
from .store import DatasetStore

#: frames are decoded into RAM when they take at most this share of the available memory
MEMORY_SHARE = 0.5
DECODE_BLOCK = 4096  # steps decoded at a time (a few zarr chunks)


def episode_lowdim(store: DatasetStore, episode: int, ps_turn: bool = False) -> np.ndarray:
    """(T, 2) float32 encoder readings of an episode's steps, then with `ps_turn` their
    dead-reckoned P/S turn (`ps_turn.py`) as a third column: a policy's low-dimensional
    observation, what it receives as ``encoders``."""
    data = store.episode(episode, ENCODER_KEYS)
    columns = [data[k].reshape(len(data[k]), -1) for k in ENCODER_KEYS]
    if ps_turn:
        columns.append(episode_ps_turn(store, episode)[:, None])
    return np.concatenate(columns, 1).astype(np.float32, copy=False)


def observed_lowdim(store: DatasetStore, ps_turn: bool = False) -> np.ndarray:
    """(n_steps, 2 or 3) `episode_lowdim` of every step of the store, in store order."""
    width = len(ENCODER_KEYS) + int(ps_turn)
    parts = [episode_lowdim(store, e, ps_turn) for e in range(store.n_episodes)]
    return np.concatenate(parts) if parts else np.zeros((0, width), np.float32)


def observation_offsets(obs_steps: int, obs_stride: int = 1) -> np.ndarray:
    """The observed steps' offsets from a window's start, oldest first: the newest at To-1,
    where the executed actions begin; the older ones reach before the window when the stride
    is above 1 (padded with the episode's first step, like the window itself)."""
    return obs_steps - 1 - obs_stride * np.arange(obs_steps - 1, -1, -1)


def observation_steps(newest, lags, first=0) -> np.ndarray:
    """(N, To) steps observed by windows whose newest observation is at `newest` (N,): `lags`
    steps before it, oldest first; steps before `first` (an episode's first step, scalar or per
    window) repeat it, the padding training sees."""
    steps = np.asarray(newest)[:, None] - np.asarray(lags)[None, :]
    return np.maximum(steps, np.reshape(first, (-1, 1)))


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

    Items: ``images`` (To, 3, H, W) uint8, ``encoders`` (To, 2; 3 with `ps_turn`,
    `observed_lowdim`) and ``actions`` (horizon, 3) float32 in stored units, and with `gravity`
    the observed steps' ``gravity`` (To, 3). The store is opened lazily in each worker process."""

    def __init__(
        self,
        store_path: str | Path,
        windows: np.ndarray,
        obs_steps: int,
        horizon: int,
        obs_stride: int = 1,
        *,
        gravity: bool = False,
        ps_turn: bool = False,
    ):
        self.store_path = Path(store_path)
        self.ps_turn = ps_turn
        self.windows = np.asarray(windows, dtype=np.int64)
        self.obs_offsets = observation_offsets(obs_steps, obs_stride)
        self.horizon = horizon
        # the actions (and gravity) by key; the observed encoders and turn in `_observed`
        self.lowdim_keys = ACTION_KEYS + ((GRAVITY_KEY,) if gravity else ())
        self._store: DatasetStore | None = None
        self._lowdim: dict[str, np.ndarray] = {}
        self._observed: np.ndarray | None = None

    def __getstate__(self):
        return {**self.__dict__, "_store": None, "_lowdim": {}, "_observed": None}

    @property
    def store(self) -> DatasetStore:
        if self._store is None:
            self._store = DatasetStore(self.store_path)
            n = self._store.n_steps
            self._lowdim = {key: self._store.read(key, 0, n) for key in self.lowdim_keys}
            self._observed = observed_lowdim(self._store, self.ps_turn)
        return self._store

    def __len__(self) -> int:
        return len(self.windows)

    def _steps(self, episode: int, start: int, offsets: np.ndarray) -> np.ndarray:
        """Store rows of a window's steps at `offsets` from its start; steps outside the
        episode repeat its edge step (padding)."""
        first, stop = self.store.episode_bounds(episode)
        return first + np.clip(start + offsets, 0, stop - first - 1)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        episode, start = (int(v) for v in self.windows[index])
        obs_rows = self._steps(episode, start, self.obs_offsets)
        lo, hi = int(obs_rows.min()), int(obs_rows.max()) + 1
        images = self.store.read(IMAGE_KEY, lo, hi)[obs_rows - lo]
        act_rows = self._steps(episode, start, np.arange(self.horizon))
        item = {
            "images": torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2))),
            "encoders": torch.from_numpy(self._observed[obs_rows]),
            "actions": torch.from_numpy(
                np.concatenate([self._lowdim[k][act_rows] for k in ACTION_KEYS], 1)
            ),
        }
        if GRAVITY_KEY in self._lowdim:
            item["gravity"] = torch.from_numpy(self._lowdim[GRAVITY_KEY][obs_rows])
        return item


def available_memory() -> int | None:
    """Bytes the kernel can still give (MemAvailable), or None where it does not say."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def frames_in_memory(store: DatasetStore, max_bytes: int | None = None) -> np.ndarray | None:
    """All of the store's frames decoded into one (n_steps, H, W, 3) uint8 array, or None when
    they would take more than `max_bytes` (default: `MEMORY_SHARE` of the available memory;
    unknown: None, so the loader streams). Decoded once: no frame is decompressed per epoch."""
    n = store.n_steps
    first = store.read(IMAGE_KEY, 0, min(n, 1))
    size = n * first[0].nbytes if n else 0
    if max_bytes is None:
        available = available_memory()
        max_bytes = int(available * MEMORY_SHARE) if available is not None else -1
    if size > max_bytes or n == 0:
        return None
    frames = np.empty((n, *first.shape[1:]), dtype=np.uint8)
    for start in range(0, n, DECODE_BLOCK):
        stop = min(start + DECODE_BLOCK, n)
        frames[start:stop] = store.read(IMAGE_KEY, start, stop)
    return frames


def window_rows(store: DatasetStore, windows: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(N, len(offsets)) store rows of every window's steps at `offsets` from its start, edge
    steps repeated outside the episode (the padding of `WindowDataset._steps`), all at once."""
    ends = np.asarray(store.episode_ends, dtype=np.int64)
    starts = ends - store.episode_lengths.astype(np.int64)
    windows = np.asarray(windows, dtype=np.int64).reshape(-1, 2)
    episode, start = windows[:, 0], windows[:, 1]
    steps = start[:, None] + np.asarray(offsets)[None]
    last = (ends - starts)[episode][:, None] - 1
    return starts[episode][:, None] + np.clip(steps, 0, last)


class BatchWindows(Dataset):
    """The windows of `WindowDataset`, gathered a batch at a time from frames in RAM: a batch is
    a few index operations on whole arrays (`__getitems__`), no per-window Python. Images come
    as a (B, To, 3, H, W) view of channels-last frames, the layout the encoder trains in.

    Use with a DataLoader whose `collate_fn` is `BatchWindows.collate` (batches are built
    already), in the process that trains: the frames are one array, not copied per worker."""

    def __init__(
        self,
        frames: np.ndarray,
        store: DatasetStore,
        windows: np.ndarray,
        obs_steps: int,
        horizon: int,
        obs_stride: int = 1,
        *,
        gravity: bool = False,
        ps_turn: bool = False,
    ):
        self.frames = torch.from_numpy(frames)
        offsets = observation_offsets(obs_steps, obs_stride)
        self.obs_rows = torch.from_numpy(window_rows(store, windows, offsets))
        self.act_rows = torch.from_numpy(window_rows(store, windows, np.arange(horizon)))
        n = store.n_steps

        def columns(keys):
            return torch.from_numpy(np.concatenate([store.read(k, 0, n) for k in keys], 1))

        self.encoders = torch.from_numpy(observed_lowdim(store, ps_turn))
        self.actions = columns(ACTION_KEYS)
        self.gravity = columns((GRAVITY_KEY,)) if gravity else None

    def __len__(self) -> int:
        return len(self.obs_rows)

    def __getitems__(self, indices) -> dict[str, torch.Tensor]:
        index = torch.as_tensor(indices, dtype=torch.int64)
        obs = self.obs_rows[index]
        batch = {
            "images": self.frames[obs].permute(0, 1, 4, 2, 3),
            "encoders": self.encoders[obs],
            "actions": self.actions[self.act_rows[index]],
        }
        if self.gravity is not None:
            batch["gravity"] = self.gravity[obs]
        return batch

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([index]).items()}

    @staticmethod
    def collate(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The DataLoader's collate_fn: `__getitems__` gives the batch already."""
        return batch
