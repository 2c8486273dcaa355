"""The policy as ONNX graphs, and a runner for them on ONNX Runtime (`hannes export`).

An export folder holds two graphs and one JSON file:

- ``encoder.onnx``: uint8 frames (N, 3, H, W) -> (N, 512) features (preprocessing included);
- ``denoiser.onnx``: features (B, To, 512), encoder ticks (B, To, 2; with ``ps_turn_input``
  a third column, the P/S turn in degrees) and the pre-drawn noise
  (noise_draws, B, horizon, 3) -> the action chunk (B, horizon, 3) in device units: the whole
  sampling loop (`FusedDenoiser`'s, unrolled) and both normalizations, as `onnx_denoiser`
  exports and caches it for FastPolicy;
- ``onnx_policy.json``: the checkpoint's metadata (config, normalizer, actions and units), the
  graphs' inputs and outputs, and how many noise tensors a prediction takes.

The noise is an input so that the graphs give the PyTorch actions for the same generator:
`OnnxPolicy.draw_noise` draws exactly what `DiffusionPolicy.predict` would.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..device import CAMERA
from ..errors import HannesError
from .checkpoint import load_policy, policy_metadata, read_metadata
from .config import PolicyConfig
from .diffusion import DiffusionPolicy
from .fast import FeatureCachingPolicy, as_frames
from .onnx_denoiser import (
    FORMAT_VERSION,
    OPSET,
    DenoiserSession,
    cached_denoiser,
    export_graph,
    on_cpu,
    ort_session,
    require_onnx,
)
from .sampler import sampler_plan

FORMATS = ("onnx",)
ENCODER_FILE, DENOISER_FILE, META_FILE = "encoder.onnx", "denoiser.onnx", "onnx_policy.json"
FORMAT = "hannes-imitation-onnx"


class EncoderGraph(nn.Module):
    """The policy's per-frame encoding (preprocessing and ResNet-18, then the roll
    estimator's reading where it has one), uint8 frames in."""

    def __init__(self, policy: DiffusionPolicy):
        super().__init__()
        self.vision = policy.vision
        self.roll_estimator = policy.roll_estimator

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        features = self.vision(frames)
        if self.roll_estimator is None:
            return features
        return torch.cat((features, self.roll_estimator(frames)), dim=-1)


def export_onnx(
    policy: DiffusionPolicy,
    out: str | Path,
    metadata: dict[str, Any] | None = None,
    stored_shape: tuple[int, int] | None = None,
) -> Path:
    """Write encoder.onnx, denoiser.onnx and onnx_policy.json into the folder `out`.

    `stored_shape` (H, W) is the frame size the encoder graph takes (default: the camera's
    policy image, which the encoder resizes to the model's image_shape when they differ)."""
    require_onnx("hannes export")
    policy = on_cpu(policy)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    h, w = stored_shape or (CAMERA.policy_height, CAMERA.policy_width)
    plan = sampler_plan(policy)
    frames = torch.export.Dim("frames", min=1, max=4096)
    with torch.no_grad():
        export_graph(
            EncoderGraph(policy),
            (torch.zeros((2, 3, h, w), dtype=torch.uint8),),
            out / ENCODER_FILE,
            ["frames"],
            ["features"],
            {"frames": {0: frames}},
        )
    shutil.copyfile(cached_denoiser(policy, plan), out / DENOISER_FILE)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "opset": OPSET,
        "frame_shape": [3, h, w],
        "noise_draws": plan.noise_draws,
        "timesteps": list(plan.timesteps),
        "graphs": {
            ENCODER_FILE: {"inputs": {"frames": "uint8 (N, 3, H, W) RGB"}, "outputs": "features"},
            DENOISER_FILE: {
                "inputs": {
                    "features": "float32 (B, To, 512)",
                    "encoders": f"float32 (B, To, {policy.lowdim_dim}) encoder ticks"
                    + (", then the P/S turn (degrees)" if policy.config.ps_turn_input else ""),
                    "noise": "float32 (noise_draws, B, horizon, 3): initial chunk, then one "
                    "tensor per noisy step, as the PyTorch sampler draws them",
                },
                "outputs": "chunk: float32 (B, horizon, 3) in device units",
            },
        },
        "policy": metadata or policy_metadata(policy, None, None),
    }
    (out / META_FILE).write_text(json.dumps(meta, indent=2))
    return out


def export_checkpoint(checkpoint: str | Path, out: str | Path, fmt: str = "onnx") -> Path:
    if fmt not in FORMATS:
        raise HannesError(f"unknown export format {fmt!r}; formats: {', '.join(FORMATS)}")
    meta = read_metadata(checkpoint)
    policy = load_policy(checkpoint)
    return export_onnx(policy, out, metadata=meta)


class OnnxPolicy(FeatureCachingPolicy):
    """Runs an export folder on ONNX Runtime's CPU provider; the API is `FastPolicy`'s
    (`predict`, `observe`, `features`, `draw_noise`), the actions are PyTorch's. It drives the
    controller like a `FastPolicy` (`DiffusionPolicyRunner`), whose trials record `mode`."""

    mode = "onnx"

    def __init__(self, folder: str | Path, threads: int | None = None, cache_frames: int = 16):
        super().__init__(cache_frames)
        require_onnx("the ONNX runner", ("onnxruntime",))
        folder = Path(folder)
        try:
            meta = json.loads((folder / META_FILE).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise HannesError(f"{folder} is not an ONNX export ({META_FILE}: {exc})") from exc
        if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
            raise HannesError(f"{folder} is not a {FORMAT} export of version {FORMAT_VERSION}")
        for name in (ENCODER_FILE, DENOISER_FILE):
            if not (folder / name).is_file():
                raise HannesError(f"{folder} lacks {name}")
        self.meta = meta
        self.config = PolicyConfig.from_dict(meta["policy"]["config"])
        self.plan = _NoisePlan(int(meta["noise_draws"]), tuple(meta["timesteps"]))
        self.device = torch.device("cpu")
        self.frame_shape = tuple(meta["frame_shape"])
        threads = threads or torch.get_num_threads()
        self.encoder = ort_session(folder / ENCODER_FILE, threads)
        # the loop's operations are tiny: one thread, no hand-offs to a pool
        self.denoiser = DenoiserSession(folder / DENOISER_FILE, 1)

    def encode(self, frames) -> torch.Tensor:
        frames = as_frames(frames)
        if tuple(frames.shape[1:]) != self.frame_shape:
            raise HannesError(
                f"this export takes frames of shape {self.frame_shape}, got "
                f"{tuple(frames.shape[1:])}"
            )
        x = np.ascontiguousarray(frames.numpy(), dtype=np.uint8)
        return torch.from_numpy(self.encoder.run(None, {"frames": x})[0])

    def _actions(self, features, encoders, noise) -> torch.Tensor:
        return self.denoiser(features, encoders, noise)


@dataclass(frozen=True)
class _NoisePlan:
    """The part of a SamplerPlan the runner needs: how much noise a prediction draws."""

    noise_draws: int
    timesteps: tuple[int, ...]


def check_export(checkpoint: str | Path, folder: str | Path, seed: int = 0) -> float:
    """Largest difference, in normalized action units, between the export and PyTorch on a
    random observation with the same noise."""
    policy = load_policy(checkpoint)
    runner = OnnxPolicy(folder)
    g = torch.Generator().manual_seed(seed)
    to = policy.config.obs_steps
    images = torch.randint(0, 256, (1, to, *runner.frame_shape), dtype=torch.uint8, generator=g)
    action, ticks = policy.normalizer.action, policy.normalizer.encoders
    low, high = torch.tensor(ticks.low), torch.tensor(ticks.high)
    encoders = low + (high - low) * torch.rand(1, to, len(ticks.low), generator=g)
    ref = policy.predict(images, encoders, generator=torch.Generator().manual_seed(seed)).chunk
    out = runner.predict(images, encoders, generator=torch.Generator().manual_seed(seed)).chunk
    return float((action.normalize(out) - action.normalize(ref)).abs().max())
