"""The palm-camera pipeline from a raw frame to the policy's image, shared by merge and deployment.

One function so a dataset and a running controller can never disagree on resize, colour or
orientation: resize by `CAMERA.scale` (area interpolation when shrinking, as the authors'
OpenCV code), BGR -> RGB, rotate 180 degrees.
"""

from __future__ import annotations

import numpy as np

from .device import CAMERA, ChannelOrder
from .errors import HannesError

# The steps below implement exactly these facts of the device spec.
assert CAMERA.raw_channel_order is ChannelOrder.BGR
assert CAMERA.policy_channel_order is ChannelOrder.RGB
assert CAMERA.rotation_deg == 180


def to_policy_frame(raw: np.ndarray) -> np.ndarray:
    """One raw (480, 640, 3) uint8 BGR upside-down frame -> (96, 128, 3) uint8 RGB upright."""
    import cv2  # heavy: loaded on first use, not by the modules (and commands) importing this

    if raw.ndim != 3 or raw.shape[2] != 3 or raw.dtype != np.uint8:
        raise HannesError(f"camera frame must be (H, W, 3) uint8, got {raw.shape} {raw.dtype}")
    size = (CAMERA.policy_width, CAMERA.policy_height)
    shrinking = raw.shape[1] >= size[0]
    resized = cv2.resize(raw, size, interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
    rgb = cv2.cvtColor(resized, cv2.COLOR_BGR2RGB)
    return cv2.rotate(rgb, cv2.ROTATE_180)


def to_policy_frames(raw: np.ndarray) -> np.ndarray:
    """A batch (T, 480, 640, 3) of raw frames -> (T, 96, 128, 3) policy frames."""
    out = np.empty((len(raw), *CAMERA.policy_shape), dtype=np.uint8)
    for i, frame in enumerate(raw):
        out[i] = to_policy_frame(frame)
    return out
