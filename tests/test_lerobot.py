"""LeRobot v3.0 export and import: the layout, and round trips that give back the store."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pytest.importorskip("av")
import pyarrow.parquet as pq  # noqa: E402

from hannes_imitation.cli import main  # noqa: E402
from hannes_imitation.data import lerobot  # noqa: E402
from hannes_imitation.data.lerobot import (  # noqa: E402
    ACTION_FEATURE,
    IMAGE_FEATURE,
    LABEL_COLUMN,
    STATE_FEATURE,
    export_lerobot,
    import_lerobot,
    label_of_task,
    task_of_label,
)
from hannes_imitation.data.store import DatasetStore  # noqa: E402
from hannes_imitation.errors import HannesError  # noqa: E402
from tiny_store import write_tiny_store  # noqa: E402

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


def test_tasks_read_by_pandas_as_lerobot_does(lossless):
    pd = pytest.importorskip("pandas")
    tasks = pd.read_parquet(lossless / "meta/tasks.parquet")
    assert tasks.iloc[1].name == "grasp the obj1 from the shelf"
    assert tasks.loc["grasp the obj1 from the shelf", "task_index"] == 1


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


def test_many_files_and_labels_from_tasks(store, tmp_path, monkeypatch):
    monkeypatch.setattr(lerobot, "VIDEO_FILE_SIZE_MB", 1e-9)  # a new file for every episode
    monkeypatch.setattr(lerobot, "DATA_FILE_SIZE_MB", 1e-9)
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


def test_lerobot_opens_the_export(store, lossless):
    """LeRobot's own dataset class reads the export (only where lerobot is installed)."""
    datasets = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    dataset = datasets.LeRobotDataset("local/hannes", root=lossless)
    assert dataset.num_episodes == len(LENGTHS) and dataset.num_frames == sum(LENGTHS)
    assert dataset.fps == 20
    src = DatasetStore(store)
    first = src.episode(1)
    item = dataset[LENGTHS[0] + 3]  # episode 1, step 3
    assert int(item["episode_index"]) == 1 and int(item["frame_index"]) == 3
    np.testing.assert_allclose(
        item[STATE_FEATURE].numpy(), [first["mes_hand"][3, 0], first["mes_wrist_FE"][3, 0]]
    )
    np.testing.assert_allclose(item[ACTION_FEATURE].numpy()[2], first["ref_move_wrist_PS"][3, 0])
    image = item[IMAGE_FEATURE].numpy()  # (3, H, W) in [0, 1]
    np.testing.assert_allclose(image.transpose(1, 2, 0) * 255, first["image_in_hand"][3], atol=1.0)
    assert item["task"] == task_of_label(src.labels[1])
