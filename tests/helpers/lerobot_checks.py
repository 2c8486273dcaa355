"""LeRobot's side of the compatibility tests; runs only in .venv-lerobot (scripts/setup.sh).

`python lerobot_checks.py JOBS.json RESULTS.json` runs each job of the list with LeRobot's own
code and writes what it read to the job's `out`; RESULTS.json says for each job why it failed
(a check that does not hold raises), or null. tests/test_lerobot.py writes the jobs, runs this
once and compares the arrays with the store they came from. Jobs:

- read: open a dataset with LeRobotDataset (torchcodec decoding) and read every frame, then every
  frame again as a window given by `delta_timestamps`.
- metadata: LeRobotDatasetMetadata's loading (which checks the format version), then info.json,
  stats.json, tasks and episodes against what LeRobot's code makes of them.
- refused: a dataset LeRobotDatasetMetadata must refuse as of an incompatible format version.
- write: a dataset made by LeRobotDataset.create / add_frame / save_episode / finalize from the
  arrays of an .npz.
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from pathlib import Path

import numpy as np
import torch
from lerobot.configs.types import FeatureType
from lerobot.datasets.backward_compatibility import BackwardCompatibilityError
from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats
from lerobot.datasets.lerobot_dataset import (
    CODEBASE_VERSION,
    LeRobotDataset,
    LeRobotDatasetMetadata,
)
from lerobot.datasets.utils import (
    EPISODES_DIR,
    dataset_to_policy_features,
    get_hf_features_from_features,
    load_nested_dataset,
    unflatten_dict,
)

REPO_ID = "local/hannes"  # a dataset on disk: nothing is downloaded (HF_HUB_OFFLINE is set)
IMAGE = "observation.images.palm"
STATE = "observation.state"
ACTION = "action"
VIDEO_BACKEND = "torchcodec"


def _uint8(images: torch.Tensor) -> np.ndarray:
    """LeRobot's (..., 3, H, W) floats in [0, 1] as (..., H, W, 3) uint8."""
    array = images.numpy()
    return np.clip(np.rint(np.moveaxis(array, -3, -1) * 255), 0, 255).astype(np.uint8)


def read(job: dict) -> None:
    dataset = LeRobotDataset(REPO_ID, root=job["root"], video_backend=VIDEO_BACKEND)
    items = [dataset[i] for i in range(len(dataset))]
    out = {
        "num_episodes": np.array(dataset.num_episodes),
        "num_frames": np.array(dataset.num_frames),
        "fps": np.array(dataset.fps),
        "images": _uint8(torch.stack([it[IMAGE] for it in items])),
        "state": torch.stack([it[STATE] for it in items]).numpy(),
        "action": torch.stack([it[ACTION] for it in items]).numpy(),
        "episode_index": np.array([int(it["episode_index"]) for it in items]),
        "frame_index": np.array([int(it["frame_index"]) for it in items]),
        "index": np.array([int(it["index"]) for it in items]),
        "timestamp": np.array([float(it["timestamp"]) for it in items]),
        "task": np.array([it["task"] for it in items]),
    }
    deltas = {key: [float(d) for d in value] for key, value in job["delta_timestamps"].items()}
    windows = LeRobotDataset(
        REPO_ID, root=job["root"], delta_timestamps=deltas, video_backend=VIDEO_BACKEND
    )
    items = [windows[i] for i in range(len(windows))]
    out["window_images"] = _uint8(torch.stack([it[IMAGE] for it in items]))
    for key, name in ((STATE, "window_state"), (ACTION, "window_action")):
        out[name] = torch.stack([it[key] for it in items]).numpy()
    for key, name in ((IMAGE, "pad_images"), (STATE, "pad_state"), (ACTION, "pad_action")):
        out[name] = torch.stack([it[f"{key}_is_pad"] for it in items]).numpy()
    with open(job["out"], "wb") as file:  # the name as given (np.savez would add .npz)
        np.savez(file, **out)


def _close(a, b, what: str, atol: float = 1e-6, rtol: float = 1e-6) -> None:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or not np.allclose(a, b, rtol=rtol, atol=atol):
        raise AssertionError(f"{what}: {a.tolist()} != {b.tolist()}")


def metadata(job: dict) -> None:
    meta = LeRobotDatasetMetadata(REPO_ID, root=job["root"])  # checks the format version
    if meta._version.major != 3 or meta.info["codebase_version"] != CODEBASE_VERSION:
        raise AssertionError(f"codebase_version {meta.info['codebase_version']}")
    features = meta.features
    get_hf_features_from_features(features)  # every feature has a dtype LeRobot can load
    kinds = {key: f.type for key, f in dataset_to_policy_features(features).items()}
    expected = {IMAGE: FeatureType.VISUAL, STATE: FeatureType.STATE, ACTION: FeatureType.ACTION}
    if kinds != expected:
        raise AssertionError(f"policy features {kinds}")
    if meta.video_keys != [IMAGE] or meta.camera_keys != [IMAGE]:
        raise AssertionError(f"video keys {meta.video_keys}")

    # Tasks: LeRobot's table indexed by task string; every episode's tasks are in it.
    tasks = meta.tasks
    if list(tasks["task_index"]) != list(range(meta.total_tasks)):
        raise AssertionError(f"task_index column {list(tasks['task_index'])}")
    episodes = meta.episodes
    if len(episodes) != meta.total_episodes:
        raise AssertionError(f"{len(episodes)} episode rows, info says {meta.total_episodes}")
    start = 0
    fps = meta.fps
    for e in range(meta.total_episodes):
        ep = episodes[e]
        if ep["episode_index"] != e or ep["dataset_from_index"] != start:
            raise AssertionError(f"episode {e}: index {ep['episode_index']} from {start}")
        length = ep["length"]
        if ep["dataset_to_index"] - ep["dataset_from_index"] != length:
            raise AssertionError(f"episode {e}: from/to index and length {length} disagree")
        for task in ep["tasks"]:
            if meta.get_task_index(task) is None:
                raise AssertionError(f"episode {e}: task {task!r} not in tasks.parquet")
        t0 = ep[f"videos/{IMAGE}/from_timestamp"]
        t1 = ep[f"videos/{IMAGE}/to_timestamp"]
        _close(t1 - t0, length / fps, f"episode {e} video span")
        for path in (meta.get_data_file_path(e), meta.get_video_file_path(e, IMAGE)):
            if not (Path(job["root"]) / path).is_file():
                raise AssertionError(f"episode {e}: {path} missing")
        start += length
    if start != meta.total_frames:
        raise AssertionError(f"episodes hold {start} frames, info says {meta.total_frames}")

    # stats.json: LeRobot's aggregation of the episode stats (the episode table's stats/ columns,
    # which load_episodes leaves out) gives it back, and LeRobot's own statistics of the frame
    # table give each episode's state and action stats.
    per_episode = []
    for row in load_nested_dataset(Path(job["root"]) / EPISODES_DIR):
        flat = {k: np.asarray(v) for k, v in row.items() if k.startswith("stats/")}
        per_episode.append(unflatten_dict(flat)["stats"])
    if len(per_episode) != meta.total_episodes:
        raise AssertionError(f"{len(per_episode)} episode stats rows")
    total = aggregate_stats(per_episode)
    for key in (IMAGE, STATE, ACTION):
        for stat in ("min", "max", "mean", "std", "count"):
            _close(meta.stats[key][stat], total[key][stat], f"stats.json {key} {stat}", atol=1e-5)
    shapes = {key: np.shape(meta.stats[key]["mean"]) for key in (IMAGE, STATE, ACTION)}
    if shapes != {IMAGE: (3, 1, 1), STATE: (2,), ACTION: (3,)}:
        raise AssertionError(f"stats shapes {shapes}")
    dataset = LeRobotDataset(REPO_ID, root=job["root"], video_backend=VIDEO_BACKEND)
    table = dataset.hf_dataset.with_format(None)
    vectors = {key: np.asarray(table[key], dtype=np.float32) for key in (STATE, ACTION)}
    episode_of = np.asarray(table["episode_index"])
    vector_features = {key: features[key] for key in (STATE, ACTION)}
    for e, stats in enumerate(per_episode):
        rows = episode_of == e
        computed = compute_episode_stats({k: v[rows] for k, v in vectors.items()}, vector_features)
        for key in (STATE, ACTION):
            for stat in ("min", "max", "mean", "std", "count"):
                # LeRobot sums in float32: its std of encoder ticks (~1e4) is good to ~1e-5.
                what = f"episode {e} {key} {stat}"
                _close(stats[key][stat], computed[key][stat], what, atol=1e-4, rtol=1e-4)
    Path(job["out"]).write_text(json.dumps({"tasks": list(tasks.index)}))


def refused(job: dict) -> None:
    try:
        LeRobotDatasetMetadata(REPO_ID, root=job["root"])
    except BackwardCompatibilityError as exc:
        Path(job["out"]).write_text(type(exc).__name__)
        return
    raise AssertionError(f"LeRobot opened {job['root']} ({job['why']})")


def write(job: dict) -> None:
    data = np.load(job["arrays"])
    images, state, action = data["images"], data["state"], data["action"]
    action_names = [str(n) for n in data["action_names"]]
    features = {
        IMAGE: {
            "dtype": "video" if job["videos"] else "image",
            "shape": tuple(images.shape[1:]),
            "names": ["height", "width", "channels"],
        },
        STATE: {"dtype": "float32", "shape": (2,), "names": ["hand", "wrist_FE"]},
        ACTION: {"dtype": "float32", "shape": (3,), "names": action_names},
    }
    dataset = LeRobotDataset.create(
        REPO_ID,
        fps=20,
        features=features,
        root=job["root"],
        robot_type="hannes",
        use_videos=job["videos"],
    )
    start = 0
    for length, task in zip(data["lengths"], data["tasks"], strict=True):
        for i in range(start, start + int(length)):
            frame = {IMAGE: images[i], STATE: state[i], ACTION: action[i], "task": str(task)}
            dataset.add_frame(frame)
        dataset.save_episode()
        start += int(length)
    dataset.finalize()


JOBS = {"read": read, "metadata": metadata, "refused": refused, "write": write}


def main(jobs_path: str, results_path: str) -> None:
    """Runs every job; results_path gets {job id: null, or why it failed}."""
    if not os.environ.get("HF_HUB_OFFLINE"):
        raise SystemExit("run with HF_HUB_OFFLINE=1: these checks never download")
    results = {}
    for job in json.loads(Path(jobs_path).read_text()):
        try:
            JOBS[job["kind"]](job)
            results[job["id"]] = None
        except Exception as exc:
            results[job["id"]] = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=-4)}"
    Path(results_path).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main(*sys.argv[1:])
