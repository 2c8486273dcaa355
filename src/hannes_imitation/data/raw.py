"""Raw per-demonstration recordings in the authors' layout: read and write.

The layout is the one `merge_demonstrations.py` and `data_utils.py` of hsp-iit/HannesImitation
read.

One zarr store per demonstration:

    time                          (N_h,)   host time of each hand state packet, seconds
    references/{hand,wrist_FE,wrist_PS}   (N_h,)   commanded set-points (the actions)
    joints/{hand,wrist_FE}/position       (N_h,)   encoder readings
    in-hand_camera_0/rgb          (N_c, 480, 640, 3) uint8, BGR, upside down
                                  (`frames` in the older layout)
    in-hand_camera_0/time         (N_c,)   host time of each frame, seconds
    attrs['label']                dict, at least {'scenario': 'table' | 'shelf' | '-'}

Frames stay on disk until the merge reads them block by block; a recording being written is
staged under a hidden name and appears at its path only when complete.
"""

from __future__ import annotations

import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from ..device import CAMERA, DOFS, ENCODED_DOFS
from ..errors import HannesError, RawDemoError
from ..folders import staging_path
from ..tasks import SCENARIO_FROM_STORED, VALID_STORED_SCENARIOS
from .zarr_io import COMPRESSOR, open_group

TIME_KEY = "time"
CAMERA_GROUP = "in-hand_camera_0"
FRAMES_KEY = "rgb"
LEGACY_FRAMES_KEY = "frames"  # the Jan 2025 recorder's name for the frame array
FRAME_CHUNK = 8  # frames per chunk on disk and per block when writing


@dataclass
class RawDemo:
    """A raw recording with the hand stream in memory and the frames still on disk."""

    path: Path
    label: dict
    time: np.ndarray  # (N_h,) float64
    references: dict[str, np.ndarray]  # DoF name -> (N_h,)
    encoders: dict[str, np.ndarray]  # DoF name -> (N_h,)
    frame_time: np.ndarray  # (N_c,) float64
    frames: zarr.Array  # (N_c, 480, 640, 3) uint8 BGR upside down


def _array(group: zarr.Group, key: str) -> np.ndarray:
    try:
        arr = group[key]
    except KeyError:
        raise RawDemoError(f"missing array {key}") from None
    if not isinstance(arr, zarr.Array):
        raise RawDemoError(f"{key} is a group, expected an array")
    return arr


def _stream(group: zarr.Group, key: str, length: int | None = None) -> np.ndarray:
    values = np.asarray(_array(group, key)[...])
    if values.ndim == 2 and values.shape[1] == 1:
        values = values[:, 0]
    if values.ndim != 1 or not np.issubdtype(values.dtype, np.number):
        raise RawDemoError(f"{key} must be a 1-D numeric array, got {values.shape} {values.dtype}")
    if length is not None and len(values) != length:
        raise RawDemoError(f"{key} has {len(values)} samples but {TIME_KEY} has {length}")
    if not np.all(np.isfinite(values)):
        raise RawDemoError(f"{key} has non-finite values")
    return values


def _timestamps(group: zarr.Group, key: str) -> np.ndarray:
    times = _stream(group, key).astype(np.float64)
    if len(times) == 0:
        raise RawDemoError(f"{key} is empty")
    backwards = np.flatnonzero(np.diff(times) < 0)
    if len(backwards):
        raise RawDemoError(
            f"{key} goes backwards {len(backwards)} time(s), first after sample {backwards[0]}"
        )
    return times


def read_raw_demo(path: str | Path) -> RawDemo:
    """Open and check one raw recording; a RawDemoError gives the one-line reason it is unusable."""
    path = Path(path)
    try:
        group = open_group(path, mode="r")
    except HannesError as exc:
        raise RawDemoError(str(exc).removeprefix(f"{path}: ")) from None
    if not list(group.group_keys()):
        raise RawDemoError("no groups: not a demonstration recording")
    label = group.attrs.get("label")
    if not isinstance(label, dict):
        raise RawDemoError("missing attrs['label'] (a dict with at least 'scenario')")
    if label.get("scenario") not in SCENARIO_FROM_STORED:
        raise RawDemoError(
            f"label scenario {label.get('scenario')!r} is not one of {VALID_STORED_SCENARIOS}"
        )
    time = _timestamps(group, TIME_KEY)
    references = {d.name: _stream(group, d.raw_reference_key, len(time)) for d in DOFS}
    encoders = {d.name: _stream(group, d.raw_encoder_key, len(time)) for d in ENCODED_DOFS}
    frame_key = next(
        (
            f"{CAMERA_GROUP}/{k}"
            for k in (FRAMES_KEY, LEGACY_FRAMES_KEY)
            if f"{CAMERA_GROUP}/{k}" in group
        ),
        f"{CAMERA_GROUP}/{FRAMES_KEY}",
    )
    frames = _array(group, frame_key)
    if tuple(frames.shape[1:]) != CAMERA.raw_shape or frames.dtype != np.uint8:
        raise RawDemoError(
            f"{frame_key} has shape {tuple(frames.shape)} {frames.dtype}, expected "
            f"(N, {', '.join(map(str, CAMERA.raw_shape))}) uint8"
        )
    frame_time = _timestamps(group, f"{CAMERA_GROUP}/time")
    if len(frame_time) != frames.shape[0]:
        raise RawDemoError(
            f"{CAMERA_GROUP}/time has {len(frame_time)} entries but {frame_key} has "
            f"{frames.shape[0]} frames"
        )
    return RawDemo(path, label, time, references, encoders, frame_time, frames)


class RawDemoWriter:
    """Writes one raw recording in the authors' layout, streaming frames to disk in blocks.

    The recording is staged under a hidden sibling name and renamed into place by `close()`;
    leaving the `with` block by an exception removes it, so a path never holds half a demo.
    """

    def __init__(self, path: str | Path, label: dict):
        self.path = Path(path)
        if self.path.exists():
            raise HannesError(f"{self.path} already exists")
        if label.get("scenario") not in SCENARIO_FROM_STORED:
            raise HannesError(
                f"label scenario must be one of {VALID_STORED_SCENARIOS}, got {label!r}"
            )
        self._staging = staging_path(self.path, "recording")
        self._group = zarr.open_group(str(self._staging), mode="w", zarr_format=2)
        self._group.attrs["label"] = dict(label)
        camera = self._group.create_group(CAMERA_GROUP)
        self._frames = camera.create_array(
            FRAMES_KEY,
            shape=(0, *CAMERA.raw_shape),
            chunks=(FRAME_CHUNK, *CAMERA.raw_shape),
            dtype="uint8",
            compressors=COMPRESSOR,
        )
        self._frame_block: list[np.ndarray] = []
        self._frame_time: list[float] = []
        self._time: list[float] = []
        self._references: dict[str, list[float]] = {d.name: [] for d in DOFS}
        self._encoders: dict[str, list[float]] = {d.name: [] for d in ENCODED_DOFS}

    def add_states(
        self,
        times: np.ndarray,
        references: Mapping[str, np.ndarray],
        encoders: Mapping[str, np.ndarray],
    ) -> None:
        """Hand state packets: times (n,), references and encoder positions by DoF name."""
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        for name, target, source in [
            *((d.name, self._references, references) for d in DOFS),
            *((d.name, self._encoders, encoders) for d in ENCODED_DOFS),
        ]:
            values = np.atleast_1d(np.asarray(source[name], dtype=np.float64))
            if values.shape != times.shape:
                raise HannesError(f"{name}: {values.shape} values for {times.shape} times")
            target[name].extend(values.tolist())
        self._time.extend(times.tolist())

    def add_frames(self, times: np.ndarray, frames: np.ndarray) -> None:
        """Raw camera frames (n, 480, 640, 3) uint8 BGR as the camera delivers them."""
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        frames = np.asarray(frames, dtype=np.uint8).reshape(-1, *CAMERA.raw_shape)
        if len(frames) != len(times):
            raise HannesError(f"{len(frames)} frames for {len(times)} times")
        self._frame_time.extend(times.tolist())
        self._frame_block.extend(frames)
        if len(self._frame_block) >= FRAME_CHUNK:
            self._flush_frames()

    def _flush_frames(self) -> None:
        if self._frame_block:
            self._frames.append(np.stack(self._frame_block))
            self._frame_block = []

    def close(self) -> Path:
        """Write the hand stream and remaining frames, then move the recording into place."""
        self._flush_frames()
        streams = {
            TIME_KEY: self._time,
            f"{CAMERA_GROUP}/time": self._frame_time,
            **{d.raw_reference_key: self._references[d.name] for d in DOFS},
            **{d.raw_encoder_key: self._encoders[d.name] for d in ENCODED_DOFS},
        }
        for key, values in streams.items():
            parent, _, name = key.rpartition("/")
            group = self._group.require_group(parent) if parent else self._group
            group.create_array(name, data=np.asarray(values), compressors=COMPRESSOR)
        self._staging.rename(self.path)
        return self.path

    def abort(self) -> None:
        shutil.rmtree(self._staging, ignore_errors=True)

    def __enter__(self) -> RawDemoWriter:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
