import numpy as np
import pytest
import zarr

from hannes_imitation.data.raw import RawDemoWriter, read_raw_demo
from hannes_imitation.errors import HannesError, RawDemoError

from helpers import write_raw_demo

HAND_T = np.arange(10) * 0.02
CAM_T = np.arange(4) * 0.05


def test_reads_the_authors_layout_with_int64_ticks(tmp_path):
    demo = read_raw_demo(write_raw_demo(tmp_path / "d.zarr", HAND_T, CAM_T))
    assert demo.label == {"scenario": "table", "object": "o"}
    np.testing.assert_array_equal(demo.references["hand"], np.arange(10))
    assert demo.encoders["hand"].dtype == np.int64
    assert demo.frames.shape == (4, 480, 640, 3)
    np.testing.assert_array_equal(demo.frame_time, CAM_T)


def test_reads_the_legacy_frames_key(tmp_path):
    demo = read_raw_demo(write_raw_demo(tmp_path / "d.zarr", HAND_T, CAM_T, frames_key="frames"))
    assert demo.frames.shape[0] == 4


def test_writer_round_trip_and_layout(tmp_path):
    path = tmp_path / "rec.zarr"
    frames = np.random.default_rng(0).integers(0, 256, (11, 480, 640, 3), dtype=np.uint8)
    with RawDemoWriter(path, {"scenario": "-", "object": "011_banana"}) as writer:
        for i in range(11):  # one frame at a time, as a recorder delivers them
            writer.add_frames(i * 0.05, frames[i])
        writer.add_states(
            HAND_T,
            {"hand": np.arange(10), "wrist_FE": np.full(10, 40), "wrist_PS": np.zeros(10)},
            {"hand": 3000 + np.arange(10), "wrist_FE": np.full(10, 9000)},
        )
        assert not path.exists()  # staged until complete
    root = zarr.open_group(str(path), mode="r")
    assert root.metadata.zarr_format == 2
    for key in [
        "time",
        "references/hand",
        "references/wrist_FE",
        "references/wrist_PS",
        "joints/hand/position",
        "joints/wrist_FE/position",
        "in-hand_camera_0/rgb",
        "in-hand_camera_0/time",
    ]:
        assert key in root, key
    demo = read_raw_demo(path)
    np.testing.assert_array_equal(demo.frames[:], frames)
    np.testing.assert_array_equal(demo.encoders["hand"], 3000 + np.arange(10))
    assert demo.label["scenario"] == "-"


def test_writer_leaves_nothing_when_interrupted(tmp_path):
    path = tmp_path / "rec.zarr"
    with pytest.raises(RuntimeError), RawDemoWriter(path, {"scenario": "table"}) as writer:
        writer.add_frames(0.0, np.zeros((480, 640, 3), np.uint8))
        raise RuntimeError("recorder crashed")
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_bad_input(tmp_path):
    with pytest.raises(HannesError, match="scenario"):
        RawDemoWriter(tmp_path / "a.zarr", {"scenario": "garden"})
    with RawDemoWriter(tmp_path / "b.zarr", {"scenario": "table"}) as writer:
        with pytest.raises(HannesError, match="frames for"):
            writer.add_frames([0.0, 0.1], np.zeros((480, 640, 3), np.uint8))
        with pytest.raises(HannesError, match="values for"):
            writer.add_states(
                [0.0],
                {"hand": [1, 2], "wrist_FE": [0], "wrist_PS": [0]},
                {"hand": [0], "wrist_FE": [0]},
            )


def _broken(tmp_path, name, **kwargs):
    return write_raw_demo(
        tmp_path / name, kwargs.pop("hand_t", HAND_T), kwargs.pop("cam_t", CAM_T), **kwargs
    )


def _empty_group(path):
    zarr.open_group(str(path), mode="w", zarr_format=2)
    return path


@pytest.mark.parametrize(
    "make, reason",
    [
        (
            lambda p: _broken(
                p,
                "a",
                hand_t=[],
                references={"hand": [], "wrist_FE": [], "wrist_PS": []},
                encoders={"hand": [], "wrist_FE": []},
            ),
            "time is empty",
        ),
        (lambda p: _broken(p, "b", hand_t=HAND_T[::-1]), "time goes backwards 9 time(s)"),
        (
            lambda p: _broken(p, "c", references={"hand": np.zeros(10), "wrist_FE": np.zeros(10)}),
            "missing array references/wrist_PS",
        ),
        (
            lambda p: _broken(p, "d", encoders={"hand": np.zeros(9), "wrist_FE": np.zeros(10)}),
            "joints/hand/position has 9 samples but time has 10",
        ),
        (
            lambda p: _broken(p, "e", frames=np.zeros((3, 480, 640, 3), np.uint8)),
            "in-hand_camera_0/time has 4 entries but in-hand_camera_0/rgb has 3 frames",
        ),
        (
            lambda p: _broken(p, "f", frames=np.zeros((4, 240, 320, 3), np.uint8)),
            "in-hand_camera_0/rgb has shape (4, 240, 320, 3) uint8, expected (N, 480, 640, 3)",
        ),
        (lambda p: _broken(p, "g", label={"object": "o"}), "label scenario None is not one of"),
        (
            lambda p: _broken(p, "h", cam_t=[0.0, np.nan, 0.1, 0.2]),
            "in-hand_camera_0/time has non-finite values",
        ),
        (lambda p: _empty_group(p / "i"), "no groups: not a demonstration recording"),
        (lambda p: (p / "j").mkdir() or p / "j", "not a zarr store"),
    ],
)
def test_broken_recordings_give_one_line_reasons(tmp_path, make, reason):
    with pytest.raises(RawDemoError) as info:
        read_raw_demo(make(tmp_path))
    assert reason in str(info.value)
    assert "\n" not in str(info.value)
