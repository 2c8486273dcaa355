"""Validation of a dataset store: every problem found, one clear message each.

`check_store` never raises on a malformed store; it reports what is wrong and, as far as the
store allows, what it holds (episode ends, labels), so `hannes dataset info` can describe a
broken store as well as a good one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import zarr

from ..tasks import SCENARIO_FROM_STORED, VALID_STORED_SCENARIOS
from .schema import (
    AUTHORS_SCHEMA,
    CURRENT_SCHEMA,
    DATA_GROUP,
    DATA_KEYS,
    EPISODE_ENDS,
    IMAGE_KEY,
    IMAGE_SHAPE,
    KNOWN_SCHEMAS,
    LABEL_ATTR,
    LOWDIM_KEYS,
    META_GROUP,
    OPTIONAL_KEYS,
    SCHEMA_ATTR,
)

MAX_LISTED = 5  # per kind of repeated problem, then "... and N more"
SCAN_BLOCK = 65536  # rows per block when scanning a low-dimensional array


@dataclass
class StoreCheck:
    """What validation found: problems (the store is unusable), notes, and the committed layout."""

    schema_version: int = AUTHORS_SCHEMA
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    episode_ends: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    labels: list[dict] = field(default_factory=list)
    array_lengths: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_steps(self) -> int:
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0


def _listed(messages: list[str]) -> list[str]:
    if len(messages) <= MAX_LISTED:
        return messages
    return [*messages[:MAX_LISTED], f"... and {len(messages) - MAX_LISTED} more like these"]


def _member(group: zarr.Group, name: str):
    try:
        return group[name]
    except KeyError:
        return None


def _check_schema(group: zarr.Group, check: StoreCheck) -> None:
    version = group.attrs.get(SCHEMA_ATTR, AUTHORS_SCHEMA)
    if not isinstance(version, int) or version not in KNOWN_SCHEMAS:
        newer = isinstance(version, int) and version > CURRENT_SCHEMA
        check.problems.append(
            f"attrs['{SCHEMA_ATTR}'] is {version!r}; this version of hannes-imitation reads "
            f"schemas {', '.join(map(str, KNOWN_SCHEMAS))}"
            + (" (the store was written by a newer version)" if newer else "")
        )
        return
    check.schema_version = version


def _check_arrays(data: zarr.Group, check: StoreCheck) -> dict[str, zarr.Array]:
    arrays = {}
    for key in DATA_KEYS:
        arr = _member(data, key)
        if not isinstance(arr, zarr.Array):
            check.problems.append(f"missing array {DATA_GROUP}/{key}")
            continue
        arrays[key] = arr
        check.array_lengths[key] = arr.shape[0] if arr.ndim else 0
        if key == IMAGE_KEY:
            if arr.ndim != 4 or tuple(arr.shape[1:]) != IMAGE_SHAPE:
                check.problems.append(
                    f"{DATA_GROUP}/{key} has shape {tuple(arr.shape)}, expected (N, "
                    f"{', '.join(map(str, IMAGE_SHAPE))})"
                )
            if arr.dtype != np.uint8:
                check.problems.append(f"{DATA_GROUP}/{key} has dtype {arr.dtype}, expected uint8")
        else:
            if arr.ndim != 2 or arr.shape[1] != 1:
                check.problems.append(
                    f"{DATA_GROUP}/{key} has shape {tuple(arr.shape)}, expected (N, 1)"
                )
            if not np.issubdtype(arr.dtype, np.number):
                check.problems.append(
                    f"{DATA_GROUP}/{key} has dtype {arr.dtype}, expected a numeric dtype"
                )
    for key in OPTIONAL_KEYS:
        arr = _member(data, key)
        if arr is None:
            continue
        arrays[key] = arr
        check.array_lengths[key] = arr.shape[0] if arr.ndim else 0
        if arr.ndim != 2 or arr.shape[1] != 3 or not np.issubdtype(arr.dtype, np.floating):
            check.problems.append(
                f"{DATA_GROUP}/{key} has shape {tuple(arr.shape)} {arr.dtype}, "
                "expected (N, 3) floats"
            )
    return arrays


def _read_episode_ends(meta: zarr.Group, check: StoreCheck) -> np.ndarray | None:
    arr = _member(meta, EPISODE_ENDS)
    if not isinstance(arr, zarr.Array):
        check.problems.append(f"missing array {META_GROUP}/{EPISODE_ENDS}")
        return None
    if arr.ndim != 1:
        check.problems.append(f"{META_GROUP}/{EPISODE_ENDS} has shape {arr.shape}, expected (E,)")
        return None
    ends = np.asarray(arr[:])
    if not np.issubdtype(ends.dtype, np.number) or (
        len(ends) and not (np.all(np.isfinite(ends)) and np.all(ends == np.round(ends)))
    ):
        check.problems.append(f"{META_GROUP}/{EPISODE_ENDS} must hold integers")
        return None
    return ends.astype(np.int64)


def _read_labels(group: zarr.Group, check: StoreCheck) -> list | None:
    labels = group.attrs.get(LABEL_ATTR)
    if labels is None:
        check.problems.append(f"missing attrs['{LABEL_ATTR}'] (one dict per episode)")
        return None
    if not isinstance(labels, list) or not all(isinstance(x, dict) for x in labels):
        check.problems.append(f"attrs['{LABEL_ATTR}'] must be a list of dicts, one per episode")
        return None
    return labels


def _committed_episodes(ends: np.ndarray, labels: list, check: StoreCheck) -> int:
    """How many episodes the store holds; in schema 2 the label list is the commit record."""
    if check.schema_version == AUTHORS_SCHEMA:
        if len(labels) != len(ends):
            check.problems.append(
                f"label count {len(labels)} ≠ episode count {len(ends)} "
                f"(attrs['{LABEL_ATTR}'] vs {META_GROUP}/{EPISODE_ENDS})"
            )
        return len(ends)
    if len(labels) > len(ends):
        check.problems.append(
            f"label count {len(labels)} > episode count {len(ends)} "
            f"(attrs['{LABEL_ATTR}'] vs {META_GROUP}/{EPISODE_ENDS})"
        )
        return len(ends)
    if len(ends) > len(labels):
        check.notes.append(
            f"{len(ends) - len(labels)} uncommitted episode(s) from an interrupted append are "
            "ignored (the next append removes them)"
        )
    return len(labels)


def _check_episode_ends(ends: np.ndarray, check: StoreCheck) -> None:
    starts = np.concatenate([[0], ends[:-1]])
    empty = [
        f"episode {i} is empty (starts and ends at step {int(ends[i])})"
        for i in np.flatnonzero(ends == starts)
    ]
    backwards = [
        f"{META_GROUP}/{EPISODE_ENDS} is not strictly increasing: entry {i} is {int(ends[i])} "
        f"after {int(starts[i])}"
        for i in np.flatnonzero(ends < starts)
    ]
    check.problems.extend(_listed(backwards) + _listed(empty))


def _check_lengths(n_steps: int, check: StoreCheck) -> None:
    lengths = check.array_lengths
    if not lengths:
        return
    if check.schema_version == AUTHORS_SCHEMA:
        if len(set(lengths.values())) > 1:
            listing = ", ".join(f"{k} {n}" for k, n in lengths.items())
            check.problems.append(f"data arrays have different lengths: {listing}")
        elif next(iter(lengths.values())) != n_steps:
            check.problems.append(
                f"{META_GROUP}/{EPISODE_ENDS} ends at {n_steps} but the data arrays hold "
                f"{next(iter(lengths.values()))} steps"
            )
        return
    short = {k: n for k, n in lengths.items() if n < n_steps}
    if short:
        listing = ", ".join(f"{k} {n}" for k, n in short.items())
        check.problems.append(
            f"data arrays hold fewer steps than the {n_steps} committed episodes cover: {listing}"
        )
    extra = max(lengths.values()) - n_steps
    if extra > 0:
        check.notes.append(
            f"{extra} uncommitted step(s) from an interrupted append are ignored "
            "(the next append removes them)"
        )


def _check_labels(labels: list[dict], check: StoreCheck) -> None:
    messages = []
    for i, label in enumerate(labels):
        if "scenario" not in label:
            messages.append(f"episode {i}: label has no 'scenario'")
        elif label["scenario"] not in SCENARIO_FROM_STORED:
            messages.append(
                f"episode {i}: scenario {label['scenario']!r} is not one of "
                + VALID_STORED_SCENARIOS
            )
    check.problems.extend(_listed(messages))


def _check_finite(arrays: dict[str, zarr.Array], check: StoreCheck) -> None:
    n_steps = check.n_steps
    for key in (*LOWDIM_KEYS, *OPTIONAL_KEYS):
        arr = arrays.get(key)
        if arr is None or not np.issubdtype(arr.dtype, np.floating):
            continue
        bad, first = 0, None
        for start in range(0, min(n_steps, arr.shape[0]), SCAN_BLOCK):
            block = np.asarray(arr[start : min(start + SCAN_BLOCK, n_steps)])
            nonfinite = np.flatnonzero(~np.isfinite(block).all(axis=tuple(range(1, block.ndim))))
            if len(nonfinite) and first is None:
                first = start + int(nonfinite[0])
            bad += len(nonfinite)
        if bad:
            episode = int(np.searchsorted(check.episode_ends, first, side="right"))
            check.problems.append(
                f"{DATA_GROUP}/{key} has {bad} non-finite value(s) "
                f"(first at step {first}, episode {episode})"
            )


def check_store(group: zarr.Group) -> StoreCheck:
    """Validate an opened store; see the module docstring for what is checked."""
    check = StoreCheck()
    _check_schema(group, check)
    if check.problems:
        return check
    data, meta = _member(group, DATA_GROUP), _member(group, META_GROUP)
    for name, member in ((DATA_GROUP, data), (META_GROUP, meta)):
        if not isinstance(member, zarr.Group):
            check.problems.append(f"missing group {name}/")
    arrays = _check_arrays(data, check) if isinstance(data, zarr.Group) else {}
    ends = _read_episode_ends(meta, check) if isinstance(meta, zarr.Group) else None
    labels = _read_labels(group, check)
    if ends is None or labels is None:
        return check
    n_episodes = _committed_episodes(ends, labels, check)
    ends, labels = ends[:n_episodes], labels[:n_episodes]
    _check_episode_ends(ends, check)
    check.episode_ends, check.labels = ends, labels
    _check_lengths(check.n_steps, check)
    _check_labels(labels, check)
    try:
        _check_finite(arrays, check)
    except Exception as exc:  # corrupt chunks surface as codec errors
        check.problems.append(f"cannot read the data arrays ({exc})")
    return check
