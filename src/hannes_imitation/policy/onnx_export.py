"""The policy as ONNX graphs, and a runner for them on ONNX Runtime (`hannes export`).

An export folder holds two graphs and one JSON file:

- ``encoder.onnx``: uint8 frames (N, 3, H, W) -> (N, 512) features (preprocessing included);
- ``denoiser.onnx``: features (B, To, 512), encoder ticks (B, To, 2) and the pre-drawn noise
  (noise_draws, B, horizon, 3) -> the action chunk (B, horizon, 3) in device units: the whole
  sampling loop (the fused loop of `fast.FusedDenoiser`, unrolled) and both normalizations;
- ``onnx_policy.json``: the checkpoint's metadata (config, normalizer, actions and units), the
  graphs' inputs and outputs, and how many noise tensors a prediction takes.

The noise is an input so that the graphs give the PyTorch actions for the same generator:
`OnnxPolicy.draw_noise` draws exactly what `DiffusionPolicy.predict` would.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import json
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import HannesError
from .checkpoint import load_policy, policy_metadata
from .config import PolicyConfig
from .diffusion import DiffusionPolicy
from .fast import FeatureCachingPolicy, FusedDenoiser, SamplerPlan, make_sample_scheduler
from .vision import FEATURE_DIM

FORMATS = ("onnx",)
ENCODER_FILE, DENOISER_FILE, META_FILE = "encoder.onnx", "denoiser.onnx", "onnx_policy.json"
FORMAT = "hannes-imitation-onnx"
FORMAT_VERSION = 1
OPSET = 18


def require_onnx(what: str, modules: tuple[str, ...] = ("onnx", "onnxscript")) -> None:
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise HannesError(
            f"{what} needs {', '.join(missing)} (not installed): "
            "pip install onnx onnxscript onnxruntime, or -e '.[policy]'"
        )


class EncoderGraph(nn.Module):
    """The policy's ImageEncoder (preprocessing and ResNet-18), uint8 frames in."""

    def __init__(self, policy: DiffusionPolicy):
        super().__init__()
        self.vision = policy.vision

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.vision(frames)


class DenoiserGraph(nn.Module):
    """Condition, the fused sampling loop and unnormalization: everything after the encoder."""

    def __init__(self, policy: DiffusionPolicy, plan: SamplerPlan):
        super().__init__()
        self.denoiser = FusedDenoiser(policy.unet, plan)
        zero = torch.zeros((), dtype=torch.float32)
        affines = (("enc", policy.encoder_affine(zero)),)
        affines += (("act", policy.normalizer.action._scale_offset(zero)),)
        for name, (scale, offset) in affines:
            self.register_buffer(f"{name}_scale", scale, persistent=False)
            self.register_buffer(f"{name}_offset", offset, persistent=False)

    def forward(self, features, encoders, noise):
        lowdim = encoders * self.enc_scale + self.enc_offset
        cond = torch.cat((features, lowdim), dim=-1).reshape(features.shape[0], -1)
        chunk = self.denoiser(cond, noise)
        return (chunk - self.act_offset) / self.act_scale


def _export(module: nn.Module, args: tuple, path: Path, names, outputs, dynamic) -> None:
    """torch's dynamo-based exporter, with a dynamic batch axis."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            module,
            args,
            dynamo=True,
            input_names=list(names),
            output_names=list(outputs),
            dynamic_shapes=dynamic,
            opset_version=OPSET,
            verbose=False,
        )
    program.save(str(path), external_data=False)


def _on_cpu(policy: DiffusionPolicy) -> DiffusionPolicy:
    """The policy in eval mode on the CPU (a copy when it lives elsewhere)."""
    if next(policy.parameters()).device.type != "cpu":
        policy = copy.deepcopy(policy).cpu()
    return policy.eval()


def export_onnx(
    policy: DiffusionPolicy,
    out: str | Path,
    metadata: dict[str, Any] | None = None,
    stored_shape: tuple[int, int] | None = None,
) -> Path:
    """Write encoder.onnx, denoiser.onnx and onnx_policy.json into the folder `out`.

    `stored_shape` (H, W) is the frame size the encoder graph takes (default: the camera's
    policy image, which the encoder resizes to the model's image_shape when they differ)."""
    from ..device import CAMERA

    require_onnx("hannes export")
    policy = _on_cpu(policy)
    config = policy.config
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    h, w = stored_shape or (CAMERA.policy_height, CAMERA.policy_width)
    plan = SamplerPlan.from_scheduler(make_sample_scheduler(policy), config.num_inference_steps)
    frames = torch.export.Dim("frames", min=1, max=4096)
    with torch.no_grad():
        _export(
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
                    "encoders": "float32 (B, To, 2) encoder ticks",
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


def cache_dir() -> Path:
    """Where exported denoisers are kept between runs ($HANNES_IMITATION_CACHE, else
    ~/.cache/hannes-imitation)."""
    root = os.environ.get("HANNES_IMITATION_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "hannes-imitation"


def _fingerprint(policy: DiffusionPolicy, plan: SamplerPlan) -> str:
    """Content hash of everything the denoiser graph depends on."""
    h = hashlib.sha256()
    h.update(json.dumps(policy.config.to_dict(), sort_keys=True).encode())
    h.update(json.dumps(policy.normalizer.to_dict(), sort_keys=True).encode())
    h.update(repr(plan).encode())
    h.update(f"{torch.__version__} {OPSET} {FORMAT_VERSION}".encode())
    for name, tensor in sorted(policy.unet.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:24]


def export_denoiser(policy: DiffusionPolicy, plan: SamplerPlan, path: str | Path) -> Path:
    """The denoiser graph alone (features, encoders, noise -> chunk in device units)."""
    require_onnx("the ONNX denoiser")
    path = Path(path)
    policy = _on_cpu(policy)
    config = policy.config
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    batch = torch.export.Dim("batch", min=1, max=1024)
    with torch.no_grad():
        _export(
            DenoiserGraph(policy, plan).eval(),
            (
                torch.zeros((2, config.obs_steps, FEATURE_DIM)),
                torch.zeros((2, config.obs_steps, 2)),
                torch.zeros((plan.noise_draws, 2, config.horizon, 3)),
            ),
            tmp,
            ["features", "encoders", "noise"],
            ["chunk"],
            {"features": {0: batch}, "encoders": {0: batch}, "noise": {1: batch}},
        )
    tmp.replace(path)  # atomic: a concurrent reader sees no half-written graph
    return path


class DenoiserSession:
    """An ONNX Runtime session of the denoiser graph, called with torch tensors."""

    def __init__(self, path: str | Path, threads: int = 1):
        require_onnx("the ONNX runner", ("onnxruntime",))
        self.session = _session(Path(path), threads)

    def __call__(self, features, encoders, noise) -> torch.Tensor:
        feed = {
            "features": np.ascontiguousarray(features.cpu().numpy(), dtype=np.float32),
            "encoders": np.ascontiguousarray(encoders.cpu().numpy(), dtype=np.float32),
            "noise": np.ascontiguousarray(torch.as_tensor(noise).cpu().numpy(), dtype=np.float32),
        }
        return torch.from_numpy(self.session.run(None, feed)[0])


def cached_denoiser(policy: DiffusionPolicy, plan: SamplerPlan) -> Path:
    """The policy's denoiser graph, exported once per policy content and kept in `cache_dir`
    (in a temporary folder when that cannot be written)."""
    name = f"{_fingerprint(policy, plan)}.onnx"
    path = cache_dir() / "denoisers" / name
    if path.is_file():
        return path
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError:
        path = Path(tempfile.mkdtemp(prefix="hannes_denoiser_")) / name
    return export_denoiser(policy, plan, path)


def denoiser_session(policy: DiffusionPolicy, plan: SamplerPlan) -> DenoiserSession:
    """The policy's denoiser on ONNX Runtime (see `cached_denoiser`)."""
    return DenoiserSession(cached_denoiser(policy, plan))


def _session(path: Path, threads: int):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3
    # ORT's pool threads spin between runs by default, stealing the cores torch's own threads
    # (or the control loop) need: eager torch with 2 threads went from ~0.2 s to ~2 s per
    # prediction in a process holding a spinning 2-thread session on the 2-core machine.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def export_checkpoint(checkpoint: str | Path, out: str | Path, fmt: str = "onnx") -> Path:
    if fmt not in FORMATS:
        raise HannesError(f"unknown export format {fmt!r}; formats: {', '.join(FORMATS)}")
    from .checkpoint import read_metadata

    meta = read_metadata(checkpoint)
    policy = load_policy(checkpoint)
    return export_onnx(policy, out, metadata=meta)


class OnnxPolicy(FeatureCachingPolicy):
    """Runs an export folder on ONNX Runtime's CPU provider; the API is `FastPolicy`'s
    (`predict`, `observe`, `features`, `draw_noise`), the actions are PyTorch's."""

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
        self.encoder = _session(folder / ENCODER_FILE, threads)
        # the loop's operations are tiny: one thread, no hand-offs to a pool
        self.denoiser = DenoiserSession(folder / DENOISER_FILE, 1)

    def encode(self, frames) -> torch.Tensor:
        from .fast import as_frames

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
