"""LeRobot dataset v3.0: export a store to it and import one back.

The layout is LeRobot's (codebase version v3.0): `meta/info.json` (features, fps, path
templates), `meta/stats.json`, `meta/tasks.parquet` (task strings indexed by `task_index`),
episode metadata in `meta/episodes/chunk-XXX/file-XXX.parquet`, frames in
`data/chunk-XXX/file-XXX.parquet` and the palm camera as MP4 files in
`videos/observation.images.palm/chunk-XXX/file-XXX.mp4`, several episodes per file, each found
by its `from_timestamp`. Features follow LeRobot's naming: `observation.images.palm` (the
policy-size RGB frames), `observation.state` = the encoders [hand, wrist_FE] in raw ticks,
`action` = the references [hand, wrist_FE, wrist_PS] in device units, at the control rate.
Tasks are sentences made from the scenario and the object ("grasp the 013_apple from the
table"); each episode also carries its full label as JSON (`hannes_label`), so an import gives
back exactly the labels that were exported.

Videos are H.264 (yuv420p) by default, AV1 (LeRobot's own default) as an option, both lossy;
`lossless` writes RGB H.264 at qp 0 (libx264rgb), which gives back every pixel exactly.
pyarrow and PyAV come with the `interop` extra.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from ..device import CAMERA, CONTROL_RATE_HZ, DOFS, ENCODED_DOFS
from ..errors import HannesError
from ..extras import require_extra
from ..folders import write_folder_atomically
from ..tasks import STORED_SCENARIO, scenario_of_label
from .schema import ACTION_KEYS, ENCODER_KEYS, IMAGE_KEY, IMAGE_SHAPE
from .store import DatasetStore, building_store

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "hannes"
FPS = round(CONTROL_RATE_HZ)
IMAGE_FEATURE = "observation.images.palm"
STATE_FEATURE = "observation.state"
ACTION_FEATURE = "action"
STATE_NAMES = [d.name for d in ENCODED_DOFS]
ACTION_NAMES = [d.name for d in DOFS]
LABEL_COLUMN = "hannes_label"  # the episode's label as JSON; not a LeRobot field

# LeRobot's defaults for v3.0 file sizes and paths.
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 500
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"

TASK_TEMPLATES: dict[str, str] = {
    "table": "grasp the {object} from the table",
    "shelf": "grasp the {object} from the shelf",
    "handover": "take the {object} handed over by a person",
}
UNNAMED_OBJECT = "object"


@dataclass(frozen=True)
class VideoCodec:
    encoder: str  # the FFmpeg encoder PyAV opens
    codec: str  # the stream's codec name, as LeRobot's info.json records it
    pix_fmt: str
    options: dict[str, str]
    lossless: bool


#: Choices of `hannes dataset export-lerobot --codec`. GOP 2, as LeRobot encodes, keeps random
#: access to any frame cheap.
CODECS: dict[str, VideoCodec] = {
    "h264": VideoCodec("libx264", "h264", "yuv420p", {"crf": "18", "g": "2"}, False),
    "av1": VideoCodec("libsvtav1", "av1", "yuv420p", {"crf": "30", "g": "2", "preset": "8"}, False),
    "lossless": VideoCodec("libx264rgb", "h264", "rgb24", {"qp": "0", "g": "2"}, True),
}
DEFAULT_CODEC = "h264"


def task_of_label(label: dict) -> str:
    """The LeRobot task sentence of an episode: its scenario and object."""
    obj = label.get("object") or UNNAMED_OBJECT
    return TASK_TEMPLATES[scenario_of_label(label)].format(object=obj)


def label_of_task(task: str) -> dict | None:
    """The label a task sentence describes (scenario and object), or None if it names none."""
    for scenario, template in TASK_TEMPLATES.items():
        pattern = "^" + re.escape(template).replace(re.escape("{object}"), "(?P<object>.+)") + "$"
        match = re.match(pattern, task.strip())
        if match:
            label = {"scenario": STORED_SCENARIO[scenario]}
            if match["object"] != UNNAMED_OBJECT:
                label["object"] = match["object"]
            return label
    return None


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


# --------------------------------------------------------------------------------------- import


class _VideoCursor:
    """Reads frames of one MP4 file by frame number (its timestamp x fps), decoding forward and
    reopening the file only when asked for an earlier frame."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = path, fps
        self._container = None
        self._frames: Iterator | None = None
        self._pending = None
        self._position = 0

    def _reopen(self) -> None:
        import av

        self.close()
        if not self.path.is_file():
            raise HannesError(f"missing video file {self.path}")
        try:
            self._container = av.open(str(self.path))
            stream = self._container.streams.video[0]
        except (av.error.FFmpegError, IndexError) as exc:
            raise HannesError(f"{self.path} is not a readable video: {exc}") from exc
        self._frames = self._container.decode(stream)
        self._pending, self._position = None, 0

    def _next(self):
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return frame
        return next(self._frames, None)

    def read(self, start: int, count: int) -> np.ndarray:
        if self._frames is None or start < self._position:
            self._reopen()
        out = []
        while len(out) < count:
            frame = self._next()
            if frame is None:
                raise HannesError(
                    f"{self.path} ends before frame {start + len(out)} "
                    f"(an episode needs frames {start}..{start + count - 1})"
                )
            index = round(float(frame.time) * self.fps) if frame.time is not None else None
            if index is None or index < start:
                continue
            if index >= start + count:
                self._pending = frame
                break
            out.append(frame.to_ndarray(format="rgb24"))
        self._position = start + len(out)
        if len(out) < count:
            raise HannesError(f"{self.path} lacks frames {start + len(out)}..{start + count - 1}")
        return np.stack(out)

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
        self._container, self._frames = None, None


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise HannesError(f"{path} not found: not a LeRobot dataset folder") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise HannesError(f"{path} cannot be read: {exc}") from exc


def _read_tables(folder: Path, what: str):
    import pyarrow as pa
    import pyarrow.parquet as pq

    paths = sorted(folder.glob("chunk-*/file-*.parquet"))
    if not paths:
        raise HannesError(f"{folder} holds no {what} parquet files (chunk-XXX/file-XXX.parquet)")
    try:
        return pa.concat_tables([pq.read_table(str(p)) for p in paths], promote_options="default")
    except (pa.ArrowInvalid, OSError) as exc:
        raise HannesError(f"{what} parquet files in {folder} cannot be read: {exc}") from exc


def _read_tasks(root: Path) -> list[str]:
    import pyarrow.parquet as pq

    path = root / TASKS_PATH
    if not path.is_file():
        return []
    table = pq.read_table(str(path))
    names = next((c for c in ("task", "__index_level_0__") if c in table.column_names), None)
    if names is None or "task_index" not in table.column_names:
        raise HannesError(f"{path} needs a task_index column and the task strings")
    tasks = dict(zip(table["task_index"].to_pylist(), table[names].to_pylist(), strict=True))
    return [tasks.get(i, "") for i in range(max(tasks, default=-1) + 1)]


def _vector_order(feature: dict, names: list[str], key: str) -> list[int]:
    """Column of each of our DoFs in a LeRobot vector feature (by name where it names them)."""
    shape = list(feature.get("shape") or [])
    if shape != [len(names)]:
        raise HannesError(
            f"feature {key} has shape {shape}; this project needs [{len(names)}] "
            f"({', '.join(names)})"
        )
    given = feature.get("names")
    if isinstance(given, dict):  # older LeRobot: {"motors": [...]}
        given = next(iter(given.values()), None)
    if isinstance(given, list) and sorted(map(str, given)) == sorted(names):
        return [given.index(n) for n in names]
    return list(range(len(names)))


@dataclass
class ImportSummary:
    path: Path
    episodes: int
    frames: int
    resized: bool
    notes: list[str] = field(default_factory=list)

    def line(self) -> str:
        return f"wrote store {self.path}: {self.episodes} episodes, {self.frames} steps" + "".join(
            f"\nnote: {n}" for n in self.notes
        )


def import_lerobot(
    src_dir: str | Path,
    out_store: str | Path,
    *,
    scenario: str | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> ImportSummary:
    """Build a store from a LeRobot v3.0 dataset whose features are this project's (palm
    camera, 2-d state, 3-d action). Labels come from the `hannes_label` column when present,
    else from the task sentence, else from `scenario` (a user-facing scenario name)."""
    require_extra("interop", "dataset import-lerobot")
    root = Path(src_dir)
    info = _read_json(root / INFO_PATH)
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise HannesError(
            f"{root} is a LeRobot {version or 'unversioned'} dataset; this importer reads v3.x "
            "(convert with LeRobot's convert_dataset_v21_to_v30 first)"
        )
    fps = info.get("fps")
    if not isinstance(fps, (int, float)) or abs(fps - CONTROL_RATE_HZ) > 1e-6:
        raise HannesError(
            f"{root} runs at {fps} fps; stores hold steps at the {CONTROL_RATE_HZ:g} Hz control "
            "rate (resample the dataset first)"
        )
    if scenario is not None and scenario not in STORED_SCENARIO:
        raise HannesError(f"unknown scenario {scenario!r}; valid: {', '.join(STORED_SCENARIO)}")
    features = info.get("features") or {}
    image_key = _image_feature(features, root)
    state_order = _vector_order(features.get(STATE_FEATURE, {}), STATE_NAMES, STATE_FEATURE)
    action_order = _vector_order(features.get(ACTION_FEATURE, {}), ACTION_NAMES, ACTION_FEATURE)
    episodes = _read_tables(root / "meta" / "episodes", "episode metadata").to_pylist()
    episodes.sort(key=lambda row: row["episode_index"])
    columns = [STATE_FEATURE, ACTION_FEATURE, "episode_index", "frame_index", "task_index"]
    is_video = features[image_key].get("dtype") == "video"
    if not is_video:
        columns.append(image_key)
    frames = _read_tables(root / "data", "frame data")
    missing = [c for c in columns if c not in frames.column_names]
    if missing:
        raise HannesError(f"{root}/data lacks column(s) {', '.join(missing)}")
    frames = frames.select(columns)
    tasks = _read_tasks(root)

    episode_col = frames["episode_index"].to_numpy()
    order = np.lexsort((frames["frame_index"].to_numpy(), episode_col))
    starts = {}
    sorted_episodes = episode_col[order]
    bounds = np.flatnonzero(np.diff(sorted_episodes)) + 1
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(order)], strict=True):
        if hi > lo:
            starts[int(sorted_episodes[lo])] = order[lo:hi]
    state = _vectors(frames[STATE_FEATURE], len(STATE_NAMES), STATE_FEATURE)
    action = _vectors(frames[ACTION_FEATURE], len(ACTION_NAMES), ACTION_FEATURE)

    video_path = info.get("video_path") or VIDEO_PATH
    cursors: dict[Path, _VideoCursor] = {}
    notes: set[str] = set()
    total = 0
    out = Path(out_store)
    try:
        with building_store(out, overwrite=overwrite) as writer:
            for ep in tqdm(episodes, desc="import", unit="ep", disable=not progress):
                e = int(ep["episode_index"])
                rows = starts.get(e)
                if rows is None or len(rows) == 0:
                    raise HannesError(f"episode {e} has no frames in {root}/data")
                if ep.get("length") is not None and int(ep["length"]) != len(rows):
                    raise HannesError(
                        f"episode {e}: metadata says {ep['length']} frames, data has {len(rows)}"
                    )
                if is_video:
                    images = _episode_video(root, video_path, image_key, ep, len(rows), cursors)
                else:
                    images = _episode_images(frames[image_key], rows)
                if images.shape[1:] != IMAGE_SHAPE:
                    notes.add(
                        f"palm frames of {images.shape[2]}x{images.shape[1]} were resized to "
                        f"the store's {CAMERA.policy_width}x{CAMERA.policy_height}"
                    )
                    images = _resize(images)
                s, a = state[rows][:, state_order], action[rows][:, action_order]
                arrays = {IMAGE_KEY: images}
                arrays.update({k: s[:, i : i + 1] for i, k in enumerate(ENCODER_KEYS)})
                arrays.update({k: a[:, i : i + 1] for i, k in enumerate(ACTION_KEYS)})
                task_index = int(frames["task_index"][int(rows[0])].as_py())
                label = _label(ep, tasks, task_index, scenario, e)
                writer.append(arrays, label)
                total += len(rows)
            writer.annotate("imported_from", {"format": f"lerobot {version}", "path": str(root)})
    finally:
        for cursor in cursors.values():
            cursor.close()
    return ImportSummary(out, len(episodes), total, bool(notes), sorted(notes))


def _vectors(column, width: int, key: str) -> np.ndarray:
    values = column.combine_chunks()
    if values.null_count:
        raise HannesError(f"{key} has missing values")
    flat = np.asarray(values.flatten().to_numpy(zero_copy_only=False), dtype=np.float32)
    if flat.size != len(values) * width:
        raise HannesError(f"{key} rows must each hold {width} values")
    return flat.reshape(len(values), width)


def _image_feature(features: dict, root: Path) -> str:
    if IMAGE_FEATURE in features:
        return IMAGE_FEATURE
    images = [k for k, f in features.items() if f.get("dtype") in ("video", "image")]
    if len(images) != 1:
        raise HannesError(
            f"{root} has {len(images)} camera features ({', '.join(images) or 'none'}); "
            f"a store holds one palm camera: name it {IMAGE_FEATURE}"
        )
    return images[0]


def _episode_video(root, video_path, key, ep, length, cursors) -> np.ndarray:
    try:
        chunk = int(ep[f"videos/{key}/chunk_index"])
        file = int(ep[f"videos/{key}/file_index"])
        t0 = float(ep[f"videos/{key}/from_timestamp"])
    except (KeyError, TypeError) as exc:
        raise HannesError(
            f"episode {ep['episode_index']} lacks the video location of {key}: {exc}"
        ) from exc
    path = root / video_path.format(video_key=key, chunk_index=chunk, file_index=file)
    cursor = cursors.get(path)
    if cursor is None:
        cursor = cursors[path] = _VideoCursor(path, FPS)
    return cursor.read(round(t0 * FPS), length)


def _episode_images(column, rows: np.ndarray) -> np.ndarray:
    images = []
    for i in rows:
        value = column[int(i)].as_py()
        data = value.get("bytes") if isinstance(value, dict) else None
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        if image is None:
            raise HannesError(f"frame {int(i)} holds no decodable image")
        images.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    return np.stack(images)


def _resize(images: np.ndarray) -> np.ndarray:
    h, w = IMAGE_SHAPE[:2]
    shrink = images.shape[1] * images.shape[2] > h * w
    method = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return np.stack([cv2.resize(img, (w, h), interpolation=method) for img in images])


def _label(ep: dict, tasks: list[str], task_index: int, scenario: str | None, e: int) -> dict:
    if ep.get(LABEL_COLUMN):
        try:
            label = json.loads(ep[LABEL_COLUMN])
        except json.JSONDecodeError as exc:
            raise HannesError(f"episode {e}: {LABEL_COLUMN} is not JSON: {exc}") from exc
        if isinstance(label, dict):
            return label
    task = tasks[task_index] if 0 <= task_index < len(tasks) else None
    if task is None and ep.get("tasks"):
        task = ep["tasks"][0]
    label = label_of_task(task) if task else None
    if scenario is not None:
        label = {**(label or {}), "scenario": STORED_SCENARIO[scenario]}
    if label is None:
        raise HannesError(
            f"episode {e}: task {task!r} names no scenario; pass --scenario "
            f"({', '.join(STORED_SCENARIO)})"
        )
    label.update({"source": "lerobot", "lerobot_episode": e})
    if task:
        label["task"] = task
    return label


# ------------------------------------------------------------------------------------------ CLI


def register(sub) -> None:
    """Add `hannes dataset export-lerobot` and `import-lerobot` to the dataset subcommands."""
    p = sub.add_parser("export-lerobot", help="write a store as a LeRobot v3.0 dataset")
    p.add_argument("store")
    p.add_argument("out_dir", help="dataset folder to create")
    p.add_argument(
        "--codec",
        choices=sorted(CODECS),
        default=DEFAULT_CODEC,
        help="palm video codec: h264 (default) or av1, both lossy; lossless gives back every "
        "pixel (RGB H.264 at qp 0)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT_DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("import-lerobot", help="build a store from a LeRobot v3.0 dataset")
    p.add_argument("dir", help="LeRobot dataset folder (meta/info.json, data/, videos/)")
    p.add_argument("--out", required=True, help="dataset store to create")
    p.add_argument(
        "--scenario",
        choices=sorted(STORED_SCENARIO),
        help="scenario of episodes whose task names none",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_import)


def _cmd_export(args) -> int:
    summary = export_lerobot(
        args.store,
        args.out_dir,
        codec=args.codec,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    print(summary.line())
    return 0


def _cmd_import(args) -> int:
    summary = import_lerobot(
        args.dir,
        args.out,
        scenario=args.scenario,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    print(summary.line())
    return 0
