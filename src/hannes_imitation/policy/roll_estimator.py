"""The wrist's roll, read from the palm frame by a small CNN of its own (`RollEstimator`).

P/S has no encoder, so which way to turn the wrist must come from the view. Asked of the
ResNet's features as an auxiliary target, reading the roll cost the closing of new objects
(findings 36 and 38). This estimator has its own weights: it regresses gravity's direction in
the camera frame (the store's privileged `camera_gravity`; on the real hand an IMU's during
data collection) and the denoiser receives its reading, detached, beside the image features.
"""

from __future__ import annotations

from itertools import pairwise

import torch
import torch.nn.functional as F
from torch import nn

from .vision import unit_float

CHANNELS = (3, 16, 32, 64, 64)  # four stride-2 stages: 48x64 -> 3x4
POOLED = (3, 4)  # the spatial layout kept: where the table and the room are in the frame
HIDDEN = 128
GRAVITY_DIM = 3


class RollEstimator(nn.Module):
    """(N, 3, H, W) uint8 or [0, 1] frames -> (N, 3) unit direction of gravity in the palm
    camera's frame. Frames are resized to `image_shape` and centred on mid-grey."""

    def __init__(self, image_shape: tuple[int, int]):
        super().__init__()
        self.image_shape = tuple(image_shape)
        stages = []
        for cin, cout in pairwise(CHANNELS):
            stages += [
                nn.Conv2d(cin, cout, 3, stride=2, padding=1),
                nn.GroupNorm(8, cout),
                nn.ReLU(inplace=True),
            ]
        self.trunk = nn.Sequential(*stages, nn.AdaptiveAvgPool2d(POOLED), nn.Flatten())
        self.head = nn.Sequential(
            nn.Linear(CHANNELS[-1] * POOLED[0] * POOLED[1], HIDDEN),
            nn.ReLU(inplace=True),
            nn.Linear(HIDDEN, GRAVITY_DIM),
        )

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = unit_float(frames)
        if tuple(x.shape[-2:]) != self.image_shape:
            x = F.interpolate(x, size=self.image_shape, mode="area")
        return F.normalize(self.head(self.trunk((x - 0.5) * 4.0)).float(), dim=-1)
