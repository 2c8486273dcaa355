"""Helpers that write stores in the authors' layouts with plain zarr calls (not our writers),
so the readers are tested against the format itself."""

from __future__ import annotations

from pathlib import Path

import numcodecs
import numpy as np
import zarr

from hannes_imitation.device import CAMERA

LOWDIM = ("ref_move_hand", "ref_move_wrist_FE", "ref_move_wrist_PS", "mes_hand", "mes_wrist_FE")


def authors_episode_arrays(lengths, seed=0, encoder_dtype=np.int64) -> dict[str, np.ndarray]:
    """Concatenated data arrays for episodes of the given lengths; values encode (episode, step)
    so a read can be checked exactly: ref_move_hand = 1000 * episode + step."""
    rng = np.random.default_rng(seed)
    n = int(sum(lengths))
    episode = np.repeat(np.arange(len(lengths)), lengths)
    step = np.concatenate([np.arange(length) for length in lengths])
    images = rng.integers(0, 256, size=(n, *CAMERA.policy_shape), dtype=np.uint8)
    return {
        "image_in_hand": images,
        "ref_move_hand": (1000 * episode + step)[:, None].astype(np.float64),
        "ref_move_wrist_FE": rng.uniform(0, 100, (n, 1)),
        "ref_move_wrist_PS": rng.choice([-30.0, 0.0, 30.0], (n, 1)),
        "mes_hand": rng.integers(3000, 27000, (n, 1)).astype(encoder_dtype),
        "mes_wrist_FE": rng.integers(3000, 27000, (n, 1)).astype(encoder_dtype),
    }


def write_authors_store(
    path: Path,
    lengths=(5, 7, 4),
    *,
    labels=None,
    arrays=None,
    episode_ends=None,
    zarr_format=2,
    attrs=None,
) -> Path:
    """A merged store as the authors' merge script lays it out (no schema attribute)."""
    arrays = authors_episode_arrays(lengths) if arrays is None else arrays
    labels = (
        [
            {"scenario": ["table", "shelf", "-"][i % 3], "object": f"obj{i}"}
            for i in range(len(lengths))
        ]
        if labels is None
        else labels
    )
    ends = np.cumsum(lengths) if episode_ends is None else np.asarray(episode_ends)
    compressor = {"compressors": numcodecs.Blosc()} if zarr_format == 2 else {}
    root = zarr.open_group(str(path), mode="w", zarr_format=zarr_format)
    data = root.create_group("data")
    for key, values in arrays.items():
        data.create_array(key, data=values, **compressor)
    root.create_group("meta").create_array("episode_ends", data=ends, **compressor)
    root.attrs["label"] = labels
    if attrs:
        root.attrs.update(attrs)
    return path


def write_raw_demo(
    path: Path,
    hand_times,
    cam_times,
    *,
    references=None,
    encoders=None,
    frames=None,
    label=None,
    frames_key="rgb",
) -> Path:
    """A raw recording in the authors' layout; by default references/hand is the hand-sample
    index, so merged actions reveal which hand sample each frame was paired with."""
    hand_times = np.asarray(hand_times, dtype=np.float64)
    cam_times = np.asarray(cam_times, dtype=np.float64)
    n_h, n_c = len(hand_times), len(cam_times)
    references = references or {
        "hand": np.arange(n_h, dtype=np.float64),
        "wrist_FE": np.full(n_h, 50.0),
        "wrist_PS": np.zeros(n_h),
    }
    encoders = encoders or {
        "hand": 3000 + 10 * np.arange(n_h, dtype=np.int64),
        "wrist_FE": np.full(n_h, 15000, dtype=np.int64),
    }
    if frames is None:
        frames = np.zeros((n_c, *CAMERA.raw_shape), dtype=np.uint8)
        frames[:, :, :, 1] = np.arange(n_c, dtype=np.uint8)[:, None, None]  # frame id in green
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    root.create_array("time", data=hand_times, compressors=numcodecs.Blosc())
    refs = root.create_group("references")
    for name, values in references.items():
        refs.create_array(name, data=np.asarray(values), compressors=numcodecs.Blosc())
    joints = root.create_group("joints")
    for name, values in encoders.items():
        joints.create_group(name).create_array(
            "position", data=np.asarray(values), compressors=numcodecs.Blosc()
        )
    camera = root.create_group("in-hand_camera_0")
    camera.create_array(frames_key, data=frames, compressors=numcodecs.Blosc())
    camera.create_array("time", data=cam_times, compressors=numcodecs.Blosc())
    root.attrs["label"] = label if label is not None else {"scenario": "table", "object": "o"}
    return path
