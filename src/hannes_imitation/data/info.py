"""`hannes dataset info`: what a store holds and what is wrong with it, as text or JSON."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import zarr

from ..tasks import SCENARIO_FROM_STORED
from .check import SCAN_BLOCK, StoreCheck, check_store
from .schema import AUTHORS_SCHEMA, DATA_GROUP, IMAGE_KEY, LOWDIM_KEYS
from .zarr_io import open_group


def _value_range(arr: zarr.Array, n_steps: int) -> list[float] | None:
    """[min, max] over the committed steps, read block by block (NaNs ignored)."""
    lo, hi = np.inf, -np.inf
    for start in range(0, min(n_steps, arr.shape[0]), SCAN_BLOCK):
        block = np.asarray(arr[start : min(start + SCAN_BLOCK, n_steps)], dtype=np.float64)
        finite = block[np.isfinite(block)]
        if finite.size:
            lo, hi = min(lo, finite.min()), max(hi, finite.max())
    return [float(lo), float(hi)] if lo <= hi else None


def _arrays(group: zarr.Group, check: StoreCheck) -> tuple[dict, dict | None]:
    data = group.get(DATA_GROUP)
    if not isinstance(data, zarr.Group):
        return {}, None
    arrays, image = {}, None
    for key in LOWDIM_KEYS:
        arr = data.get(key)
        if isinstance(arr, zarr.Array) and np.issubdtype(arr.dtype, np.number):
            arrays[key] = {"dtype": str(arr.dtype), "range": _value_range(arr, check.n_steps)}
    arr = data.get(IMAGE_KEY)
    if isinstance(arr, zarr.Array):
        image = {"shape": list(arr.shape[1:]), "dtype": str(arr.dtype)}
    return arrays, image


def store_info(path: str | Path) -> dict:
    """Summary of a store as plain data (JSON-ready); `problems` is empty for a valid store."""
    group = open_group(path, mode="r")
    check = check_store(group)
    lengths = np.diff(check.episode_ends, prepend=0)
    scenarios = Counter(
        SCENARIO_FROM_STORED.get(label.get("scenario"), f"invalid:{label.get('scenario')!r}")
        for label in check.labels
    )
    objects = Counter(str(label.get("object", "(no object label)")) for label in check.labels)
    arrays, image = _arrays(group, check)
    return {
        "path": str(path),
        "schema_version": check.schema_version,
        "writer": "authors" if check.schema_version == AUTHORS_SCHEMA else "hannes-imitation",
        "valid": check.ok,
        "problems": check.problems,
        "notes": check.notes,
        "episodes": check.n_episodes,
        "steps": check.n_steps,
        "steps_per_episode": (
            {
                "min": int(lengths.min()),
                "median": float(np.median(lengths)),
                "max": int(lengths.max()),
            }
            if len(lengths)
            else None
        ),
        "scenarios": dict(sorted(scenarios.items())),
        "objects": dict(sorted(objects.items())),
        "image": image,
        "arrays": arrays,
    }


def format_info(info: dict) -> str:
    """The human-readable form of `store_info`."""
    spe = info["steps_per_episode"]
    lines = [
        f"store      {info['path']}",
        f"schema     {info['schema_version']} ({info['writer']})",
        f"episodes   {info['episodes']}",
        f"steps      {info['steps']}"
        + (
            f"  (per episode min {spe['min']}, median {spe['median']:g}, max {spe['max']})"
            if spe
            else ""
        ),
        "scenarios  " + (", ".join(f"{k} {v}" for k, v in info["scenarios"].items()) or "-"),
        "objects    " + (", ".join(f"{k} {v}" for k, v in info["objects"].items()) or "-"),
    ]
    if info["image"]:
        lines.append(f"image      {tuple(info['image']['shape'])} {info['image']['dtype']}")
    for key, arr in info["arrays"].items():
        span = "[{:g}, {:g}]".format(*arr["range"]) if arr["range"] else "(no finite values)"
        lines.append(f"  {key:<18} {arr['dtype']:<8} {span}")
    lines += [f"note       {n}" for n in info["notes"]]
    if info["problems"]:
        lines.append(f"problems   {len(info['problems'])}")
        lines += [f"  - {p}" for p in info["problems"]]
    else:
        lines.append("problems   none")
    return "\n".join(lines)
