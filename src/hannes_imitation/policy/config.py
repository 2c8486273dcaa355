"""The policy's one configuration: model, diffusion and training settings as plain data.

Defaults are the paper's values (Sec. III-C; the authors' `scripts/train.py` in
hsp-iit/HannesImitation). Where the authors' code differs the code's choice is an option:
``batch_size=128``, ``vision_norm="batch"``. The config is validated on construction and saved
as JSON beside every checkpoint, so a run is described by one file.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass
from typing import Any

from ..device import CAMERA
from ..errors import HannesError
from .precision import PRECISIONS

VISION_NORMS = ("group", "batch")
VISION_BACKBONES = ("resnet18", "resnet10")  # resnet10: one BasicBlock per stage, for CPUs
IMAGE_NORMS = ("imagenet", "authors")  # "authors": [-1, 1] then ImageNet (their checkpoints)
SAMPLERS = ("ddpm", "ddim")
BETA_SCHEDULES = ("squaredcos_cap_v2", "linear", "scaled_linear")
PREDICTION_TYPES = ("epsilon", "sample")


@dataclass(frozen=True)
class PolicyConfig:
    # Horizons: observe To steps, predict Tp, execute Ta starting at index To-1. The observed
    # steps are `obs_stride` control periods apart (the paper: consecutive), the newest at To-1.
    obs_steps: int = 2
    obs_stride: int = 1
    horizon: int = 8
    action_steps: int = 4
    # Vision: ResNet-18 from scratch on images of `image_shape` (H, W); stored frames of another
    # size are resized. `crop_shape` enables random crops in training (centre crop at inference).
    image_shape: tuple[int, int] = (CAMERA.policy_height, CAMERA.policy_width)
    vision_norm: str = "group"
    image_norm: str = "imagenet"
    crop_shape: tuple[int, int] | None = None
    vision_backbone: str = "resnet18"
    # Colour jitter in training (none in the paper): brightness, contrast and saturation factors
    # in 1 +- `colour_jitter`, hue turned by up to +-`hue_jitter` of a turn, one draw per sample.
    colour_jitter: float = 0.0
    hue_jitter: float = 0.0
    # Auxiliary target (none in the paper): with a weight above 0, a linear head regresses
    # gravity's direction in the palm camera's frame (privileged, recorded only by the
    # simulation) from each frame's features, and its mean squared error, times the weight, is
    # added to the denoising loss. It asks the encoder to read the camera's roll, which the
    # device has no encoder for.
    gravity_loss_weight: float = 0.0
    # True (none in the paper): a small CNN of its own (`roll_estimator`) regresses the same
    # privileged direction from each observed frame, and the denoiser receives its reading
    # (detached) beside the image features: the roll given to the wrist's decision without
    # asking the ResNet's features for it.
    roll_estimator: bool = False
    # False: the encoder readings are masked out of the observation (the policy sees images
    # alone), the ablation that tests for causal confusion from the hand's own encoder.
    encoder_inputs: bool = True
    # False: the hand's encoder alone is masked out (F/E's stays): a chunk cannot anchor its
    # closure on the hand's own lagging reading (finding 38), so it must read it from the frames.
    hand_encoder_input: bool = True
    # True: the hand's actions are offsets from its newest encoder reading, added back on every
    # inference path (`anchor_hand`); the chunk learns the lead the expert's commands keep over
    # the lagging motor (finding 38) instead of re-deriving it from the reading each re-plan.
    relative_hand_action: bool = False
    # True (none in the paper): the P/S turn since the trial began, dead-reckoned from the P/S
    # commands the hand received (`data/ps_turn.py`; the controller sums those it sends), is a
    # third low-dimensional input beside the two encoders. P/S has no encoder: without it a
    # turn made while the object is out of view leaves no trace in what the policy observes.
    ps_turn_input: bool = False
    # 0 (the paper): windows drawn uniformly. Up to 1: each window's draw weighted by its
    # episode's P/S turn direction, (share of that direction)^-turn_balance, so that at 1 the
    # windows of demos that supinate (a side grasp from a pronated start, 23 % of v40's store)
    # are drawn as often as those that pronate (`data/ps_turn.turn_balance_weights`).
    turn_balance: float = 0.0
    # Denoiser: conditional 1-D U-Net (diffusion_policy's ConditionalUnet1D).
    down_dims: tuple[int, ...] = (32, 64)
    kernel_size: int = 3
    n_groups: int = 8
    step_embed_dim: int = 32
    cond_predict_scale: bool = True
    # Diffusion (diffusers schedulers).
    num_train_timesteps: int = 10
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    prediction_type: str = "epsilon"
    sampler: str = "ddpm"
    # Training. `noisings_per_sample`: (noise, diffusion step) pairs per sample, all conditioned on
    # one encoding of its observation; the image encoder, most of a step's cost, runs once.
    noisings_per_sample: int = 1
    batch_size: int = 256
    epochs: int = 100
    lr: float = 1e-4
    weight_decay: float = 2e-4
    warmup_steps: int = 500
    val_ratio: float = 0.2
    split_seed: int = 72
    seed: int = 0
    ema: bool = False
    ema_power: float = 0.75
    # "auto": bf16 autocast where the hardware has native bf16, else fp32 ("no"); a run saves
    # the resolved value (policy.precision)
    mixed_precision: str = "auto"
    grad_clip: float | None = None
    num_workers: int = 4

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _coerce(f.name, getattr(self, f.name)))
        problems = self._problems()
        if problems:
            raise HannesError("invalid policy config: " + "; ".join(problems))

    def _problems(self) -> list[str]:
        p = []
        positive = ("obs_steps", "obs_stride", "horizon", "action_steps", "kernel_size")
        positive += ("n_groups",)
        positive += ("step_embed_dim", "num_train_timesteps", "num_inference_steps")
        positive += ("batch_size", "epochs")
        p += [f"{name} must be >= 1" for name in positive if getattr(self, name) < 1]
        if self.obs_steps - 1 + self.action_steps > self.horizon:
            p.append(
                f"obs_steps - 1 + action_steps ({self.obs_steps - 1 + self.action_steps}) must "
                f"not exceed horizon ({self.horizon}): the executed actions must be predicted"
            )
        factor = 2 ** (len(self.down_dims) - 1)
        if not self.down_dims:
            p.append("down_dims must not be empty")
        elif self.horizon % factor:
            p.append(
                f"horizon {self.horizon} must be divisible by {factor}: the U-Net halves the "
                f"time axis {len(self.down_dims) - 1} time(s)"
            )
        if any(d % self.n_groups for d in self.down_dims):
            p.append(f"every down_dims entry must be divisible by n_groups={self.n_groups}")
        if self.kernel_size % 2 == 0:
            p.append("kernel_size must be odd (same-length convolutions)")
        if self.step_embed_dim % 2:
            p.append("step_embed_dim must be even (sine and cosine halves)")
        if min(self.image_shape) < 16:
            p.append("image_shape must be at least 16x16")
        if self.crop_shape is not None and (
            self.crop_shape[0] > self.image_shape[0] or self.crop_shape[1] > self.image_shape[1]
        ):
            p.append(f"crop_shape {self.crop_shape} must fit in image_shape {self.image_shape}")
        if not (0.0 <= self.colour_jitter <= 1.0 and 0.0 <= self.hue_jitter <= 0.5):
            p.append("colour_jitter must be in [0, 1] and hue_jitter in [0, 0.5] (of a turn)")
        if not 0.0 <= self.turn_balance <= 1.0:
            p.append("turn_balance must be in [0, 1]")
        if not self.gravity_loss_weight >= 0.0:
            p.append("gravity_loss_weight must be at least 0")
        if self.roll_estimator and self.gravity_loss_weight > 0:
            p.append("roll_estimator and gravity_loss_weight both read the roll: choose one")
        if self.num_inference_steps > self.num_train_timesteps:
            p.append("num_inference_steps must not exceed num_train_timesteps")
        if self.sampler == "ddpm" and self.num_inference_steps != self.num_train_timesteps:
            p.append("the ddpm sampler runs every train step: use sampler=ddim for fewer steps")
        for name, allowed in (
            ("vision_norm", VISION_NORMS),
            ("vision_backbone", VISION_BACKBONES),
            ("image_norm", IMAGE_NORMS),
            ("sampler", SAMPLERS),
            ("mixed_precision", PRECISIONS),
            ("beta_schedule", BETA_SCHEDULES),
            ("prediction_type", PREDICTION_TYPES),
        ):
            if getattr(self, name) not in allowed:
                p.append(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if not 0.0 < self.val_ratio < 1.0:
            p.append("val_ratio must be in (0, 1)")
        if self.lr <= 0 or self.weight_decay < 0 or self.warmup_steps < 0:
            p.append("lr must be > 0, weight_decay and warmup_steps >= 0")
        if not 0.0 < self.ema_power <= 1.0:
            p.append("ema_power must be in (0, 1]")
        if self.grad_clip is not None and self.grad_clip <= 0:
            p.append("grad_clip must be > 0 (or null for no clipping)")
        if self.num_workers < 0:
            p.append("num_workers must be >= 0")
        if self.noisings_per_sample < 1:
            p.append("noisings_per_sample must be >= 1")
        return p

    @property
    def obs_lags(self) -> tuple[int, ...]:
        """How many steps before the newest each observed step is, oldest first."""
        return tuple(self.obs_stride * k for k in range(self.obs_steps - 1, -1, -1))

    @property
    def executable_steps(self) -> int:
        """Actions a chunk holds from index To-1 on: the most Ta may be at inference."""
        return self.horizon - self.obs_steps + 1

    @property
    def executed_slice(self) -> slice:
        """Indices of the executed actions within a predicted chunk (To-1 .. To-1+Ta)."""
        return slice(self.obs_steps - 1, self.obs_steps - 1 + self.action_steps)

    @property
    def reads_gravity(self) -> bool:
        """Whether training needs the store's camera gravity: an auxiliary head or the roll
        estimator reads it."""
        return self.gravity_loss_weight > 0 or self.roll_estimator

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> PolicyConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise HannesError(f"unknown policy config key(s): {', '.join(unknown)}")
        return cls(**values)

    @classmethod
    def from_json(cls, text: str) -> PolicyConfig:
        try:
            values = json.loads(text)
        except json.JSONDecodeError as exc:
            raise HannesError(f"policy config is not valid JSON: {exc}") from exc
        if not isinstance(values, dict):
            raise HannesError("policy config JSON must be an object")
        return cls.from_dict(values)

    def with_overrides(self, assignments: list[str]) -> PolicyConfig:
        """Apply command-line `key=value` assignments; values are JSON (bare words are strings)."""
        values = self.to_dict()
        for item in assignments:
            key, sep, raw = item.partition("=")
            if not sep or not key:
                raise HannesError(f"--set expects key=value, got {item!r}")
            if key not in values:
                raise HannesError(f"unknown policy config key {key!r}")
            try:
                values[key] = json.loads(raw)
            except json.JSONDecodeError:
                values[key] = raw
        return PolicyConfig.from_dict(values)


_HINTS = typing.get_type_hints(PolicyConfig)


def _coerce(name: str, value: Any) -> Any:
    """Check a field's type and convert JSON forms (lists, ints for floats) to the declared one."""
    hint = _HINTS[name]
    args = typing.get_args(hint)
    optional = type(None) in args
    if value is None:
        if optional:
            return None
        raise HannesError(f"policy config {name} must not be null")
    base = next((a for a in args if a is not type(None)), hint) if optional else hint
    origin = typing.get_origin(base) or base
    try:
        if origin is tuple:
            if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in value
            ):
                raise TypeError
            item_args = typing.get_args(base)
            if Ellipsis not in item_args and len(value) != len(item_args):
                raise TypeError
            return tuple(value)
        if origin is bool:
            if not isinstance(value, bool):
                raise TypeError
            return value
        if origin is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError
            return value
        if origin is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError
            return float(value)
        if origin is str:
            if not isinstance(value, str):
                raise TypeError
            return value
    except TypeError:
        raise HannesError(
            f"policy config {name} must be {_describe(hint)}, got {value!r}"
        ) from None
    raise AssertionError(f"unhandled config type {hint}")


def _describe(hint) -> str:
    return hint.__name__ if isinstance(hint, type) else str(hint).replace("typing.", "")


PRESETS: dict[str, PolicyConfig] = {
    "paper": PolicyConfig(),
    # A 2-core CPU in ~30 min on a 60-demo store: half-resolution images (4x fewer ResNet
    # FLOPs), batch 64 with a higher lr, warm-up and epochs scaled to a small store, EMA on for a
    # steadier small-batch model. From docs/ablations.md: ResNet-10 (as good per step, 1.65x
    # faster) and 4 noisings per sample (the hand error where open halved at the same steps and
    # cost). Horizons and diffusion are the paper's.
    "cpu-small": PolicyConfig(
        image_shape=(48, 64),
        vision_backbone="resnet10",
        noisings_per_sample=4,
        batch_size=64,
        epochs=25,
        lr=3e-4,
        warmup_steps=50,
        ema=True,
        num_workers=1,
    ),
}


def preset(name: str) -> PolicyConfig:
    if name not in PRESETS:
        raise HannesError(f"unknown preset {name!r}; presets: {', '.join(PRESETS)}")
    return PRESETS[name]
