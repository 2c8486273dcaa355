"""Trial stores: what the controller saw and sent, appended while the trial runs.

One zarr (format 2) group per store, one subgroup per trial. Per tick: time, palm frame (and
the raw frame when asked), encoders, the policy's proposed action, the command sent, the P/S
turn dead-reckoned from the commands (P/S has no encoder), the watchdog's faults and which DoFs
the user drove; per chunk: its actions with the observation, request and ready times and the
inference latency; the filter's intervention log. Ticks are
written in whole blocks of `BLOCK_TICKS`, once at least `WRITE_EVERY_S` of wall time has passed
since the last write; after each write the trial's `committed` attribute (one atomic file
write) records how far every array is complete, and readers stop there. A process killed
mid-trial therefore leaves a store that opens, with the trial up to its last write: about the
last second lost, on the device (one block at 20 Hz) as in the simulation (which runs faster
than real time, and so writes several blocks at once).

Each write costs the same whatever it holds (a few ms per array in zarr), and an evaluation
records every trial it runs, so the arrays are also made with room for `CAPACITY_TICKS` rows,
grown by doubling and cut to their length when the trial closes: a write is then one chunk
write per array, where appending would rewrite each array's metadata as well.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from ..data.zarr_io import COMPRESSOR, open_group
from ..device import CAMERA, DOFS, ENCODED_DOFS
from ..errors import HannesError
from .controller import Tick
from .inference import Result

BLOCK_TICKS = 20  # one second at 20 Hz; also the frame arrays' chunk length
CAPACITY_TICKS = 256  # rows made at the start: a 10 s trial at 20 Hz and its tail
WRITE_EVERY_S = 1.0  # wall time between writes: what a crash may lose
LOWDIM_CHUNK = 1024
KIND = "hannes-trials"
TICK_ARRAYS = {  # name: (per-row shape, dtype)
    "time": ((), "float64"),
    "frame_time": ((), "float64"),
    "image": (CAMERA.policy_shape, "uint8"),
    "encoders": ((len(ENCODED_DOFS),), "float64"),
    "proposed": ((len(DOFS),), "float64"),  # NaN: the policy had no action
    "command": ((len(DOFS),), "float64"),
    "user": ((len(DOFS),), "bool"),
    "faults": ((), "int64"),  # bit k: FAULTS[k]
    "ps_turn_deg": ((), "float64"),  # dead-reckoned from the commands sent
}
RAW_ARRAY = ("raw_frame", (CAMERA.raw_shape, "uint8"))
FAULTS = ("stale camera frame", "stale encoder reading", "inference overrun")


def _compressor():
    return COMPRESSOR


class TrialWriter:
    """Streams one trial into its subgroup; `close(summary)` marks it finished."""

    def __init__(self, group: zarr.Group, raw_frames: bool):
        self.group = group
        self.raw_frames = raw_frames
        self._ticks: list[Tick] = []
        self._chunks: list[Result] = []
        self._last_write = time.monotonic()
        self._arrays: dict[str, zarr.Array] = {}
        self._committed: dict[str, int] = {}
        arrays = dict(TICK_ARRAYS)
        if raw_frames:
            arrays[RAW_ARRAY[0]] = RAW_ARRAY[1]
        for name, (shape, dtype) in arrays.items():
            self._create(name, shape, dtype, BLOCK_TICKS if len(shape) == 3 else LOWDIM_CHUNK)
        group.attrs["committed"] = self._committed

    def _create(self, name: str, row_shape: tuple, dtype, chunk_rows: int) -> None:
        self._arrays[name] = self.group.create_array(
            name,
            shape=(CAPACITY_TICKS, *row_shape),
            chunks=(chunk_rows, *row_shape),
            dtype=dtype,
            compressors=_compressor(),
        )
        self._committed[name] = 0

    def _write(self, name: str, values: np.ndarray) -> None:
        """Rows after the committed ones, growing the array when they do not fit."""
        array, start = self._arrays[name], self._committed[name]
        end = start + len(values)
        if end > array.shape[0]:
            array.resize((max(end, 2 * array.shape[0]), *array.shape[1:]))
        array[start:end] = values
        self._committed[name] = end

    def add_tick(self, tick: Tick) -> None:
        self._ticks.append(tick)
        due = time.monotonic() - self._last_write >= WRITE_EVERY_S
        if len(self._ticks) % BLOCK_TICKS == 0 and due:
            self.flush()

    def add_chunk(self, result: Result) -> None:
        self._chunks.append(result)

    def flush(self, interventions: Sequence[tuple[float, str]] = ()) -> None:
        """Write the buffered ticks and chunks, then commit them."""
        if self._ticks:
            for name, values in self._tick_rows(self._ticks).items():
                self._write(name, values)
            self._ticks = []
        if self._chunks:
            self._write_chunks(self._chunks)
            self._chunks = []
        self.group.attrs.update(
            {"committed": self._committed, "interventions": [list(i) for i in interventions]}
        )
        self._last_write = time.monotonic()

    def _tick_rows(self, ticks: list[Tick]) -> dict[str, np.ndarray]:
        nan = np.full(len(DOFS), np.nan)
        rows = {
            "time": np.array([t.time for t in ticks]),
            "frame_time": np.array([t.frame.time if t.frame else np.nan for t in ticks]),
            "image": np.stack(
                [
                    t.frame.image if t.frame else np.zeros(CAMERA.policy_shape, "uint8")
                    for t in ticks
                ]
            ),
            "encoders": np.stack([t.encoders for t in ticks]),
            "proposed": np.stack([nan if t.proposed is None else t.proposed for t in ticks]),
            "command": np.stack([t.command for t in ticks]),
            "user": np.stack([np.isin(np.arange(len(DOFS)), t.user_dofs) for t in ticks]),
            "faults": np.array(
                [sum(1 << FAULTS.index(f) for f in t.faults if f in FAULTS) for t in ticks]
            ),
            "ps_turn_deg": np.array([t.ps_turn_deg for t in ticks]),
        }
        if self.raw_frames:
            rows[RAW_ARRAY[0]] = np.stack([t.frame.raw for t in ticks])
        return rows

    def _write_chunks(self, chunks: list[Result]) -> None:
        actions = np.stack([c.chunk.actions for c in chunks])
        columns = {
            "chunk_actions": actions,
            "chunk_start_time": np.array([c.chunk.start_time for c in chunks]),
            "chunk_observation_time": np.array([c.observation_time for c in chunks]),
            "chunk_requested_time": np.array([c.requested_time for c in chunks]),
            "chunk_ready_time": np.array([c.ready_time for c in chunks]),
            "chunk_latency_s": np.array([c.latency_s for c in chunks]),
        }
        for name, values in columns.items():
            if name not in self._arrays:
                self._create(name, values.shape[1:], values.dtype, LOWDIM_CHUNK)
            self._write(name, values)

    def close(self, summary: dict, interventions: Sequence[tuple[float, str]] = ()) -> None:
        """Write what is left, cut every array to its rows and mark the trial finished."""
        self.flush(interventions)
        for name, array in self._arrays.items():
            array.resize((self._committed[name], *array.shape[1:]))
        self.group.attrs["summary"] = json.loads(json.dumps(summary, default=str))


class TrialStore:
    """A store of trials; `begin(label)` starts the next one."""

    def __init__(self, path: str | Path, raw_frames: bool = False):
        self.path = Path(path)
        self.raw_frames = raw_frames
        if self.path.exists():
            self.root = zarr.open_group(str(self.path), mode="r+")
            if self.root.attrs.get("kind") != KIND:
                raise HannesError(f"{self.path} exists and is not a trial store")
        else:
            self.root = zarr.open_group(str(self.path), mode="w", zarr_format=2)
            self.root.attrs["kind"] = KIND

    def begin(self, label: dict, name: str | None = None) -> TrialWriter:
        """A new trial, named `name` (unique; parallel writers each name their own) or
        numbered in order."""
        name = name or f"trial_{len(list(self.root.group_keys())):05d}"
        if name in self.root:
            raise HannesError(f"{self.path} already holds a trial {name!r}")
        group = self.root.create_group(name)
        group.attrs["label"] = json.loads(json.dumps(label, default=str))
        return TrialWriter(group, self.raw_frames)


@dataclass
class Trial:
    name: str
    label: dict
    arrays: dict[str, np.ndarray]
    summary: dict | None  # None: the trial did not finish (the process died)
    interventions: list


def read_trials(path: str | Path) -> list[Trial]:
    """Every trial's committed data; trials cut short by a crash come back partial."""
    root = open_group(path)
    if root.attrs.get("kind") != KIND:
        raise HannesError(f"{path} is not a trial store")
    trials = []
    for name in sorted(root.group_keys()):
        group = root[name]
        committed = group.attrs.get("committed")
        if committed is None:
            continue  # killed while creating it: nothing committed
        arrays = {key: group[key][:n] for key, n in committed.items()}
        trials.append(
            Trial(
                name,
                dict(group.attrs.get("label", {})),
                arrays,
                group.attrs.get("summary"),
                list(group.attrs.get("interventions", [])),
            )
        )
    return trials
