"""The denoiser as an ONNX graph on ONNX Runtime: exported once per policy content, cached.

Everything after the image encoder (condition, the fused sampling loop unrolled, both
normalizations) as one graph: features (B, To, 512), encoder ticks (B, To, 2) and the pre-drawn
noise -> the action chunk in device units. FastPolicy runs its loop on it
(``denoiser="onnxruntime"``) and `onnx_export` ships it in an export folder; both depend on this
module, not on each other.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import json
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import HannesError
from ..folders import file_written_atomically
from .cache import cache_dir
from .diffusion import DiffusionPolicy, anchor_hand
from .fused_denoiser import FusedDenoiser
from .sampler import SamplerPlan

OPSET = 18
#: The export format's version (`onnx_export` writes it into onnx_policy.json); part of a
#: cached graph's fingerprint, so a new format exports the denoiser again.
FORMAT_VERSION = 1


def require_onnx(what: str, modules: tuple[str, ...] = ("onnx", "onnxscript")) -> None:
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise HannesError(
            f"{what} needs {', '.join(missing)} (not installed): "
            "pip install onnx onnxscript onnxruntime, or -e '.[policy]'"
        )


def onnx_available() -> bool:
    """Whether the ONNX denoiser can be built here (exporter and runtime installed)."""
    return all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "onnxruntime"))


class DenoiserGraph(nn.Module):
    """Condition, the fused sampling loop, unnormalization and the hand's anchor
    (`anchor_hand`): everything after the encoder, so the graph gives device units."""

    def __init__(self, policy: DiffusionPolicy, plan: SamplerPlan):
        super().__init__()
        self.denoiser = FusedDenoiser(policy.unet, plan)
        self.config = policy.config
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
        return anchor_hand((chunk - self.act_offset) / self.act_scale, encoders, self.config)


def export_graph(module: nn.Module, args: tuple, path: Path, names, outputs, dynamic) -> None:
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


def on_cpu(policy: DiffusionPolicy) -> DiffusionPolicy:
    """The policy in eval mode on the CPU (a copy when it lives elsewhere)."""
    if next(policy.parameters()).device.type != "cpu":
        policy = copy.deepcopy(policy).cpu()
    return policy.eval()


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
    policy = on_cpu(policy)
    config = policy.config
    batch = torch.export.Dim("batch", min=1, max=1024)
    with torch.no_grad(), file_written_atomically(path) as tmp:  # readers see no half graph
        export_graph(
            DenoiserGraph(policy, plan).eval(),
            (
                torch.zeros((2, config.obs_steps, policy.frame_feature_dim)),
                torch.zeros((2, config.obs_steps, policy.lowdim_dim)),
                torch.zeros((plan.noise_draws, 2, config.horizon, 3)),
            ),
            tmp,
            ["features", "encoders", "noise"],
            ["chunk"],
            {"features": {0: batch}, "encoders": {0: batch}, "noise": {1: batch}},
        )
    return path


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


def ort_session(path: Path, threads: int):
    """An ONNX Runtime CPU session of the graph at `path`, its pool threads not spinning."""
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


class DenoiserSession:
    """An ONNX Runtime session of the denoiser graph, called with torch tensors."""

    def __init__(self, path: str | Path, threads: int = 1):
        require_onnx("the ONNX runner", ("onnxruntime",))
        self.session = ort_session(Path(path), threads)

    def __call__(self, features, encoders, noise) -> torch.Tensor:
        feed = {
            "features": np.ascontiguousarray(features.cpu().numpy(), dtype=np.float32),
            "encoders": np.ascontiguousarray(encoders.cpu().numpy(), dtype=np.float32),
            "noise": np.ascontiguousarray(torch.as_tensor(noise).cpu().numpy(), dtype=np.float32),
        }
        return torch.from_numpy(self.session.run(None, feed)[0])


def denoiser_session(policy: DiffusionPolicy, plan: SamplerPlan) -> DenoiserSession:
    """The policy's denoiser on ONNX Runtime (see `cached_denoiser`)."""
    return DenoiserSession(cached_denoiser(policy, plan))
