"""Tiny dataset stores for the policy tests: a few short episodes whose actions are a function
of the image, so a model can learn them from pixels in a few hundred steps."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hannes_imitation.data.schema import GRAVITY_KEY
from hannes_imitation.data.store import StoreWriter
from hannes_imitation.device import CAMERA

SCENARIOS = ("table", "shelf", "-")


def tiny_episode(
    index: int, length: int = 20, gravity: bool = False
) -> tuple[dict[str, np.ndarray], dict]:
    """Brightness ramps with the step and sets the hand; the red channel sets F/E and P/S. With
    `gravity`, the camera's roll also ramps with the brightness, from -60 to +60 degrees."""
    t = np.arange(length, dtype=np.float32)
    brightness = 20 + 200 * t / max(length - 1, 1)
    red = 40 + 35 * (index % 6)
    images = np.empty((length, *CAMERA.policy_shape), dtype=np.uint8)
    images[..., 0] = red
    images[..., 1:] = brightness[:, None, None, None].astype(np.uint8)
    hand = (brightness - 20) / 2
    fe = np.full(length, red / 255 * 100, dtype=np.float32)
    ps = np.full(length, 30.0 if index % 2 else -30.0, dtype=np.float32)
    episode = {
        "image_in_hand": images,
        "ref_move_hand": hand,
        "ref_move_wrist_FE": fe,
        "ref_move_wrist_PS": ps,
        "mes_hand": 3000 + 240 * np.concatenate(([hand[0]], hand[:-1])),
        "mes_wrist_FE": 3000 + 240 * fe,
    }
    if gravity:
        roll = np.radians(-60 + 120 * t / max(length - 1, 1))
        episode[GRAVITY_KEY] = np.stack([np.sin(roll), -np.cos(roll), np.zeros(length)], 1)
    label = {
        "scenario": SCENARIOS[index % 3],
        "object": f"obj{index}",
        "source": "tiny",
        "seed": index,
    }
    return episode, label


def write_tiny_store(
    path: Path, n_episodes: int = 6, length: int = 20, order=None, lengths=None, gravity=False
) -> Path:
    """Episodes `order` (default 0..n-1) written in that order; `lengths` per episode."""
    order = range(n_episodes) if order is None else order
    with StoreWriter.create(path) as writer:
        for i in order:
            episode_length = lengths[i] if lengths is not None else length
            writer.append(*tiny_episode(i, episode_length, gravity))
    return path
