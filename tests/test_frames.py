import numpy as np
import pytest

from hannes_imitation.errors import HannesError
from hannes_imitation.frames import to_policy_frame, to_policy_frames


def _raw():
    return np.zeros((480, 640, 3), dtype=np.uint8)


def test_pixel_lands_rotated_and_in_the_rgb_channel():
    raw = _raw()
    raw[0:5, 0:5] = (255, 0, 0)  # pure blue in BGR, top-left 5x5 block of the raw frame
    raw[475:480, 10:15] = (0, 0, 255)  # pure red in BGR, bottom row, third block column
    out = to_policy_frame(raw)
    assert out.shape == (96, 128, 3) and out.dtype == np.uint8
    # raw block (r // 5, c // 5) -> resized (r', c') -> rotated (95 - r', 127 - c')
    assert tuple(out[95, 127]) == (0, 0, 255)  # blue is RGB channel 2
    assert tuple(out[0, 125]) == (255, 0, 0)  # red is RGB channel 0
    assert out.sum() == 2 * 255


def test_area_interpolation_averages_a_block():
    raw = _raw()
    raw[100:105, 200:205, 1] = np.arange(25, dtype=np.uint8).reshape(5, 5) * 10  # mean 120
    out = to_policy_frame(raw)
    assert out[95 - 20, 127 - 40, 1] == 120


def test_batch_equals_single_frames():
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 256, (3, 480, 640, 3), dtype=np.uint8)
    batch = to_policy_frames(raw)
    for i in range(3):
        np.testing.assert_array_equal(batch[i], to_policy_frame(raw[i]))


def test_bad_frame_is_refused():
    with pytest.raises(HannesError, match="uint8"):
        to_policy_frame(np.zeros((480, 640, 3), dtype=np.float32))
