"""The visual servo's segmenter: its training frames, training on a tiny set, checkpoints that
round-trip exactly, the CLI, and clear errors."""

import json

import numpy as np
import pytest

from hannes_imitation.baselines.segmentation import (
    BACKGROUND,
    FRAMES_PER_SCENE,
    META_FILE,
    PREVIEW_FILE,
    SIDE,
    TOP,
    WEIGHTS_FILE,
    SegmenterConfig,
    load_segmenter,
    render_training_frames,
    segmentation_metrics,
    train_segmenter,
)
from hannes_imitation.cli import main
from hannes_imitation.device import CAMERA
from hannes_imitation.errors import HannesError
from hannes_imitation.tasks import UNSEEN_OBJECTS

N_FRAMES = 3 * FRAMES_PER_SCENE  # one table scene each of the first three unseen objects


@pytest.fixture(scope="module")
def frames():
    return render_training_frames(N_FRAMES, seed=3)


def test_training_frames_are_policy_frames_labelled_with_the_grasp_type(frames):
    images, labels, scenes = frames
    assert images.shape == (N_FRAMES, *CAMERA.policy_shape) and images.dtype == np.uint8
    assert labels.shape == (N_FRAMES, CAMERA.policy_height, CAMERA.policy_width)
    assert list(np.unique(scenes)) == [0, 1, 2]
    # scene 0 is the mustard bottle (taken from the side), scene 1 the meat can (from the top)
    assert UNSEEN_OBJECTS[:2] == ("006_mustard_bottle", "010_potted_meat_can")
    assert set(np.unique(labels[scenes == 0])) <= {BACKGROUND, SIDE}
    assert set(np.unique(labels[scenes == 1])) <= {BACKGROUND, TOP}
    shown = (labels != BACKGROUND).mean(axis=(1, 2))
    assert (shown > 0.005).mean() >= 0.6  # the object is in most frames...
    assert np.median(shown) < 0.8  # ...and mostly background around it
    # the labelled pixels are where the image differs from its surroundings: the object's colour
    # differs from the table's, so a mask off by a flip or a shift would fail this
    for image, mask in zip(images, labels != BACKGROUND, strict=True):
        if 0.02 < mask.mean() < 0.6:
            inside, outside = image[mask].mean(0), image[~mask].mean(0)
            assert np.abs(inside - outside).max() > 15


def test_training_on_a_tiny_set_lowers_the_loss_and_round_trips_exactly(frames, tmp_path):
    config = SegmenterConfig(channels=(8, 16, 32))
    out = tmp_path / "segmenter"
    result = train_segmenter(
        out, epochs=20, batch_size=6, lr=1e-2, config=config, threads=1, progress=False, data=frames
    )
    losses = [r["train_loss"] for r in result.history]
    assert len(losses) == 20 and losses[-1] < 0.6 * losses[0], losses
    assert {"object_iou", "grasp_type_accuracy"} <= set(result.metrics)
    assert (out / WEIGHTS_FILE).is_file() and (out / PREVIEW_FILE).stat().st_size > 1000
    meta = json.loads((out / META_FILE).read_text())
    assert meta["format"] == "hannes-imitation-segmenter" and meta["config"]["channels"] == [
        8,
        16,
        32,
    ]
    assert meta["extra"]["frames"] == N_FRAMES and meta["extra"]["scenario"] == "table"

    loaded = load_segmenter(out)
    images = frames[0]
    for image in images[::4]:
        np.testing.assert_array_equal(loaded.labels(image), result.segmenter.labels(image))
    assert loaded.labels(images[0]).dtype == np.uint8
    with pytest.raises(HannesError, match="segmenter input"):
        loaded.labels(images[0][:48])


def test_metrics_of_a_perfect_and_of_a_wrong_segmentation():
    truth = np.zeros((4, 4), np.uint8)
    truth[1:3, 1:3] = TOP
    assert segmentation_metrics(truth, truth) == {"object_iou": 1.0, "grasp_type_accuracy": 1.0}
    wrong = np.where(truth == TOP, SIDE, BACKGROUND).astype(np.uint8)
    assert segmentation_metrics(wrong, truth) == {"object_iou": 1.0, "grasp_type_accuracy": 0.0}
    assert segmentation_metrics(np.zeros_like(truth), truth)["object_iou"] == 0.0


def test_missing_or_foreign_checkpoints_are_refused_with_a_clear_message(tmp_path):
    with pytest.raises(HannesError, match=r"does not exist.*train-segmenter"):
        load_segmenter(tmp_path / "missing")
    folder = tmp_path / "foreign"
    folder.mkdir()
    (folder / META_FILE).write_text(json.dumps({"format": "something-else"}))
    (folder / WEIGHTS_FILE).write_bytes(b"")
    with pytest.raises(HannesError, match="not a hannes-imitation segmenter"):
        load_segmenter(folder)
    (folder / META_FILE).write_text("{not json")
    with pytest.raises(HannesError, match="cannot be read"):
        load_segmenter(folder / META_FILE)
    with pytest.raises(HannesError, match="divisible"):
        SegmenterConfig(image_shape=(90, 128))


def test_cli_trains_a_segmenter_and_reports_bad_input(tmp_path, capsys):
    out = tmp_path / "seg"
    argv = ["baseline", "train-segmenter", "--out", str(out), "--threads", "1", "--quiet"]
    assert main([*argv, "--frames", "6", "--epochs", "1"]) == 0
    assert "segmenter in" in capsys.readouterr().out and (out / META_FILE).is_file()
    assert main([*argv, "--frames", "0"]) == 2
    assert "--frames must be at least 1" in capsys.readouterr().err
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    argv[3] = str(tmp_path / "taken")
    assert main([*argv, "--frames", "6", "--epochs", "1"]) == 2
    assert "not a segmenter checkpoint" in capsys.readouterr().err
    assert main(["eval", "--policy", "visual-servo:", "--out", str(tmp_path / "e")]) == 2
    assert "train-segmenter" in capsys.readouterr().err
