"""Real-time inference: the sampling loop fused, the encoder prepacked and cached per frame.

`FastPolicy` wraps a trained `DiffusionPolicy` (same weights, nothing retrained) and predicts the
same chunk faster; its parts live in their own modules:

- `sampler`: the scheduler's per-step coefficients (`SamplerPlan`), and the noise drawn up front
  in the order diffusers' sampler draws it (the initial chunk, then one tensor per DDPM step
  with t > 0), so for the same generator the actions equal the eager ones.
- `fused_denoiser`: the denoising loop as one module, the diffusion-step part of every FiLM
  layer precomputed, the observation part one matrix product per `predict`. At batch 1 the loop
  is ~100 tiny operations per step, bound by per-operation overhead, so on a CPU it runs by
  default in C++ (`native_denoiser`, compiled once with the system's g++), else in ONNX Runtime
  (`onnx_denoiser`), else in torch.
- `packed_encoder`: the ResNet-18 with its convolution weights prepacked for oneDNN,
  channels-last, in fp32 (mode ``exact``) or bf16 on AMX (mode ``fast``, actions within 1 % of
  each DoF's range).
- `cuda_graphs`: on a GPU the encoder and the loop are replayed as CUDA graphs (unverified
  here: written and reviewed, not run; nothing in the tests needs a GPU).

Frames can be encoded as they arrive (`observe(frame, key)`), so that at prediction time only
the newest frame is on the critical path (`predict(..., frame_keys=...)`). The whole policy also
exports to ONNX (`onnx_export`: `hannes export`, `OnnxPolicy`).
"""

from __future__ import annotations

import copy
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence

import numpy as np
import torch

from ..device import DOFS
from ..errors import HannesError
from .config import PolicyConfig
from .cuda_graphs import CudaGraphed
from .diffusion import ActionPrediction, DiffusionPolicy, anchor_hand
from .fused_denoiser import FusedDenoiser
from .native_denoiser import NativeDenoiser, native_available
from .onnx_denoiser import denoiser_session, onnx_available
from .packed_encoder import PackedEncoder
from .roll_estimator import RollEstimator
from .sampler import SamplerPlan, draw_noise, sampler_plan

MODES = ("exact", "fast")
#: Where the sampling loop runs. "auto": on a CPU "native" (C++, built once with the system's
#: g++), else "onnxruntime" when installed, else "torch"; on a GPU "torch" (CUDA graphs).
DENOISERS = ("auto", "native", "onnxruntime", "torch")


def as_observation_frames(images) -> torch.Tensor:
    """Observation images as (B, To, 3, H, W), without copying when possible. Accepts that, or
    (B, To, H, W, 3), or one observation (To, H, W, 3) / (To, 3, H, W); numpy or torch."""
    if isinstance(images, np.ndarray):
        images = torch.from_numpy(images)
    if images.ndim == 4:
        images = images.unsqueeze(0)
    if images.ndim != 5:
        raise HannesError(
            f"images must be (B, To, 3, H, W) or (To, H, W, 3), got {tuple(images.shape)}"
        )
    if images.shape[2] != 3 and images.shape[-1] == 3:
        images = images.permute(0, 1, 4, 2, 3)  # channels-last frames: a free view
    return images


def as_frames(frames) -> torch.Tensor:
    """Frames as (N, 3, H, W): from that, (N, H, W, 3), or one frame (3, H, W) / (H, W, 3)."""
    if isinstance(frames, np.ndarray):
        frames = torch.from_numpy(frames)
    if frames.ndim == 3:
        frames = frames.unsqueeze(0)
    if frames.ndim != 4:
        raise HannesError(f"frames must be (N, 3, H, W) or (N, H, W, 3), got {tuple(frames.shape)}")
    if frames.shape[1] != 3 and frames.shape[-1] == 3:
        frames = frames.permute(0, 3, 1, 2)
    return frames


def as_encoders(encoders) -> torch.Tensor:
    """Low-dimensional inputs (encoder readings, with `ps_turn_input` then the P/S turn) as
    (B, To, 2 or 3) float32 (one observation (To, 2 or 3) is batch 1)."""
    encoders = torch.as_tensor(encoders)
    if encoders.ndim == 2:
        encoders = encoders.unsqueeze(0)
    return encoders.float()


class FeatureCachingPolicy:
    """What every fast runner shares: input shapes, the per-frame feature cache, the noise.

    Subclasses give `config`, `plan`, `device`, `mode`, `encode(frames)` and
    `_actions(features, encoders, noise)` (device units)."""

    config: PolicyConfig
    plan: SamplerPlan
    device: torch.device
    mode: str  # the inference path's name, as the controller's trials record it

    def __init__(self, cache_frames: int):
        if cache_frames < 1:
            raise HannesError("cache_frames must be >= 1")
        self.cache_frames = cache_frames
        self._cache: OrderedDict[Hashable, torch.Tensor] = OrderedDict()
        self._lock = threading.Lock()  # observe() and predict() may run in different threads

    def encode(self, frames) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _actions(self, features, encoders, noise) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError

    def observe(self, frame, key: Hashable) -> torch.Tensor:
        """Encode one arriving frame and keep its features under `key` (e.g. its timestamp);
        a key seen before is not encoded again."""
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        features = self.encode(frame)[0]
        self._remember(key, features)
        return features

    def _remember(self, key: Hashable, features: torch.Tensor) -> None:
        with self._lock:
            self._cache[key] = features
            self._cache.move_to_end(key)
            while len(self._cache) > self.cache_frames:
                self._cache.popitem(last=False)

    def clear_cache(self) -> None:
        with self._lock:
            self._cache.clear()

    def features(self, images, frame_keys: Sequence[Hashable] | None = None) -> torch.Tensor:
        """(B, To, frame_feature_dim) features of an observation. With `frame_keys` (batch 1,
        one key per frame), frames observed before under the same key come from the cache, the
        others are encoded (together) and kept."""
        frames = as_observation_frames(images)
        b, to = frames.shape[:2]
        if frame_keys is None:
            return self.encode(frames.flatten(0, 1)).reshape(b, to, -1)
        if b != 1 or len(frame_keys) != to:
            raise HannesError(f"frame_keys needs batch 1 and one key per frame ({to})")
        with self._lock:
            known = {k: self._cache[k] for k in frame_keys if k in self._cache}
        missing = [i for i, k in enumerate(frame_keys) if k not in known]
        if missing:
            new = self.encode(frames[0, missing])
            for i, f in zip(missing, new, strict=True):
                self._remember(frame_keys[i], f)
                known[frame_keys[i]] = f
        with self._lock:
            for k in frame_keys:
                if k in self._cache:
                    self._cache.move_to_end(k)
        return torch.stack([known[k] for k in frame_keys]).unsqueeze(0)

    def draw_noise(self, batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """The noise `DiffusionPolicy.predict` would draw from `generator`, drawn up front."""
        shape = (batch, self.config.horizon, len(DOFS))
        return draw_noise(self.plan, shape, generator, self.device)

    def predict(
        self,
        images,
        encoders,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
        frame_keys: Sequence[Hashable] | None = None,
    ) -> ActionPrediction:
        """As `DiffusionPolicy.predict` (same generator, same noise, same draws), and also for
        one observation ((To, H, W, 3) frames, (To, 2) encoders) and with `frame_keys`."""
        with torch.inference_mode():
            features = self.features(images, frame_keys)
            encoders = as_encoders(encoders)
            if noise is None:
                noise = self.draw_noise(len(features), generator)
            chunk = self._actions(features, encoders, noise)
        return ActionPrediction(chunk=chunk, executed=chunk[:, self.config.executed_slice])


class FastPolicy(FeatureCachingPolicy):
    """A `DiffusionPolicy` for inference: same weights, same actions (mode ``exact``) or
    within 1 % of each DoF's range (mode ``fast``: bf16 encoder), several times faster.

    Frames are the policy's images: uint8 RGB, (3, H, W) or (H, W, 3) as the camera gives them.
    Real-time use: `observe(frame, key=timestamp)` as each frame arrives, and
    `predict(last_frames, encoders, frame_keys=(t_prev, t_now))` when actions are due; the
    frames already observed are not encoded again. On CUDA the encoder and the sampling loop are
    replayed as CUDA graphs (`cuda_graphs=True`). Built from the policy's weights as they are:
    make a new one after changing them."""

    def __init__(
        self,
        policy: DiffusionPolicy,
        mode: str = "exact",
        device: str | torch.device | None = None,
        cache_frames: int = 16,
        cuda_graphs: bool = True,
        denoiser: str = "auto",
        sampler: str | None = None,
        steps: int | None = None,
    ):
        super().__init__(cache_frames)
        if denoiser not in DENOISERS:
            raise HannesError(f"unknown denoiser {denoiser!r}; choose from {', '.join(DENOISERS)}")
        if mode not in MODES:
            raise HannesError(f"unknown inference mode {mode!r}; modes: {', '.join(MODES)}")
        own = next(policy.parameters()).device
        self.device = torch.device(device) if device is not None else own
        if self.device != own:
            policy = copy.deepcopy(policy).to(self.device)
        self.policy = policy.eval()
        self.mode = mode
        self.config = policy.config
        self.plan = sampler_plan(policy, sampler, steps)
        self.denoiser = FusedDenoiser(policy.unet, self.plan).to(self.device).eval()
        dtype = torch.bfloat16 if mode == "fast" else torch.float32
        if self.device.type == "cuda" and mode == "fast" and not torch.cuda.is_bf16_supported():
            dtype = torch.float16
        self.encoder = PackedEncoder(policy.vision, dtype, self.device)
        if policy.roll_estimator is not None:
            self.encoder = WithRollReading(self.encoder, policy.roll_estimator)
        zero = torch.zeros((), dtype=torch.float32)
        scale, offset = policy.encoder_affine(zero)
        self._enc_scale, self._enc_offset = scale.to(self.device), offset.to(self.device)
        scale, offset = policy.normalizer.action._scale_offset(zero)
        self._act_scale, self._act_offset = scale.to(self.device), offset.to(self.device)
        self._encode: Callable[[torch.Tensor], torch.Tensor] = self.encoder
        self._denoise: Callable[..., torch.Tensor] = self.denoiser
        self.cuda_graphs = bool(cuda_graphs and self.device.type == "cuda")
        if self.cuda_graphs:
            self._encode = CudaGraphed(self.encoder)
            self._denoise = CudaGraphed(self.denoiser)
        self.denoiser_backend = loop_backend(denoiser, self.device)
        self._session = None
        if self.denoiser_backend == "native":
            self._denoise = NativeDenoiser(self.denoiser)
        elif self.denoiser_backend == "onnxruntime":
            self._session = denoiser_session(policy, self.plan)

    def encode(self, frames) -> torch.Tensor:
        """(N, 3, H, W) or (N, H, W, 3) uint8 frames -> (N, frame_feature_dim) fp32 features."""
        with torch.inference_mode():
            return self._encode(as_frames(frames).to(self.device, non_blocking=True))

    def condition(self, features: torch.Tensor, encoders) -> torch.Tensor:
        """(B, To, frame_feature_dim) features and (B, To, 2 or 3) low-dimensional inputs ->
        (B, cond_dim), as `DiffusionPolicy.global_condition` computes it."""
        encoders = as_encoders(encoders).to(self.device)
        lowdim = encoders * self._enc_scale + self._enc_offset
        return torch.cat((features, lowdim), dim=-1).reshape(len(features), -1)

    def sample(self, cond: torch.Tensor, generator=None, noise=None) -> torch.Tensor:
        """Normalized (B, horizon, 3) chunk, as `DiffusionPolicy.sample`."""
        with torch.inference_mode():
            if noise is None:
                noise = self.draw_noise(len(cond), generator)
            return self._denoise(cond, noise.to(self.device, non_blocking=True))

    def _actions(self, features, encoders, noise) -> torch.Tensor:
        if self._session is not None:
            return self._session(features, encoders, noise)
        chunk = self.sample(self.condition(features, encoders), noise=noise)
        return anchor_hand((chunk - self._act_offset) / self._act_scale, encoders, self.config)


class WithRollReading:
    """The packed encoder's features, then the roll estimator's reading: what
    `DiffusionPolicy.encode_frames` gives. The estimator runs eager in fp32 (a few small
    convolutions beside the ResNet)."""

    def __init__(self, encoder: PackedEncoder, estimator: RollEstimator):
        self.encoder = encoder
        self.estimator = estimator.eval()

    def __call__(self, frames: torch.Tensor) -> torch.Tensor:
        return torch.cat((self.encoder(frames), self.estimator(frames)), dim=-1)


def loop_backend(denoiser: str, device: torch.device) -> str:
    """Where the sampling loop runs for a `DENOISERS` choice on `device` ("auto" resolved)."""
    cpu = device.type == "cpu"
    if denoiser == "auto":
        if cpu and native_available():
            return "native"
        if cpu and onnx_available():
            return "onnxruntime"
        return "torch"
    if denoiser in ("native", "onnxruntime") and not cpu:
        raise HannesError(f"the {denoiser} denoiser runs on the CPU only")
    return denoiser
