"""What the palm camera's optics and sensor do to a rendered frame, cheaply.

A fixed-focus board camera blurs what is nearer than a few centimetres, darkens towards the
corners (lens shading), adapts its gain to the scene's brightness with a lag (auto-exposure) and
adds noise that grows with the gain. A renderer gives none of these, and a policy trained on clean
renders would meet them for the first time on the device. Parameters are in policy pixels
(128x96), so a frame rendered at any size and then downsampled looks the same; the noise is drawn
from the trial's seed, so a trial's frames are reproducible.
"""

from __future__ import annotations

import math
from functools import cache

import cv2
import mujoco
import numpy as np

from ..device import CAMERA

FOCUS_NEAR_M = 0.05  # sharp beyond this distance
BLUR_AT_1CM = 1.2  # defocus blur (Gaussian sigma, policy pixels) at 1 cm, growing as 1/distance
MAX_BLUR = 2.0
VIGNETTE = 0.3  # brightness lost in the corners
TARGET_GREY = 110.0  # mean grey level the auto-exposure aims for
EXPOSURE_LAG_S = 0.25  # time constant of the gain's adaptation
GAIN_RANGE = (0.6, 3.0)
NOISE_GREY = 1.2  # noise std (grey levels, policy pixel) at gain 1
VIEW_RAYS = 3  # a VIEW_RAYS x VIEW_RAYS grid of rays over the middle of the view measures focus


def blur_sigma(distance_m: float) -> float:
    """Defocus blur (policy pixels) of a surface at `distance_m`: none beyond FOCUS_NEAR_M."""
    if distance_m >= FOCUS_NEAR_M:
        return 0.0
    excess = 1 / max(distance_m, 0.003) - 1 / FOCUS_NEAR_M
    return min(MAX_BLUR, BLUR_AT_1CM * excess / (100 - 1 / FOCUS_NEAR_M))


@cache
def _vignette(height: int, width: int) -> np.ndarray:
    """(height, width, 3) float32 brightness factors (all 3 channels: no broadcast per frame)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((x - width / 2) / (width / 2)) ** 2 + ((y - height / 2) / (height / 2)) ** 2
    return np.repeat((1 - VIGNETTE * r2 / 2)[..., None], 3, axis=2)


def _ray_grid() -> np.ndarray:
    """(VIEW_RAYS**2, 3) unit directions in the camera frame over the middle of the view."""
    a, b = np.meshgrid(np.linspace(-0.3, 0.3, VIEW_RAYS), np.linspace(-0.25, 0.25, VIEW_RAYS))
    grid = np.stack([a.T.ravel(), b.T.ravel(), -np.ones(VIEW_RAYS**2)], axis=1)
    return grid / np.linalg.norm(grid, axis=1, keepdims=True)


RAY_GRID = _ray_grid()
NO_HIT_M = 5.0


def view_distance(
    model: mujoco.MjModel, data: mujoco.MjData, camera: int, exclude_body: int
) -> float:
    """Median distance (m) along a grid of rays through the middle of the camera's view to the
    first visible surface: what the lens has to focus on (5 m when nothing is hit)."""
    directions = RAY_GRID @ data.cam_xmat[camera].reshape(3, 3).T
    groups = np.array([1, 1, 1, 0, 0, 0], np.uint8)  # the rendered groups
    geoms = np.zeros(len(RAY_GRID), np.int32)
    hits = np.zeros(len(RAY_GRID))
    mujoco.mj_multiRay(
        model,
        data,
        data.cam_xpos[camera],
        directions.ravel(),
        groups,
        1,
        exclude_body,
        geoms,
        hits,
        None,
        len(RAY_GRID),
        2 * NO_HIT_M,
    )
    return float(np.median(np.where(hits >= 0, hits, NO_HIT_M)))


class CameraEffects:
    """Per-trial camera state (the exposure gain) and noise, reproducible from `seed`."""

    def __init__(self, seed: int, period_s: float):
        self.seed, self.period_s = seed, period_s
        self.reset()

    def reset(self) -> None:
        self.gain = 1.0
        self.rng = np.random.default_rng([self.seed, 0xCA3E7A])
        self.last_time = -np.inf
        self._bank = np.zeros(0, np.float32)

    def _noise(self, shape: tuple) -> np.ndarray:
        """Unit Gaussian noise of `shape`: a window at a random offset into a bank drawn once
        per trial (drawing a frame's worth each tick would cost more than the render)."""
        size = int(np.prod(shape))
        if len(self._bank) < 2 * size:
            self._bank = self.rng.standard_normal(2 * size, dtype=np.float32)
        start = int(self.rng.integers(0, len(self._bank) - size))
        return self._bank[start : start + size].reshape(shape)

    def apply(self, image: np.ndarray, distance_m: float, time: float) -> np.ndarray:
        """The camera's frame (uint8, same shape) for a clean render `image` (H, W, 3) uint8 at
        `time`; a frame not later than the previous one starts a new trial."""
        if time <= self.last_time:
            self.reset()
        self.last_time = time
        height, width = image.shape[:2]
        scale = width / CAMERA.policy_width  # rendered pixels per policy pixel
        sigma = blur_sigma(distance_m) * scale
        if sigma > 0.3:
            image = cv2.GaussianBlur(image, (0, 0), sigma)
        # The gain in effect was set from earlier frames; then it moves towards this one's need.
        # (float32 throughout, in place: a frame is processed 20 times a second per trial)
        frame = image.astype(np.float32)
        frame *= _vignette(height, width)
        frame *= np.float32(self.gain)
        mean = float(np.mean(cv2.mean(image)[:3])) * (1 - VIGNETTE / 3)
        wanted = float(np.clip(TARGET_GREY / max(mean, 1.0), *GAIN_RANGE))
        self.gain += (wanted - self.gain) * (1 - math.exp(-self.period_s / EXPOSURE_LAG_S))
        # Independent pixel noise averages down by `scale` in the downsampling: draw it larger.
        noise = self._noise(frame.shape) * np.float32(NOISE_GREY * math.sqrt(self.gain) * scale)
        frame += noise
        return np.clip(frame, 0, 255, out=frame).astype(np.uint8)
