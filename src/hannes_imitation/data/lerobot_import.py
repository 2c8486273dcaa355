"""Import a LeRobot v3.0 dataset (the layout: `data.lerobot`) into a dataset store: the
features matched by name, the palm video decoded and resized, labels from `hannes_label`, the
task sentence or a given scenario."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..device import CAMERA, CONTROL_RATE_HZ
from ..errors import HannesError
from ..extras import require_extra
from ..tasks import STORED_SCENARIO
from .lerobot import (
    ACTION_FEATURE,
    ACTION_NAMES,
    FPS,
    IMAGE_FEATURE,
    INFO_PATH,
    LABEL_COLUMN,
    STATE_FEATURE,
    STATE_NAMES,
    TASKS_PATH,
    VIDEO_PATH,
    label_of_task,
)
from .schema import ACTION_KEYS, ENCODER_KEYS, IMAGE_KEY, IMAGE_SHAPE
from .store import building_store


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
