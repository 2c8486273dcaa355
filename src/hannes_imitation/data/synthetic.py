"""Synthetic raw recordings: small, deterministic demos in the authors' raw layout.

They exercise the whole data pipeline (merge, alignment, camera pipeline, store) without the
simulator or the real hand: streams at realistic rates with jitter and dropped frames,
keyboard-like references (P/S in {-30, 0, +30}, hand and F/E in steps of 3), encoders as raw
ticks lagging the references, and palm frames in which the object grows as the hand approaches,
delivered upside down and BGR like the real camera. They are test and demo data, not a model of
grasping; the MuJoCo simulation produces the real demonstrations.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import cv2
import numpy as np

from ..device import CAMERA, DOFS, ENCODED_DOFS, HAND, TELEOP_KEYS, WRIST_FE, WRIST_PS
from ..tasks import STORED_SCENARIO
from .raw import RawDemoWriter

HAND_RATE_HZ = 50.0  # assumed rate of the hand's state packets
TICKS_PER_UNIT = 240.0  # encoder ticks per device unit (the authors' F/E spans ~3000-27000)
TICKS_OFFSET = 3000.0
BACKGROUND_BGR = {"table": (60, 105, 150), "shelf": (235, 235, 235), "handover": (90, 90, 90)}
STEP = TELEOP_KEYS["q"].value  # the teleop position step (3 units)
PS_SPEED = TELEOP_KEYS["z"].value  # the teleop P/S velocity (30)


def _object_colour(name: str) -> tuple[int, int, int]:
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    return tuple(int(c) for c in rng.integers(40, 255, size=3))


def _references(t: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Keyboard-like set-points: rotate P/S for a while, step F/E to a target, then close."""
    duration = t[-1]
    ps = np.zeros_like(t)
    rot_end = rng.uniform(0.15, 0.45) * duration
    ps[(t > 0.1 * duration) & (t < rot_end)] = rng.choice([-PS_SPEED, PS_SPEED])
    fe_start, fe_target = rng.uniform(30, 70), rng.uniform(20, 80)
    fe_steps = np.clip(np.floor((t - 0.2 * duration) / 0.1), 0, None)
    fe = fe_start + np.sign(fe_target - fe_start) * np.minimum(
        fe_steps * STEP, abs(fe_target - fe_start)
    )
    close_at = rng.uniform(0.65, 0.8) * duration
    hand = np.minimum(
        np.clip(np.floor((t - close_at) / 0.05), 0, None) * STEP, rng.uniform(70, HAND.high)
    )
    values = {HAND.name: hand, WRIST_FE.name: fe, WRIST_PS.name: ps}
    return {d.name: np.clip(values[d.name], d.low, d.high) for d in DOFS}


def _encoder_ticks(t: np.ndarray, reference: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Raw int64 ticks of a position that follows its reference with a first-order lag."""
    position = np.empty_like(reference)
    position[0] = reference[0]
    alpha = 1.0 - np.exp(-np.diff(t, prepend=t[0]) / 0.15)
    for i in range(1, len(t)):
        position[i] = position[i - 1] + alpha[i] * (reference[i] - position[i - 1])
    noise = rng.normal(0.0, 8.0, size=len(t))
    return np.round(TICKS_OFFSET + TICKS_PER_UNIT * position + noise).astype(np.int64)


def _frame(progress: float, ps_angle: float, scenario: str, colour, rng) -> np.ndarray:
    """A raw palm frame (upside down, BGR) showing the object nearer as `progress` grows."""
    h, w = CAMERA.raw_height, CAMERA.raw_width
    upright = np.empty((h, w, 3), dtype=np.uint8)
    upright[:] = BACKGROUND_BGR[scenario]
    radius = int(30 + 170 * progress)
    centre = (w // 2 + int(2.5 * ps_angle), h // 2 + int(60 * (1 - progress)))
    cv2.ellipse(upright, centre, (radius, int(radius * 0.7)), ps_angle, 0, 360, colour, -1)
    noisy = upright.astype(np.int16) + rng.integers(-6, 7, size=(1, 1, 3), dtype=np.int16)
    return cv2.rotate(np.clip(noisy, 0, 255).astype(np.uint8), cv2.ROTATE_180)


def write_synthetic_demo(
    path: str | Path,
    scenario: str,
    object_name: str,
    seed: int,
    duration_s: float = 4.0,
) -> Path:
    """Write one synthetic raw recording for a user-facing scenario name."""
    rng = np.random.default_rng(seed)
    start = 1_700_000_000.0 + 100.0 * seed  # wall-clock-like host timestamps
    hand_t = np.arange(0.0, duration_s, 1.0 / HAND_RATE_HZ)
    hand_t = np.sort(hand_t + rng.normal(0, 0.002, size=len(hand_t)).clip(-0.008, 0.008))
    cam_t = np.arange(0.0, duration_s, 1.0 / CAMERA.nominal_fps)
    cam_t = cam_t + rng.normal(0, 0.003, size=len(cam_t)).clip(-0.01, 0.01)
    cam_t = np.delete(cam_t, rng.choice(len(cam_t), size=2, replace=False))  # dropped frames
    refs = _references(hand_t - hand_t[0], rng)
    ticks = {d.name: _encoder_ticks(hand_t, refs[d.name], rng) for d in ENCODED_DOFS}
    ps_angle = np.cumsum(refs[WRIST_PS.name]) / HAND_RATE_HZ  # integrated P/S "velocity"
    colour = _object_colour(object_name)
    label = {
        "scenario": STORED_SCENARIO[scenario],
        "object": object_name,
        "source": "synthetic",
        "seed": seed,
    }
    with RawDemoWriter(path, label) as writer:
        writer.add_states(start + hand_t, refs, ticks)
        for t in cam_t:
            angle = float(np.interp(t, hand_t, ps_angle))
            frame = _frame(min(t / duration_s, 1.0), angle, scenario, colour, rng)
            writer.add_frames(start + t, frame[None])
    return Path(path)


def write_synthetic_demos(
    out_dir: str | Path,
    scenarios: tuple[str, ...],
    objects: tuple[str, ...],
    demos_per_pair: int,
    seed: int = 0,
    duration_s: float = 4.0,
) -> list[Path]:
    """A folder of synthetic recordings, `demos_per_pair` per scenario x object."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, (scenario, obj, k) in enumerate(
        (s, o, k) for s in scenarios for o in objects for k in range(demos_per_pair)
    ):
        paths.append(
            write_synthetic_demo(
                out_dir / f"{scenario}_{obj}_{k:03d}.zarr", scenario, obj, seed + i, duration_s
            )
        )
    return paths
