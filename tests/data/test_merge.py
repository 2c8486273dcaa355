import numpy as np
import pytest

from hannes_imitation.data.merge import DEFAULT_TOLERANCE_S, find_demos, merge
from hannes_imitation.data.store import DatasetStore
from hannes_imitation.errors import HannesError

from helpers import write_raw_demo

HAND_T = np.arange(10) * 0.02  # 0.00 .. 0.18 s
# nearest hand sample: 0.011->1, 0.049->2, 0.151->8, 0.155->8 (again), 0.30->9 at 120 ms
CAM_T = np.array([0.011, 0.049, 0.151, 0.155, 0.30])


def _merge(tmp_path, demos, **kwargs):
    return merge(demos, tmp_path / "out.zarr", progress=False, **kwargs)


def test_alignment_matches_hand_computed_indices(tmp_path):
    demo = write_raw_demo(tmp_path / "raw" / "d.zarr", HAND_T, CAM_T)
    report = _merge(tmp_path, [demo])
    assert pytest.approx(0.075) == DEFAULT_TOLERANCE_S
    (line,) = report.demos
    assert (line.kept, line.duplicated, line.dropped, line.skipped) == (4, 1, 1, None)
    assert line.line().endswith("kept 4 steps, 1 duplicated hand samples, 1 frames dropped")
    store = DatasetStore(tmp_path / "out.zarr")
    ep = store.episode(0)
    np.testing.assert_array_equal(ep["ref_move_hand"][:, 0], [1, 2, 8, 8])
    np.testing.assert_array_equal(ep["mes_hand"][:, 0], [3010, 3020, 3080, 3080])  # int64 ticks
    np.testing.assert_array_equal(ep["image_in_hand"][:, 0, 0, 1], [0, 1, 2, 3])  # frame ids
    assert store.labels == [{"scenario": "table", "object": "o", "source": "d.zarr"}]


@pytest.mark.parametrize(
    "tolerance, hand_indices", [(0.2, [1, 2, 8, 8, 9]), (0.008, [8]), (0.0095, [1, 2, 8, 8])]
)
def test_tolerance_decides_what_is_dropped(tmp_path, tolerance, hand_indices):
    demo = write_raw_demo(tmp_path / "d.zarr", HAND_T, CAM_T)
    report = _merge(tmp_path, [demo], tolerance_s=tolerance)
    assert report.demos[0].dropped == len(CAM_T) - len(hand_indices)
    got = DatasetStore(tmp_path / "out.zarr").episode(0)["ref_move_hand"][:, 0]
    np.testing.assert_array_equal(got, hand_indices)


def test_frames_are_rotated_and_rgb(tmp_path):
    frames = np.zeros((2, 480, 640, 3), np.uint8)
    frames[:, 0:5, 0:5] = (255, 0, 0)  # blue (BGR) in the raw top-left corner
    demo = write_raw_demo(tmp_path / "d.zarr", HAND_T, [0.0, 0.1], frames=frames)
    _merge(tmp_path, [demo])
    image = DatasetStore(tmp_path / "out.zarr").episode(0)["image_in_hand"][0]
    assert tuple(image[95, 127]) == (0, 0, 255) and image.sum() == 255


def test_broken_demos_are_skipped_with_reasons_in_sorted_order(tmp_path):
    raw = tmp_path / "raw"
    write_raw_demo(raw / "c_ok.zarr", HAND_T, CAM_T, label={"scenario": "-"})
    write_raw_demo(raw / "a_ok.zarr", HAND_T, CAM_T, label={"scenario": "shelf"})
    write_raw_demo(raw / "b_bad.zarr", HAND_T, CAM_T, label={"scenario": "moon"})
    write_raw_demo(raw / "d_far.zarr", HAND_T + 100.0, CAM_T)
    (raw / "e_empty").mkdir()
    report = _merge(tmp_path, [raw])
    assert [d.source.rsplit("/", 1)[-1] for d in report.demos] == [
        "a_ok.zarr",
        "b_bad.zarr",
        "c_ok.zarr",
        "d_far.zarr",
        "e_empty",
    ]
    reasons = {d.source.rsplit("/", 1)[-1]: d.skipped for d in report.demos}
    assert reasons["a_ok.zarr"] is None and reasons["c_ok.zarr"] is None
    assert reasons["b_bad.zarr"].startswith("label scenario 'moon' is not one of")
    assert "clocks do not overlap" in reasons["d_far.zarr"]
    assert "not a zarr store" in reasons["e_empty"]
    assert report.summary().startswith("kept 2 of 5 demos (8 steps)")
    store = DatasetStore(tmp_path / "out.zarr")
    assert store.scenarios == ["shelf", "handover"]
    assert store.labels[0]["source"] == "a_ok.zarr"


def test_the_same_demo_twice_is_merged_once(tmp_path):
    demo = write_raw_demo(tmp_path / "raw" / "d.zarr", HAND_T, CAM_T)
    assert find_demos([demo, tmp_path / "raw"]) == [demo]


def test_no_usable_demo_writes_no_store(tmp_path):
    demo = write_raw_demo(tmp_path / "d.zarr", HAND_T, CAM_T, label={})
    with pytest.raises(HannesError, match="no usable demos: kept 0 of 1"):
        _merge(tmp_path, [demo])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.zarr"]


def test_existing_output_needs_overwrite(tmp_path):
    demo = write_raw_demo(tmp_path / "d.zarr", HAND_T, CAM_T)
    _merge(tmp_path, [demo])
    with pytest.raises(HannesError, match="already exists"):
        _merge(tmp_path, [demo])
    _merge(tmp_path, [demo, demo], overwrite=True, tolerance_s=0.2)
    assert DatasetStore(tmp_path / "out.zarr").n_steps == 5


def test_bad_inputs_are_clear_errors(tmp_path):
    with pytest.raises(HannesError, match="no such file"):
        _merge(tmp_path, [tmp_path / "nope"])
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(HannesError, match="neither a demo store nor a folder"):
        _merge(tmp_path, [tmp_path / "file.txt"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(HannesError, match="no demonstration recordings found"):
        _merge(tmp_path, [tmp_path / "empty"])
    with pytest.raises(HannesError, match="tolerance must be positive"):
        _merge(tmp_path, [tmp_path / "empty"], tolerance_s=0)
