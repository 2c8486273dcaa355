"""Dataset stores: a validated lazy reader and an atomic episode-by-episode writer.

The reader never loads the whole store: episodes and windows are sliced from the zarr arrays,
which decompress only the chunks they touch. The writer writes zarr format 2 (what zarr-python
2.x and the authors' tools read) and makes each append atomic for readers by committing it with a
single atomic file write, the root attributes holding the label list (see `schema`).
"""

from __future__ import annotations

import fcntl
import json
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import zarr

from ..errors import HannesError, InvalidStoreError
from ..folders import write_folder_atomically
from ..tasks import SCENARIO_FROM_STORED, VALID_STORED_SCENARIOS, scenario_of_label
from .check import StoreCheck, check_store
from .schema import (
    AUTHORS_SCHEMA,
    CURRENT_SCHEMA,
    DATA_GROUP,
    DATA_KEYS,
    EPISODE_ENDS,
    IMAGE_KEY,
    IMAGE_SHAPE,
    LABEL_ATTR,
    META_GROUP,
    OPTIONAL_KEYS,
    SCHEMA_ATTR,
)
from .zarr_io import COMPRESSOR, open_group, remove_partial_files

IMAGE_CHUNK_STEPS = 32  # ~1.2 MB raw per chunk: a training window touches one or two chunks
LOWDIM_CHUNK_STEPS = 4096
EPISODE_ENDS_CHUNK = 1024
LOCK_NAME = ".writer.lock"


def _optional_keys(data: zarr.Group) -> tuple[str, ...]:
    """The optional arrays (`schema.OPTIONAL_KEYS`) a store's data group holds."""
    return tuple(k for k in OPTIONAL_KEYS if k in data)


class DatasetStore:
    """A dataset store opened read-only and validated; low-dim arrays are read as float32."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._group = open_group(self.path, mode="r")
        check = check_store(self._group)
        if not check.ok:
            raise InvalidStoreError(str(self.path), check.problems)
        self.check: StoreCheck = check
        self.schema_version: int = check.schema_version
        self.episode_ends: np.ndarray = check.episode_ends
        self.labels: list[dict] = check.labels
        self._data = self._group[DATA_GROUP]
        self._lowdim: dict[str, np.ndarray] = {}
        #: the optional arrays (`schema.OPTIONAL_KEYS`) this store holds, for every episode
        self.optional_keys: tuple[str, ...] = _optional_keys(self._data)

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_steps(self) -> int:
        return self.check.n_steps

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self.episode_ends, prepend=0)

    @property
    def scenarios(self) -> list[str]:
        """User-facing scenario name of each episode (`handover` for the stored `-`)."""
        return [scenario_of_label(label) for label in self.labels]

    def episode_bounds(self, episode: int) -> tuple[int, int]:
        """[start, stop) step indices of an episode."""
        if not 0 <= episode < self.n_episodes:
            raise IndexError(f"episode {episode} out of range (store has {self.n_episodes})")
        start = int(self.episode_ends[episode - 1]) if episode else 0
        return start, int(self.episode_ends[episode])

    def read(self, key: str, start: int, stop: int) -> np.ndarray:
        """Steps [start, stop) of one data array (images uint8, everything else float32).

        Images stream from disk chunk by chunk; a low-dimensional array is read whole on first
        use and kept (a few MB even for the paper's 450 demos), which makes window reads ~3x
        faster than going through zarr for every array."""
        if key == IMAGE_KEY:
            return np.asarray(self._data[key][start:stop])
        if key not in self._lowdim:
            if key not in self._data:
                raise KeyError(f"{self.path} has no array {DATA_GROUP}/{key}")
            values = np.asarray(self._data[key][: self.n_steps], dtype=np.float32)
            self._lowdim[key] = values
        return self._lowdim[key][start:stop].copy()  # callers may modify what they get

    def episode(self, episode: int, keys: Sequence[str] = DATA_KEYS) -> dict[str, np.ndarray]:
        """All steps of one episode."""
        start, stop = self.episode_bounds(episode)
        return {key: self.read(key, start, stop) for key in keys}

    def window(
        self, episode: int, start: int, length: int, keys: Sequence[str] = DATA_KEYS
    ) -> dict[str, np.ndarray]:
        """`length` steps from `start` (relative to the episode), which may lie outside it:
        steps before the first or after the last repeat the edge step (Diffusion Policy's
        padding), so windows at episode edges keep their shape."""
        first, stop = self.episode_bounds(episode)
        steps = np.clip(np.arange(start, start + length), 0, stop - first - 1)
        lo, hi = int(steps.min()), int(steps.max()) + 1
        return {key: self.read(key, first + lo, first + hi)[steps - lo] for key in keys}


def _validate_episode(episode: Mapping[str, np.ndarray], label: dict) -> dict[str, np.ndarray]:
    """Check one episode before anything is written; return its arrays in stored form."""
    missing = [k for k in DATA_KEYS if k not in episode]
    extra = [k for k in episode if k not in DATA_KEYS + OPTIONAL_KEYS]
    if missing or extra:
        raise HannesError(
            "episode arrays must be exactly "
            + ", ".join(DATA_KEYS)
            + f" (and optionally {', '.join(OPTIONAL_KEYS)})"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(extra)}" if extra else "")
        )
    arrays = {k: np.asarray(episode[k]) for k in DATA_KEYS + OPTIONAL_KEYS if k in episode}
    lengths = {k: len(v) if v.ndim else 0 for k, v in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise HannesError(f"episode arrays have different lengths: {lengths}")
    n = lengths[IMAGE_KEY]
    if n == 0:
        raise HannesError("episode is empty")
    images = arrays[IMAGE_KEY]
    if images.shape[1:] != IMAGE_SHAPE or images.dtype != np.uint8:
        raise HannesError(
            f"{IMAGE_KEY} must be (N, {', '.join(map(str, IMAGE_SHAPE))}) uint8, "
            f"got {images.shape} {images.dtype}"
        )
    out = {IMAGE_KEY: images}
    for key in DATA_KEYS[1:]:
        values = arrays[key]
        if values.shape not in ((n,), (n, 1)) or not np.issubdtype(values.dtype, np.number):
            raise HannesError(f"{key} must be numeric of shape (N,) or (N, 1), got {values.shape}")
        if not np.all(np.isfinite(values)):
            raise HannesError(f"{key} has non-finite values")
        out[key] = values.reshape(n, 1).astype(np.float32)
    for key in OPTIONAL_KEYS:
        if key not in arrays:
            continue
        values = arrays[key]
        if values.shape != (n, 3) or not np.issubdtype(values.dtype, np.number):
            raise HannesError(f"{key} must be numeric of shape (N, 3), got {values.shape}")
        if not np.all(np.isfinite(values)):
            raise HannesError(f"{key} has non-finite values")
        out[key] = values.astype(np.float32)
    if not isinstance(label, dict) or label.get("scenario") not in SCENARIO_FROM_STORED:
        raise HannesError(
            f"label must be a dict whose 'scenario' is one of {VALID_STORED_SCENARIOS}, "
            f"got {label!r}"
        )
    try:
        json.dumps(label)
    except TypeError as exc:
        raise HannesError(f"label is not JSON-serializable: {exc}") from exc
    return out


def _create_lowdim(data: zarr.Group, key: str, width: int) -> None:
    """An empty (0, width) float32 array of per-step values, appended to episode by episode."""
    data.create_array(
        key,
        shape=(0, width),
        chunks=(LOWDIM_CHUNK_STEPS, width),
        dtype="float32",
        compressors=COMPRESSOR,
    )


class StoreWriter:
    """Appends episodes to a store of this project's schema, one atomic commit per episode.

    Use `StoreWriter.create(path)` for a new store or `StoreWriter.open(path)` to append to an
    existing one; one writer at a time holds the store's lock.
    """

    def __init__(self, path: Path):
        self.path = path
        self._lock = self._acquire_lock(path)
        try:
            self._group = open_group(path, mode="r+")
            check = check_store(self._group)
            if not check.ok:
                raise InvalidStoreError(str(path), check.problems)
            if check.schema_version == AUTHORS_SCHEMA:
                raise HannesError(
                    f"{path} is an authors' (schema 1) store; only stores created by "
                    "hannes-imitation can be appended to: merge into a new store instead"
                )
            self._labels = list(check.labels)
            self._n_steps = check.n_steps
            self._rollback_uncommitted(check)
        except BaseException:
            self._lock.close()
            raise

    @staticmethod
    def _acquire_lock(path: Path):
        lock = open(path / LOCK_NAME, "a")  # noqa: SIM115 - held open for the writer's lifetime
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            raise HannesError(f"{path} is being written by another process") from None
        return lock

    @classmethod
    def create(cls, path: str | Path) -> StoreWriter:
        """Create an empty store; it appears at `path` complete or not at all."""
        path = Path(path)
        if path.exists():
            raise HannesError(f"{path} already exists; choose a new path or remove it")
        with write_folder_atomically(path, "creating", create=False) as staging:
            group = zarr.open_group(str(staging), mode="w", zarr_format=2)
            data, meta = group.create_group(DATA_GROUP), group.create_group(META_GROUP)
            data.create_array(
                IMAGE_KEY,
                shape=(0, *IMAGE_SHAPE),
                chunks=(IMAGE_CHUNK_STEPS, *IMAGE_SHAPE),
                dtype="uint8",
                compressors=COMPRESSOR,
            )
            for key in DATA_KEYS[1:]:
                _create_lowdim(data, key, 1)
            meta.create_array(
                EPISODE_ENDS,
                shape=(0,),
                chunks=(EPISODE_ENDS_CHUNK,),
                dtype="int64",
                compressors=COMPRESSOR,
            )
            group.attrs.update({SCHEMA_ATTR: CURRENT_SCHEMA, LABEL_ATTR: []})
        return cls(path)

    @classmethod
    def open(cls, path: str | Path) -> StoreWriter:
        """Open an existing store of this project's schema for appending."""
        return cls(Path(path))

    def _rollback_uncommitted(self, check: StoreCheck) -> None:
        """Drop an interrupted append's leftovers so plain zarr readers see a clean store."""
        data, meta = self._group[DATA_GROUP], self._group[META_GROUP]
        for key in self._keys():
            if data[key].shape[0] > self._n_steps:
                data[key].resize((self._n_steps, *data[key].shape[1:]))
        ends = meta[EPISODE_ENDS]
        if ends.shape[0] > check.n_episodes:
            ends.resize((check.n_episodes,))
        remove_partial_files(self.path)

    @property
    def n_episodes(self) -> int:
        return len(self._labels)

    @property
    def n_steps(self) -> int:
        return self._n_steps

    def _keys(self) -> tuple[str, ...]:
        """The arrays this store holds: the schema's, and the optional ones it was given."""
        return DATA_KEYS + _optional_keys(self._group[DATA_GROUP])

    def _match_optional(self, arrays: Mapping[str, np.ndarray]) -> None:
        """An optional array is held for every episode or for none: the first episode decides,
        and its array is created then."""
        data = self._group[DATA_GROUP]
        for key in OPTIONAL_KEYS:
            held, given = key in data, key in arrays
            if held and not given:
                raise HannesError(f"the store's episodes have {key} and this one has not")
            if given and not held:
                if self.n_episodes:
                    raise HannesError(f"this episode has {key} and the store's episodes have not")
                _create_lowdim(data, key, 3)

    def append(self, episode: Mapping[str, np.ndarray], label: dict) -> int:
        """Append one episode; returns its index. Either all of it is committed or none."""
        arrays = _validate_episode(episode, label)
        self._match_optional(arrays)
        n = len(arrays[IMAGE_KEY])
        data, meta = self._group[DATA_GROUP], self._group[META_GROUP]
        start, stop = self._n_steps, self._n_steps + n
        # Explicit positions, not append(): leftovers of a failed append are overwritten.
        for key in self._keys():
            data[key].resize((stop, *data[key].shape[1:]))
            data[key][start:stop] = arrays[key]
        meta[EPISODE_ENDS].resize((self.n_episodes + 1,))
        meta[EPISODE_ENDS][self.n_episodes] = stop
        labels = [*self._labels, dict(label)]
        self._group.attrs[LABEL_ATTR] = labels  # the commit: one atomic write of .zattrs
        self._labels = labels
        self._n_steps = stop
        return len(labels) - 1

    def annotate(self, key: str, value) -> None:
        """Store provenance (JSON) in the root attributes, beside the reserved label/schema."""
        if key in (LABEL_ATTR, SCHEMA_ATTR):
            raise HannesError(f"attrs['{key}'] is managed by the writer")
        self._group.attrs[key] = value

    def close(self) -> None:
        self._lock.close()

    def __enter__(self) -> StoreWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextmanager
def building_store(path: str | Path, *, overwrite: bool = False) -> Iterator[StoreWriter]:
    """A new store that appears at `path` only when the block completes: built under a hidden
    name, then renamed into place (replacing an old store only if `overwrite`)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise HannesError(f"{path} already exists; pass --overwrite to replace it")
    with (
        write_folder_atomically(path, "building", create=False) as staging,
        StoreWriter.create(staging) as writer,
    ):
        yield writer
