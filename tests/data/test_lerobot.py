"""LeRobot v3.0 export and import: the layout, and round trips that give back the store."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pytest.importorskip("av")
import pyarrow.parquet as pq  # noqa: E402

from hannes_imitation.cli import main  # noqa: E402
from hannes_imitation.data import lerobot_export  # noqa: E402
from hannes_imitation.data.lerobot import (  # noqa: E402
    ACTION_FEATURE,
    ACTION_NAMES,
    IMAGE_FEATURE,
    LABEL_COLUMN,
    STATE_FEATURE,
    label_of_task,
    task_of_label,
)
from hannes_imitation.data.lerobot_export import export_lerobot  # noqa: E402
from hannes_imitation.data.lerobot_import import import_lerobot  # noqa: E402
from hannes_imitation.data.schema import ACTION_KEYS, ENCODER_KEYS, IMAGE_SHAPE  # noqa: E402
from hannes_imitation.data.store import DatasetStore, StoreWriter  # noqa: E402
from hannes_imitation.errors import HannesError  # noqa: E402
from hannes_imitation.extras import EXTRA_MODULES  # noqa: E402

from helpers.tiny_store import write_tiny_store  # noqa: E402

LENGTHS = [20, 25, 9, 30]


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("lerobot") / "store.zarr"
    return write_tiny_store(path, n_episodes=len(LENGTHS), lengths=LENGTHS)


@pytest.fixture(scope="module")
def lossless(store, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "lossless"
    export_lerobot(store, out, codec="lossless")
    return out


def assert_same(a: Path, b: Path, image_tolerance: float | None = None) -> None:
    src, back = DatasetStore(a), DatasetStore(b)
    assert back.labels == src.labels
    assert list(back.episode_lengths) == list(src.episode_lengths)
    for e in range(src.n_episodes):
        x, y = src.episode(e), back.episode(e)
        for key in x:
            if key == "image_in_hand" and image_tolerance is not None:
                error = np.abs(x[key].astype(int) - y[key].astype(int))
                assert error.mean() < image_tolerance and error.max() <= 4 * image_tolerance
            else:
                np.testing.assert_array_equal(y[key], x[key], err_msg=f"episode {e} {key}")


def test_layout(store, lossless):
    info = json.loads((lossless / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert (info["total_episodes"], info["total_frames"]) == (len(LENGTHS), sum(LENGTHS))
    features = info["features"]
    assert features[STATE_FEATURE]["names"] == ["hand", "wrist_FE"]
    assert features[ACTION_FEATURE]["names"] == ["hand", "wrist_FE", "wrist_PS"]
    assert features[IMAGE_FEATURE]["dtype"] == "video"
    assert features[IMAGE_FEATURE]["shape"] == [96, 128, 3]
    assert features[IMAGE_FEATURE]["info"]["video.fps"] == 20
    assert (lossless / "data/chunk-000/file-000.parquet").is_file()
    assert (lossless / f"videos/{IMAGE_FEATURE}/chunk-000/file-000.mp4").is_file()

    stats = json.loads((lossless / "meta/stats.json").read_text())
    assert np.array(stats[IMAGE_FEATURE]["mean"]).shape == (3, 1, 1)
    assert stats[ACTION_FEATURE]["count"] == [sum(LENGTHS)]
    src = DatasetStore(store)
    hand = src.read("ref_move_hand", 0, src.n_steps)
    assert stats[ACTION_FEATURE]["max"][0] == pytest.approx(float(hand.max()))
    pixels = src.read("image_in_hand", 0, src.n_steps).reshape(-1, 3) / 255.0
    np.testing.assert_allclose(np.ravel(stats[IMAGE_FEATURE]["mean"]), pixels.mean(0))
    np.testing.assert_allclose(np.ravel(stats[IMAGE_FEATURE]["std"]), pixels.std(0), atol=1e-9)
    np.testing.assert_allclose(np.ravel(stats[IMAGE_FEATURE]["max"]), pixels.max(0))

    tasks = pq.read_table(lossless / "meta/tasks.parquet").to_pylist()
    assert [t["task_index"] for t in tasks] == list(range(len(tasks)))
    assert tasks[0]["task"] == "grasp the obj0 from the table"
    assert tasks[2]["task"] == "take the obj2 handed over by a person"

    episodes = pq.read_table(lossless / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["length"] for e in episodes] == LENGTHS
    assert episodes[1]["dataset_from_index"] == LENGTHS[0]
    assert episodes[1][f"videos/{IMAGE_FEATURE}/from_timestamp"] == pytest.approx(LENGTHS[0] / 20)
    assert json.loads(episodes[3][LABEL_COLUMN]) == src.labels[3]

    frames = pq.read_table(lossless / "data/chunk-000/file-000.parquet")
    assert frames.schema.field(STATE_FEATURE).type == pa.list_(pa.float32(), 2)
    assert frames.schema.field(ACTION_FEATURE).type == pa.list_(pa.float32(), 3)
    assert frames["index"].to_pylist() == list(range(sum(LENGTHS)))
    assert frames["timestamp"].to_pylist()[:3] == pytest.approx([0.0, 0.05, 0.1])


def test_lossless_round_trip_is_exact(store, lossless, tmp_path):
    back = import_lerobot(lossless, tmp_path / "back.zarr")
    assert (back.episodes, back.frames) == (len(LENGTHS), sum(LENGTHS))
    assert_same(store, tmp_path / "back.zarr")


def test_lossy_round_trip_through_the_cli(store, tmp_path, capsys):
    out = tmp_path / "lerobot"
    assert main(["dataset", "export-lerobot", str(store), str(out), "--quiet"]) == 0
    assert "h264" in capsys.readouterr().out
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"][IMAGE_FEATURE]["info"]["video.codec"] == "h264"
    assert main(["dataset", "import-lerobot", str(out), "--out", str(tmp_path / "b.zarr")]) == 0
    assert_same(store, tmp_path / "b.zarr", image_tolerance=2.0)
    # An existing output is refused unless replaced on purpose.
    assert main(["dataset", "export-lerobot", str(store), str(out), "--quiet"]) == 2
    assert main(["dataset", "export-lerobot", str(store), str(out), "--overwrite", "--quiet"]) == 0


def test_missing_interop_packages_give_a_clear_message(store, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(EXTRA_MODULES, "interop", ("pyarrow", "no_such_module_xyz"))
    assert main(["dataset", "export-lerobot", str(store), str(tmp_path / "out"), "--quiet"]) == 2
    assert "needs the interop extra (no_such_module_xyz missing)" in capsys.readouterr().err


def test_many_files_and_labels_from_tasks(store, tmp_path, monkeypatch):
    monkeypatch.setattr(lerobot_export, "VIDEO_FILE_SIZE_MB", 1e-9)  # a new file for every episode
    monkeypatch.setattr(lerobot_export, "DATA_FILE_SIZE_MB", 1e-9)
    out = tmp_path / "split"
    summary = export_lerobot(store, out, codec="lossless")
    assert summary.video_files == summary.data_files == len(LENGTHS)
    assert_same(store, import_lerobot(out, tmp_path / "a.zarr").path)

    # Without our label column, labels come from the task sentences.
    path = out / "meta/episodes/chunk-000/file-000.parquet"
    pq.write_table(pq.read_table(path).drop_columns([LABEL_COLUMN]), path)
    back = DatasetStore(import_lerobot(out, tmp_path / "b.zarr").path)
    src = DatasetStore(store)
    for a, b in zip(src.labels, back.labels, strict=True):
        assert (b["scenario"], b["object"], b["source"]) == (a["scenario"], a["object"], "lerobot")


def test_import_reads_image_features(store, lossless, tmp_path):
    """Frames stored in the parquet table as PNG (LeRobot's `image` dtype) instead of video."""
    out = tmp_path / "images"
    shutil.copytree(lossless, out)
    shutil.rmtree(out / "videos")
    src = DatasetStore(store)
    frames = src.read("image_in_hand", 0, src.n_steps)
    pngs = [cv2.imencode(".png", cv2.cvtColor(f, cv2.COLOR_RGB2BGR))[1].tobytes() for f in frames]
    column = pa.array(
        [{"bytes": b, "path": None} for b in pngs],
        type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
    )
    data = out / "data/chunk-000/file-000.parquet"
    pq.write_table(pq.read_table(data).append_column(IMAGE_FEATURE, column), data)
    info = json.loads((out / "meta/info.json").read_text())
    info["features"][IMAGE_FEATURE] = {"dtype": "image", "shape": [96, 128, 3], "names": None}
    (out / "meta/info.json").write_text(json.dumps(info))
    assert_same(store, import_lerobot(out, tmp_path / "back.zarr").path)


def test_task_sentences_round_trip():
    for label in ({"scenario": "table", "object": "013_apple"}, {"scenario": "-"}):
        assert label_of_task(task_of_label(label)) == label
    assert label_of_task("pick up the cube") is None


def test_bad_inputs(store, lossless, tmp_path):
    with pytest.raises(HannesError, match="not a LeRobot dataset"):
        import_lerobot(tmp_path, tmp_path / "x.zarr")
    old = tmp_path / "old"
    (old / "meta").mkdir(parents=True)
    (old / "meta/info.json").write_text(json.dumps({"codebase_version": "v2.1", "fps": 20}))
    assert main(["dataset", "import-lerobot", str(old), "--out", str(tmp_path / "y.zarr")]) == 2
    with pytest.raises(HannesError, match="unknown codec"):
        export_lerobot(store, tmp_path / "z", codec="mpeg2")
    # A dataset whose tasks name no scenario needs --scenario.
    foreign = tmp_path / "foreign"
    export_lerobot(store, foreign, codec="lossless")
    path = foreign / "meta/episodes/chunk-000/file-000.parquet"
    pq.write_table(pq.read_table(path).drop_columns([LABEL_COLUMN]), path)
    table = pq.read_table(foreign / "meta/tasks.parquet")
    renamed = table.set_column(1, "task", pa.array(["pick"] * len(table)))
    pq.write_table(renamed, foreign / "meta/tasks.parquet")
    with pytest.raises(HannesError, match="--scenario"):
        import_lerobot(foreign, tmp_path / "f.zarr")
    back = DatasetStore(import_lerobot(foreign, tmp_path / "f.zarr", scenario="shelf").path)
    assert {label["scenario"] for label in back.labels} == {"shelf"}


# ------------------------------------------------------------------------------------------------
# LeRobot itself (0.4.4, in .venv-lerobot: scripts/setup.sh) reads our exports and writes datasets
# that import here. tests/helpers/lerobot_checks.py runs there, once, with every job of this
# module; each test below checks what its job read. CI sets HANNES_REQUIRE_LEROBOT=1: a missing
# environment fails there instead of skipping.

ROOT = Path(__file__).resolve().parents[2]
SCENE_LENGTHS = [12, 7, 15, 9, 11, 6, 8, 10, 5]  # 9 episodes, 83 frames
CODEC_NAMES = ("h264", "av1", "lossless")
#: Windows as the policy reads them: 2 palm frames and encoders up to now, 8 actions from now on.
DELTA_TIMESTAMPS = {
    IMAGE_FEATURE: [-0.05, 0.0],
    STATE_FEATURE: [-0.05, 0.0],
    ACTION_FEATURE: [0.05 * k for k in range(8)],
}
#: Bounds on |read - stored| in grey levels for the lossy videos (H.264, AV1; 4:2:0 chroma) over
#: all pixels and channels of the scene frames, as LeRobot reads them. Measured: mean 2.5-2.6,
#: 99th percentile 17, maximum 146-176 (at the object's saturated edges; see README).
LOSSY_BOUNDS = {"mean": 3.5, "p99": 24.0, "max": 200.0}
#: Action names of the dataset LeRobot writes: not our order, so the import must reorder.
THEIR_ACTION_NAMES = ["wrist_PS", "hand", "wrist_FE"]


def scene_episode(index: int, length: int) -> tuple[dict[str, np.ndarray], dict]:
    """Frames with what a palm camera sees: a smooth background, a table edge, and a saturated
    object with sharp edges that grows and moves as the hand approaches; the hardest case for
    4:2:0 video."""
    h, w = IMAGE_SHAPE[:2]
    rng = np.random.default_rng(index)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([60 + 80 * yy / h, 70 + 60 * xx / w, 90 + 40 * (yy + xx) / (h + w)], -1)
    colour = np.array([[200, 30, 30], [30, 160, 40], [240, 200, 20], [40, 60, 200]])[index % 4]
    images = np.empty((length, h, w, 3), np.uint8)
    for t in range(length):
        frame = base.copy()
        frame[yy > 0.7 * h - 2 * t] *= 0.45  # the table's edge moves up as the hand goes down
        cx, cy, r = 30 + 5 * t + 3 * index, 40 + 2 * t, 10 + t
        frame[(xx - cx) ** 2 + (yy - cy) ** 2 < r**2] = colour
        frame[cy - 2 : cy + 2, max(cx - r, 0) : cx + r] = 250  # a highlight: a thin bright line
        images[t] = np.clip(frame + rng.normal(0, 2, frame.shape), 0, 255).astype(np.uint8)
    t = np.arange(length, dtype=np.float64)
    episode = {
        "image_in_hand": images,
        "ref_move_hand": (5.0 * t + index)[:, None],
        "ref_move_wrist_FE": (50 + 40 * np.sin(t / 3 + index))[:, None],
        "ref_move_wrist_PS": rng.choice([-30.0, 0.0, 30.0], (length, 1)),
        "mes_hand": (3000 + 240 * t + 7 * index).astype(np.int64)[:, None],
        "mes_wrist_FE": (15000 - 100 * t).astype(np.int64)[:, None],
    }
    objects = ("013_apple", "011_banana", "006_mustard_bottle")
    label = {"scenario": ("table", "shelf", "-")[index % 3], "object": objects[index // 3 % 3]}
    return episode, {**label, "source": "scene", "seed": index}


def write_scene_store(path: Path) -> Path:
    with StoreWriter.create(path) as writer:
        for i, length in enumerate(SCENE_LENGTHS):
            writer.append(*scene_episode(i, length))
    return path


def lossy_error(read: np.ndarray, stored: np.ndarray) -> dict[str, float]:
    error = np.abs(read.astype(np.int16) - stored.astype(np.int16))
    return {
        "mean": float(error.mean()),
        "p99": float(np.percentile(error, 99)),
        "max": float(error.max()),
    }


def _lerobot_python() -> str:
    default = ROOT / ".venv-lerobot" / "bin" / "python"
    python = os.environ.get("HANNES_LEROBOT_PYTHON", str(default))
    if not Path(python).exists():
        if os.environ.get("HANNES_REQUIRE_LEROBOT"):
            pytest.fail(f"LeRobot interpreter {python} missing: run scripts/setup.sh")
        pytest.skip("no LeRobot interpreter (scripts/setup.sh makes .venv-lerobot)")
    return python


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    return write_scene_store(tmp_path_factory.mktemp("scene") / "scene.zarr")


@pytest.fixture(scope="module")
def theirs_arrays(tmp_path_factory) -> dict[str, np.ndarray]:
    """What LeRobot's writer is given: scene frames, encoders, actions in THEIR_ACTION_NAMES'
    order, one task sentence per episode."""
    episodes = [scene_episode(10 + i, n) for i, n in enumerate((9, 14, 6))]
    order = [ACTION_NAMES.index(n) for n in THEIR_ACTION_NAMES]
    action = np.concatenate([np.hstack([e[k] for k in ACTION_KEYS]) for e, _ in episodes])
    return {
        "images": np.concatenate([e["image_in_hand"] for e, _ in episodes]),
        "state": np.concatenate(
            [np.hstack([e[k] for k in ENCODER_KEYS]) for e, _ in episodes]
        ).astype(np.float32),
        "action": action[:, order].astype(np.float32),
        "action_names": np.array(THEIR_ACTION_NAMES),
        "lengths": np.array([len(e["image_in_hand"]) for e, _ in episodes]),
        "tasks": np.array([task_of_label(label) for _, label in episodes]),
    }


@pytest.fixture(scope="module")
def lerobot_results(scene, theirs_arrays, tmp_path_factory) -> dict[str, tuple]:
    """Exports the scene store three ways, runs every LeRobot job in one process (LeRobot's
    import takes seconds) and returns each job's output; a job that failed fails its test."""
    python = _lerobot_python()
    work = tmp_path_factory.mktemp("lerobot-run")
    jobs = []
    for codec in CODEC_NAMES:
        root = work / codec
        export_lerobot(scene, root, codec=codec)
        read = {"kind": "read", "id": f"read-{codec}", "delta_timestamps": DELTA_TIMESTAMPS}
        jobs.append({**read, "root": str(root)})
        jobs.append({"kind": "metadata", "id": f"metadata-{codec}", "root": str(root)})
    old = work / "v2.1"
    shutil.copytree(work / "lossless", old)
    info = json.loads((old / "meta/info.json").read_text())
    (old / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    jobs.append({"kind": "refused", "id": "refused", "root": str(old), "why": "v2.1"})
    np.savez(work / "theirs.npz", **theirs_arrays)
    for kind in ("video", "image"):
        root = work / f"theirs-{kind}"
        jobs.append(
            {
                "kind": "write",
                "id": f"write-{kind}",
                "root": str(root),
                "arrays": str(work / "theirs.npz"),
                "videos": kind == "video",
            }
        )
    for job in jobs:
        job["out"] = str(work / f"{job['id']}.out")
    (work / "jobs.json").write_text(json.dumps(jobs))
    hf = work / "hf"  # nothing from the user's Hugging Face cache, nothing downloaded
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "HF_HOME": str(hf)}
    env["HF_LEROBOT_HOME"] = str(hf / "lerobot")
    script = Path(__file__).parents[1] / "helpers" / "lerobot_checks.py"
    done = subprocess.run(
        [python, str(script), str(work / "jobs.json"), str(work / "results.json")],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    results = json.loads((work / "results.json").read_text())
    return {j["id"]: (results[j["id"]], Path(j["out"]), Path(j["root"])) for j in jobs}


def _result(lerobot_results, job: str) -> tuple[Path, Path]:
    error, out, root = lerobot_results[job]
    if error is not None:
        pytest.fail(f"LeRobot job {job} failed: {error}")
    return out, root


def _expected(store: Path) -> dict[str, np.ndarray]:
    src = DatasetStore(store)
    n = src.n_steps
    lengths = np.asarray(src.episode_lengths)
    episode = np.repeat(np.arange(len(lengths)), lengths)
    return {
        "images": src.read("image_in_hand", 0, n),
        "state": np.hstack([src.read(k, 0, n) for k in ENCODER_KEYS]).astype(np.float32),
        "action": np.hstack([src.read(k, 0, n) for k in ACTION_KEYS]).astype(np.float32),
        "episode_index": episode,
        "frame_index": np.concatenate([np.arange(n) for n in lengths]),
        "starts": np.repeat(np.cumsum(lengths) - lengths, lengths),
        "ends": np.repeat(np.cumsum(lengths), lengths),
        "tasks": np.array([task_of_label(src.labels[e]) for e in episode]),
    }


def _window(expected: dict, deltas: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Rows each index's window reads (clamped to its episode, as LeRobot does) and the pads."""
    index = np.arange(len(expected["starts"]))[:, None] + np.rint(np.array(deltas) * 20).astype(int)
    starts, ends = expected["starts"][:, None], expected["ends"][:, None]
    return np.clip(index, starts, ends - 1), (index < starts) | (index >= ends)


@pytest.mark.parametrize("codec", CODEC_NAMES)
def test_lerobot_reads_every_frame_of_each_export(codec, scene, lerobot_results):
    out, _ = _result(lerobot_results, f"read-{codec}")
    got, want = np.load(out), _expected(scene)
    n = sum(SCENE_LENGTHS)
    assert (int(got["num_episodes"]), int(got["num_frames"]), int(got["fps"])) == (9, n, 20)
    np.testing.assert_array_equal(got["index"], np.arange(n))
    for key in ("episode_index", "frame_index", "state", "action"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    np.testing.assert_allclose(got["timestamp"], want["frame_index"] / 20, atol=1e-6)
    assert got["task"].tolist() == want["tasks"].tolist()
    if codec == "lossless":
        np.testing.assert_array_equal(got["images"], want["images"])
    else:
        error = lossy_error(got["images"], want["images"])
        print(f"{codec} read by LeRobot: |error| {error}")
        assert all(error[k] <= LOSSY_BOUNDS[k] for k in LOSSY_BOUNDS), error
        assert error["mean"] > 0  # lossy: a reader that gave back the store's frames is wrong


@pytest.mark.parametrize("codec", CODEC_NAMES)
def test_lerobot_reads_windows_with_delta_timestamps(codec, scene, lerobot_results):
    out, _ = _result(lerobot_results, f"read-{codec}")
    got, want = np.load(out), _expected(scene)
    # The frames of a window are the frames read one by one: lossless ones the store's.
    frames = want["images"] if codec == "lossless" else got["images"]
    rows, pads = _window(want, DELTA_TIMESTAMPS[IMAGE_FEATURE])
    np.testing.assert_array_equal(got["window_images"], frames[rows])
    np.testing.assert_array_equal(got["pad_images"], pads)
    for key, feature in (("state", STATE_FEATURE), ("action", ACTION_FEATURE)):
        rows, pads = _window(want, DELTA_TIMESTAMPS[feature])
        np.testing.assert_array_equal(got[f"window_{key}"], want[key][rows], err_msg=key)
        np.testing.assert_array_equal(got[f"pad_{key}"], pads, err_msg=key)
    assert got["pad_action"].any() and got["pad_images"].any()  # episode ends were reached


@pytest.mark.parametrize("codec", CODEC_NAMES)
def test_lerobot_validates_the_metadata(codec, scene, lerobot_results):
    """info.json, stats.json, tasks and episodes as LeRobot loads and checks them (the checks
    are in tests/helpers/lerobot_checks.py: metadata)."""
    out, _ = _result(lerobot_results, f"metadata-{codec}")
    src = DatasetStore(scene)
    tasks = list(dict.fromkeys(task_of_label(label) for label in src.labels))
    assert json.loads(out.read_text())["tasks"] == tasks  # pandas' index: the task strings


def test_lerobot_refuses_an_older_format_version(lerobot_results):
    """The version check above is LeRobot's: it refuses a v2.1 info.json."""
    out, _ = _result(lerobot_results, "refused")
    assert out.read_text() == "BackwardCompatibilityError"


@pytest.mark.parametrize("kind", ["video", "image"])
def test_a_dataset_lerobot_wrote_imports(kind, theirs_arrays, lerobot_results, tmp_path, capsys):
    """LeRobotDataset.create / add_frame / save_episode / finalize, imported with the CLI: the
    same actions (reordered by name), encoders and episodes; the frames exact where LeRobot
    stored images, within the lossy bound where it encoded its default AV1 video."""
    _, root = _result(lerobot_results, f"write-{kind}")
    info = json.loads((root / "meta/info.json").read_text())
    assert info["features"][IMAGE_FEATURE]["dtype"] == kind
    assert info["features"][ACTION_FEATURE]["names"] == THEIR_ACTION_NAMES
    out = tmp_path / "theirs.zarr"
    assert main(["dataset", "import-lerobot", str(root), "--out", str(out), "--quiet"]) == 0
    assert "3 episodes" in capsys.readouterr().out
    back, arrays = DatasetStore(out), theirs_arrays
    assert list(back.episode_lengths) == arrays["lengths"].tolist()
    n = back.n_steps
    action = np.hstack([back.read(k, 0, n) for k in ACTION_KEYS])
    order = [THEIR_ACTION_NAMES.index(name) for name in ACTION_NAMES]
    np.testing.assert_array_equal(action, arrays["action"][:, order])
    np.testing.assert_array_equal(
        np.hstack([back.read(k, 0, n) for k in ENCODER_KEYS]), arrays["state"]
    )
    assert [task_of_label(label) for label in back.labels] == arrays["tasks"].tolist()
    assert [label["lerobot_episode"] for label in back.labels] == [0, 1, 2]
    images = back.read("image_in_hand", 0, n)
    if kind == "image":
        np.testing.assert_array_equal(images, arrays["images"])
    else:
        error = lossy_error(images, arrays["images"])
        print(f"LeRobot's own video (AV1) imported: |error| {error}")
        assert all(error[k] <= LOSSY_BOUNDS[k] for k in LOSSY_BOUNDS), error
