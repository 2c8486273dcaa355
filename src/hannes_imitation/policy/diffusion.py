"""The Diffusion Policy: observations -> global condition -> denoised action chunk.

Training perturbs normalized action chunks with the scheduler's noise at a random step and
regresses the noise (epsilon) or the clean chunk; inference starts from Gaussian noise and runs
the scheduler's reverse steps. Schedulers are diffusers' (DDPM by default, DDIM as an option),
so the sampling formulas are the published ones, not a re-derivation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn

from ..device import DOFS, ENCODED_DOFS, HAND, WRIST_PS_RANGE_DEG
from .augment import ColourJitter
from .config import PolicyConfig
from .normalizer import PolicyNormalizer
from .roll_estimator import GRAVITY_DIM, RollEstimator
from .unet import ConditionalUnet1D
from .vision import FEATURE_DIM, ImageEncoder, unit_float


@dataclass(frozen=True)
class ActionPrediction:
    """A predicted chunk in device units, [hand, wrist_FE, wrist_PS] on the last axis."""

    chunk: torch.Tensor  # (B, horizon, 3): the whole prediction
    executed: torch.Tensor  # (B, action_steps, 3): the part to execute, from index To-1


def anchor_hand(chunk: torch.Tensor, encoders: torch.Tensor, config: PolicyConfig, sign: int = 1):
    """With `relative_hand_action`, the chunk's hand column shifted by the newest hand encoder
    reading: +1 turns predicted offsets into device units, within the hand's range (as the
    clipped sample of an absolute policy is), -1 turns recorded actions into the offsets the
    denoiser learns. Without it, the chunk unchanged."""
    if not config.relative_hand_action:
        return chunk
    reading = ENCODED_DOFS.index(HAND)
    hand = torch.tensor([d is HAND for d in DOFS], device=chunk.device)
    shifted = chunk + sign * encoders[:, -1:, reading : reading + 1].to(chunk) * hand
    if sign < 0:
        return shifted
    return torch.where(hand, shifted.clamp(HAND.low, HAND.high), shifted)


def make_scheduler(config: PolicyConfig, sampler: str = "ddpm") -> DDPMScheduler | DDIMScheduler:
    kwargs = dict(
        num_train_timesteps=config.num_train_timesteps,
        beta_schedule=config.beta_schedule,
        clip_sample=config.clip_sample,
        prediction_type=config.prediction_type,
    )
    if sampler == "ddim":
        return DDIMScheduler(**kwargs)
    return DDPMScheduler(**kwargs, variance_type="fixed_small")


#: the dead-reckoned P/S turn's scale in the condition: the joint's span maps to [-1, 1]
PS_TURN_SCALE = 2.0 / (WRIST_PS_RANGE_DEG[1] - WRIST_PS_RANGE_DEG[0])


class DiffusionPolicy(nn.Module):
    """Batch inputs: images (B, To, 3, H, W) uint8 or [0, 1] float, encoders (B, To,
    `lowdim_dim`): the two encoders in ticks, then with `ps_turn_input` the dead-reckoned P/S
    turn in degrees (`data.windows.observed_lowdim`); actions (B, horizon, 3) in device
    units."""

    def __init__(self, config: PolicyConfig, normalizer: PolicyNormalizer):
        super().__init__()
        self.config = config
        self.normalizer = normalizer
        self.vision = ImageEncoder(
            config.image_shape,
            config.vision_norm,
            config.crop_shape,
            config.image_norm,
            config.vision_backbone,
        )
        self.colour_jitter = ColourJitter(config.colour_jitter, config.hue_jitter)
        self.roll_estimator = RollEstimator(config.image_shape) if config.roll_estimator else None
        #: per frame: the image features, then with the roll estimator its gravity direction
        self.frame_feature_dim = FEATURE_DIM + (GRAVITY_DIM if config.roll_estimator else 0)
        #: per frame: the encoders, then with `ps_turn_input` the dead-reckoned P/S turn
        self.lowdim_dim = len(ENCODED_DOFS) + int(config.ps_turn_input)
        self.obs_feature_dim = self.frame_feature_dim + self.lowdim_dim
        self.unet = ConditionalUnet1D(
            input_dim=len(DOFS),
            global_cond_dim=self.obs_feature_dim * config.obs_steps,
            step_embed_dim=config.step_embed_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
            cond_predict_scale=config.cond_predict_scale,
        )
        # Only trained (and saved) when the config weights the auxiliary target; never used
        # in inference.
        self.gravity_head = nn.Linear(FEATURE_DIM, 3) if config.gravity_loss_weight > 0 else None
        self.train_scheduler = make_scheduler(config)
        self.sample_scheduler = make_scheduler(config, config.sampler)

    def encoder_affine(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(scale, offset) that map encoder ticks (and the P/S turn's degrees) to the
        condition's inputs; zeros where the config masks an encoder out. Every inference path
        conditions through this."""
        scale, offset = self.normalizer.encoders._scale_offset(like)
        kept = torch.tensor([self._encoder_observed(d) for d in ENCODED_DOFS]).to(scale)
        scale, offset = scale * kept, offset * kept
        if self.config.ps_turn_input:
            scale = torch.cat((scale, torch.full_like(scale[:1], PS_TURN_SCALE)))
            offset = torch.cat((offset, torch.zeros_like(offset[:1])))
        return scale, offset

    def _encoder_observed(self, dof) -> bool:
        if not self.config.encoder_inputs:
            return False
        return dof is not HAND or self.config.hand_encoder_input

    def global_condition(self, images: torch.Tensor, encoders: torch.Tensor) -> torch.Tensor:
        """Per step: the frame's features (`frame_feature_dim`) then the normalized encoders;
        steps concatenated."""
        return self._condition(self.frame_features(images), encoders)

    def frame_features(self, images: torch.Tensor) -> torch.Tensor:
        """(B, To, frame_feature_dim) features of each observed frame."""
        b, to = images.shape[:2]
        return self.encode_frames(images.flatten(0, 1)).reshape(b, to, self.frame_feature_dim)

    def encode_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) frames -> (N, frame_feature_dim): what every inference path caches."""
        return self._encode_frames(frames)[0]

    def _encode_frames(self, frames: torch.Tensor):
        """The features, and the roll estimator's reading with its gradient (None without
        one); the features carry the reading detached, so the denoiser's loss leaves it."""
        features = self.vision(frames)
        if self.roll_estimator is None:
            return features, None
        gravity = self.roll_estimator(frames)
        return torch.cat((features, gravity.detach().to(features)), dim=-1), gravity

    def _condition(self, features: torch.Tensor, encoders: torch.Tensor) -> torch.Tensor:
        scale, offset = self.encoder_affine(encoders.float())
        lowdim = encoders.float() * scale + offset
        return torch.cat((features, lowdim), dim=-1).reshape(len(features), -1)

    def read_gravity(self, images: torch.Tensor) -> torch.Tensor:
        """(B, To, 3) unit gravity direction in the camera frame per observed frame: the roll
        estimator's reading (the ResNet not run), or the auxiliary head's on the features."""
        b, to = images.shape[:2]
        frames = images.flatten(0, 1)
        if self.roll_estimator is not None:
            gravity = self.roll_estimator(frames)
        else:
            gravity = F.normalize(self.gravity_head(self.vision(frames)).float(), dim=-1)
        return gravity.reshape(b, to, GRAVITY_DIM)

    def loss(
        self,
        images: torch.Tensor,
        encoders: torch.Tensor,
        actions: torch.Tensor,
        gravity: torch.Tensor | None = None,
    ):
        """Mean squared error of the denoiser's target over the whole (horizon, 3) chunk, for
        `noisings_per_sample` noisings of each chunk under one encoding of its observation.
        In training mode the images are colour-jittered first, when the config asks for it.
        Given the observed frames' gravity (B, To, 3), the auxiliary head's error, weighted,
        or the roll estimator's is added."""
        if self.colour_jitter.active:
            images = self.colour_jitter(unit_float(images))
        b, to = images.shape[:2]
        features, estimated = self._encode_frames(images.flatten(0, 1))
        features = features.reshape(b, to, self.frame_feature_dim)
        cond = self._condition(features, encoders)
        auxiliary = 0.0
        if gravity is not None and self.gravity_head is not None:
            error = F.mse_loss(self.gravity_head(features).float(), gravity.float())
            auxiliary = self.config.gravity_loss_weight * error
        if gravity is not None and estimated is not None:
            auxiliary = F.mse_loss(estimated, gravity.flatten(0, 1).float())
        clean = self.normalizer.action.normalize(
            anchor_hand(actions.float(), encoders, self.config, -1)
        )
        if self.config.noisings_per_sample > 1:
            cond = cond.repeat_interleave(self.config.noisings_per_sample, dim=0)
            clean = clean.repeat_interleave(self.config.noisings_per_sample, dim=0)
        noise = torch.randn_like(clean)
        steps = torch.randint(
            0, self.config.num_train_timesteps, (len(clean),), device=clean.device
        )
        noisy = self.train_scheduler.add_noise(clean, noise, steps)
        predicted = self.unet(noisy, steps, cond)
        target = noise if self.config.prediction_type == "epsilon" else clean
        return F.mse_loss(predicted.float(), target) + auxiliary

    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Reverse diffusion from Gaussian noise to a normalized (B, horizon, 3) chunk.

        The generator draws the initial noise, then the scheduler draws each step's noise
        from it, so a seeded generator makes the whole sample reproducible."""
        shape = (len(cond), self.config.horizon, len(DOFS))
        trajectory = torch.randn(shape, generator=generator, device=cond.device)
        scheduler = self.sample_scheduler
        scheduler.set_timesteps(self.config.num_inference_steps, device=cond.device)
        for step in scheduler.timesteps:
            model_output = self.unet(trajectory, step, cond)
            trajectory = scheduler.step(
                model_output, step, trajectory, generator=generator
            ).prev_sample
        return trajectory

    @torch.no_grad()
    def predict(
        self,
        images: torch.Tensor,
        encoders: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> ActionPrediction:
        chunk = self.normalizer.action.unnormalize(
            self.sample(self.global_condition(images, encoders), generator)
        )
        chunk = anchor_hand(chunk, encoders, self.config)
        return ActionPrediction(chunk=chunk, executed=chunk[:, self.config.executed_slice])
