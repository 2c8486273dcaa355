"""Export a dataset store as a LeRobot v3.0 dataset (the layout: `data.lerobot`): frames to
parquet, the palm camera to MP4, per-feature statistics, tasks and episode metadata."""

from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ..errors import HannesError
from ..extras import require_extra
from ..folders import write_folder_atomically
from .lerobot import (
    ACTION_FEATURE,
    ACTION_NAMES,
    CODEBASE_VERSION,
    CODECS,
    DATA_PATH,
    DEFAULT_CODEC,
    EPISODES_PATH,
    FPS,
    IMAGE_FEATURE,
    INFO_PATH,
    LABEL_COLUMN,
    ROBOT_TYPE,
    STATE_FEATURE,
    STATE_NAMES,
    STATS_PATH,
    TASKS_PATH,
    VIDEO_PATH,
    VideoCodec,
    task_of_label,
)
from .schema import ACTION_KEYS, ENCODER_KEYS, IMAGE_KEY, IMAGE_SHAPE
from .store import DatasetStore

# LeRobot's defaults for v3.0 file sizes.
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 500


# ----------------------------------------------------------------------------------- statistics


@dataclass
class _Moments:
    """Running min / max / mean / std per dimension (LeRobot's stats.json entries); `count` is
    frames, `samples` the values behind each dimension's mean (frames x pixels for images)."""

    shape: tuple[int, ...]
    count: int = 0
    samples: int = 0
    total: np.ndarray | None = None
    squares: np.ndarray | None = None
    low: np.ndarray | None = None
    high: np.ndarray | None = None

    def add(self, values: np.ndarray, axes: tuple[int, ...]) -> None:
        values = values.astype(np.float64)
        part = _Moments(
            self.shape,
            count=len(values),
            samples=values.size // int(np.prod(self.shape)),
            total=values.sum(axes).reshape(self.shape),
            squares=(values**2).sum(axes).reshape(self.shape),
            low=values.min(axes).reshape(self.shape),
            high=values.max(axes).reshape(self.shape),
        )
        self.merge(part)

    def merge(self, other: _Moments) -> None:
        if other.total is None:
            return
        if self.total is None:
            self.total, self.squares = other.total.copy(), other.squares.copy()
            self.low, self.high = other.low.copy(), other.high.copy()
        else:
            self.total = self.total + other.total
            self.squares = self.squares + other.squares
            self.low = np.minimum(self.low, other.low)
            self.high = np.maximum(self.high, other.high)
        self.count += other.count
        self.samples += other.samples

    def stats(self) -> dict[str, list]:
        mean = self.total / max(self.samples, 1)
        std = np.sqrt(np.maximum(self.squares / max(self.samples, 1) - mean**2, 0.0))
        return {
            "min": self.low.tolist(),
            "max": self.high.tolist(),
            "mean": mean.tolist(),
            "std": std.tolist(),
            "count": [self.count],
        }


def _episode_moments(frame: dict[str, np.ndarray], images: np.ndarray) -> dict[str, _Moments]:
    moments = {}
    for key, values in frame.items():
        m = _Moments(shape=(values.shape[1],) if values.ndim == 2 else (1,))
        m.add(values.reshape(len(values), -1), (0,))
        moments[key] = m
    moments[IMAGE_FEATURE] = _image_moments(images)
    return moments


def _image_moments(images: np.ndarray) -> _Moments:
    """Per channel, in [0, 1], as LeRobot stores image stats; from 256-bin histograms, which is
    exact for uint8 frames and much cheaper than float arrays of every pixel."""
    pixels = images.reshape(-1, images.shape[-1])
    levels = np.arange(256, dtype=np.float64) / 255.0
    hists = [np.bincount(pixels[:, c], minlength=256) for c in range(pixels.shape[1])]
    shape = (len(hists), 1, 1)
    return _Moments(
        shape,
        count=len(images),
        samples=len(pixels),
        total=np.array([h @ levels for h in hists]).reshape(shape),
        squares=np.array([h @ levels**2 for h in hists]).reshape(shape),
        low=np.array([levels[np.flatnonzero(h)[0]] for h in hists]).reshape(shape),
        high=np.array([levels[np.flatnonzero(h)[-1]] for h in hists]).reshape(shape),
    )


# --------------------------------------------------------------------------------------- export


def _features(codec: VideoCodec, pix_fmt: str) -> dict[str, Any]:
    h, w, c = IMAGE_SHAPE
    return {
        IMAGE_FEATURE: {
            "dtype": "video",
            "shape": [h, w, c],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": h,
                "video.width": w,
                "video.codec": codec.codec,
                "video.pix_fmt": pix_fmt,
                "video.is_depth_map": False,
                "video.fps": FPS,
                "video.channels": c,
                "has_audio": False,
            },
        },
        STATE_FEATURE: {"dtype": "float32", "shape": [len(STATE_NAMES)], "names": STATE_NAMES},
        ACTION_FEATURE: {"dtype": "float32", "shape": [len(ACTION_NAMES)], "names": ACTION_NAMES},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def _chunk_file(counter: int) -> dict[str, int]:
    return {"chunk_index": counter // CHUNKS_SIZE, "file_index": counter % CHUNKS_SIZE}


def _size(path: Path) -> int:
    """Bytes written so far (0 while an encoder still buffers everything)."""
    return path.stat().st_size if path.exists() else 0


class _VideoWriter:
    """Palm frames into numbered MP4 files, a new file once one passes the size limit."""

    def __init__(self, root: Path, codec: VideoCodec):
        self.root, self.codec, self.limit = root, codec, VIDEO_FILE_SIZE_MB * 1024**2
        self.counter, self.frames, self.path = -1, 0, None
        self._container = self._stream = None
        self.decoded_pix_fmt: str | None = None

    def _open(self) -> None:
        import av

        self.counter += 1
        self.frames = 0
        self.path = self.root / VIDEO_PATH.format(
            video_key=IMAGE_FEATURE, **_chunk_file(self.counter)
        )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(self.path), "w")
        try:
            stream = self._container.add_stream(self.codec.encoder, rate=FPS)
        except (av.error.FFmpegError, ValueError) as exc:
            raise HannesError(
                f"this PyAV/FFmpeg build cannot encode {self.codec.encoder}: {exc}; "
                f"choose another --codec ({', '.join(CODECS)})"
            ) from exc
        stream.height, stream.width = IMAGE_SHAPE[:2]
        stream.pix_fmt = self.codec.pix_fmt
        stream.time_base = Fraction(1, FPS)
        stream.options = dict(self.codec.options)
        self._stream = stream

    def add(self, images: np.ndarray) -> tuple[int, float, float]:
        """Append one episode's frames; returns (file counter, from_timestamp, to_timestamp)."""
        import av

        if self._container is None or _size(self.path) > self.limit:
            self.close()
            self._open()
        start = self.frames
        try:
            for image in images:
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
                frame.pts = self.frames
                self._container.mux(self._stream.encode(frame))
                self.frames += 1
        except av.error.FFmpegError as exc:
            raise HannesError(
                f"encoding {self.path.name} with {self.codec.encoder} failed: {exc}; "
                f"choose another --codec ({', '.join(CODECS)})"
            ) from exc
        return self.counter, start / FPS, self.frames / FPS

    def close(self) -> None:
        if self._container is None:
            return
        self._container.mux(self._stream.encode())
        self._container.close()
        self._container = None
        if self.decoded_pix_fmt is None:
            import av

            with av.open(str(self.path)) as probe:
                self.decoded_pix_fmt = probe.streams.video[0].codec_context.pix_fmt


class _DataWriter:
    """Frame rows into numbered parquet files, a new file once one passes the size limit."""

    def __init__(self, root: Path):
        self.root, self.limit = root, DATA_FILE_SIZE_MB * 1024**2
        self.counter, self.path, self._writer = -1, None, None

    def add(self, table) -> int:
        import pyarrow.parquet as pq

        if self._writer is None or _size(self.path) > self.limit:
            self.close()
            self.counter += 1
            self.path = self.root / DATA_PATH.format(**_chunk_file(self.counter))
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(str(self.path), table.schema)
        self._writer.write_table(table)
        return self.counter

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _frame_table(frame: dict[str, np.ndarray]):
    import pyarrow as pa

    def vectors(values: np.ndarray):
        flat = pa.array(values.astype(np.float32).ravel(), type=pa.float32())
        return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])

    return pa.table(
        {
            STATE_FEATURE: vectors(frame[STATE_FEATURE]),
            ACTION_FEATURE: vectors(frame[ACTION_FEATURE]),
            "timestamp": pa.array(frame["timestamp"], type=pa.float32()),
            "frame_index": pa.array(frame["frame_index"], type=pa.int64()),
            "episode_index": pa.array(frame["episode_index"], type=pa.int64()),
            "index": pa.array(frame["index"], type=pa.int64()),
            "task_index": pa.array(frame["task_index"], type=pa.int64()),
        }
    )


def _write_tasks(root: Path, tasks: list[str]) -> None:
    """tasks.parquet as pandas writes it: task strings as the index, `task_index` the column
    (LeRobot reads it with pandas and looks a task up by position)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), type=pa.int64()),
            "task": pa.array(tasks, type=pa.string()),
        }
    ).replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, str(root / TASKS_PATH))


def _write_episodes(root: Path, rows: list[dict[str, Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    columns = {key: [row[key] for row in rows] for key in rows[0]}
    pq.write_table(pa.table(columns), str(path))


@dataclass
class ExportSummary:
    path: Path
    episodes: int
    frames: int
    tasks: list[str]
    codec: str
    video_files: int
    data_files: int

    def line(self) -> str:
        return (
            f"wrote LeRobot v3.0 dataset {self.path}: {self.episodes} episodes, {self.frames} "
            f"frames, {len(self.tasks)} tasks, {self.video_files} video file(s) ({self.codec})"
        )


def export_lerobot(
    store_path: str | Path,
    out_dir: str | Path,
    *,
    codec: str = DEFAULT_CODEC,
    overwrite: bool = False,
    progress: bool = False,
) -> ExportSummary:
    """Write a store as a LeRobot v3.0 dataset folder (it appears at `out_dir` only when whole)."""
    require_extra("interop", "dataset export-lerobot")
    if codec not in CODECS:
        raise HannesError(f"unknown codec {codec!r}; choose one of {', '.join(CODECS)}")
    store = DatasetStore(store_path)
    if store.n_episodes == 0:
        raise HannesError(f"{store_path} holds no episodes to export")
    out = Path(out_dir)
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise HannesError(f"{out} already exists; choose a new path or pass --overwrite")
    with write_folder_atomically(out, "exporting") as staging:
        summary = _export(store, staging, CODECS[codec], progress)
    summary.path, summary.codec = out, codec
    return summary


def _export(store: DatasetStore, root: Path, codec: VideoCodec, progress: bool) -> ExportSummary:
    tasks: dict[str, int] = {}
    videos, data = _VideoWriter(root, codec), _DataWriter(root)
    totals: dict[str, _Moments] = {}
    rows: list[dict[str, Any]] = []
    first = 0
    try:
        for e in tqdm(range(store.n_episodes), desc="export", unit="ep", disable=not progress):
            arrays = store.episode(e)
            label = store.labels[e]
            task = task_of_label(label)
            task_index = tasks.setdefault(task, len(tasks))
            n = len(arrays[IMAGE_KEY])
            frame = {
                STATE_FEATURE: np.concatenate([arrays[k] for k in ENCODER_KEYS], axis=1),
                ACTION_FEATURE: np.concatenate([arrays[k] for k in ACTION_KEYS], axis=1),
                "timestamp": (np.arange(n) / FPS).astype(np.float32),
                "frame_index": np.arange(n),
                "episode_index": np.full(n, e),
                "index": np.arange(first, first + n),
                "task_index": np.full(n, task_index),
            }
            data_file = data.add(_frame_table(frame))
            video_file, t0, t1 = videos.add(arrays[IMAGE_KEY])
            moments = _episode_moments(frame, arrays[IMAGE_KEY])
            row: dict[str, Any] = {
                "episode_index": e,
                "tasks": [task],
                "length": n,
                "data/chunk_index": _chunk_file(data_file)["chunk_index"],
                "data/file_index": _chunk_file(data_file)["file_index"],
                "dataset_from_index": first,
                "dataset_to_index": first + n,
                f"videos/{IMAGE_FEATURE}/chunk_index": _chunk_file(video_file)["chunk_index"],
                f"videos/{IMAGE_FEATURE}/file_index": _chunk_file(video_file)["file_index"],
                f"videos/{IMAGE_FEATURE}/from_timestamp": t0,
                f"videos/{IMAGE_FEATURE}/to_timestamp": t1,
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
            }
            for key, m in moments.items():
                for stat, value in m.stats().items():
                    row[f"stats/{key}/{stat}"] = value
                totals.setdefault(key, _Moments(shape=m.shape)).merge(m)
            row[LABEL_COLUMN] = json.dumps(label)
            rows.append(row)
            first += n
    finally:
        videos.close()
        data.close()
    task_list = list(tasks)
    (root / "meta").mkdir(exist_ok=True)
    _write_tasks(root, task_list)
    _write_episodes(root, rows)
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": store.n_episodes,
        "total_frames": first,
        "total_tasks": len(task_list),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
        "fps": FPS,
        "splits": {"train": f"0:{store.n_episodes}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": _features(codec, videos.decoded_pix_fmt or codec.pix_fmt),
    }
    (root / INFO_PATH).write_text(json.dumps(info, indent=4))
    stats = {key: m.stats() for key, m in totals.items()}
    (root / STATS_PATH).write_text(json.dumps(stats, indent=4))
    return ExportSummary(
        root, store.n_episodes, first, task_list, "", videos.counter + 1, data.counter + 1
    )
