"""The sampler as per-step coefficients (`SamplerPlan`) and its noise drawn up front.

Read once from the diffusers scheduler, the reverse steps become affine maps the fused loops
(torch, C++, ONNX) apply without a scheduler object; drawing the noise up front, in the order
diffusers draws it, keeps their actions equal to the eager sampler's for the same generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from diffusers import DDIMScheduler, DDPMScheduler

from ..errors import HannesError
from .diffusion import DiffusionPolicy, make_scheduler


@dataclass(frozen=True)
class SamplerPlan:
    """One reverse step k, in diffusers' formulas, as affine maps of the U-Net output m:

    x0 = clamp(x0_x[k] * x + x0_m[k] * m)          (the predicted clean chunk, clipped)
    x' = prev_x0[k] * x0 + prev_x[k] * x + prev_m[k] * m + noise_std[k] * z_k

    z_k is the k-th drawn noise tensor for the steps with noise_std > 0 (DDPM's t > 0)."""

    timesteps: tuple[int, ...]
    x0_x: tuple[float, ...]
    x0_m: tuple[float, ...]
    clip: float | None
    prev_x0: tuple[float, ...]
    prev_x: tuple[float, ...]
    prev_m: tuple[float, ...]
    noise_std: tuple[float, ...]

    @property
    def steps(self) -> int:
        return len(self.timesteps)

    @property
    def noise_draws(self) -> int:
        """Tensors drawn per sample: the initial chunk and one per noisy step."""
        return 1 + sum(s > 0 for s in self.noise_std)

    @classmethod
    def from_scheduler(cls, scheduler, num_inference_steps: int) -> SamplerPlan:
        """Coefficients of a diffusers DDPMScheduler (fixed_small variance) or DDIMScheduler
        (eta 0), read from the scheduler's own alphas_cumprod and config."""
        cfg = scheduler.config
        if getattr(cfg, "thresholding", False):
            raise HannesError("the fused sampler does not support dynamic thresholding")
        if cfg.prediction_type not in ("epsilon", "sample"):
            raise HannesError(f"the fused sampler does not support {cfg.prediction_type!r}")
        scheduler.set_timesteps(num_inference_steps)
        timesteps = [int(t) for t in scheduler.timesteps]
        alphas = scheduler.alphas_cumprod.double()
        epsilon = cfg.prediction_type == "epsilon"
        rows = []
        for i, t in enumerate(timesteps):
            ab = float(alphas[t])
            if isinstance(scheduler, DDPMScheduler):
                if cfg.variance_type != "fixed_small":
                    raise HannesError("the fused DDPM sampler supports variance_type fixed_small")
                prev = timesteps[i + 1] if i + 1 < len(timesteps) else -1
                ab_prev = float(alphas[prev]) if prev >= 0 else 1.0
                alpha_t = ab / ab_prev
                beta_t = 1.0 - alpha_t
                p = math.sqrt(ab_prev) * beta_t / (1.0 - ab)
                q = math.sqrt(alpha_t) * (1.0 - ab_prev) / (1.0 - ab)
                r = 0.0
                var = max((1.0 - ab_prev) / (1.0 - ab) * beta_t, 1e-20)
                s = math.sqrt(var) if t > 0 else 0.0
            elif isinstance(scheduler, DDIMScheduler):
                prev = t - cfg.num_train_timesteps // num_inference_steps
                ab_prev = float(alphas[prev]) if prev >= 0 else float(scheduler.final_alpha_cumprod)
                p, s = math.sqrt(ab_prev), 0.0  # eta = 0: deterministic
                if epsilon:
                    q, r = 0.0, math.sqrt(1.0 - ab_prev)
                else:  # epsilon re-derived from the unclipped prediction, as diffusers does
                    q = math.sqrt(1.0 - ab_prev) / math.sqrt(1.0 - ab)
                    r = -q * math.sqrt(ab)
            else:
                raise HannesError(f"no fused sampler for {type(scheduler).__name__}")
            if epsilon:
                a, b = 1.0 / math.sqrt(ab), -math.sqrt(1.0 - ab) / math.sqrt(ab)
            else:
                a, b = 0.0, 1.0
            rows.append((a, b, p, q, r, s))
        cols = list(zip(*rows, strict=True))
        return cls(
            timesteps=tuple(timesteps),
            x0_x=cols[0],
            x0_m=cols[1],
            clip=float(cfg.clip_sample_range) if cfg.clip_sample else None,
            prev_x0=cols[2],
            prev_x=cols[3],
            prev_m=cols[4],
            noise_std=cols[5],
        )


def draw_noise(
    plan: SamplerPlan,
    shape: tuple[int, int, int],
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """(noise_draws, B, horizon, dofs): the noise the eager sampler would draw, in its order
    (DiffusionPolicy.sample draws the initial chunk, then diffusers' DDPM step draws one tensor
    per step with t > 0; both with torch.randn on the generator)."""
    if generator is not None:
        device = generator.device
    elif device is None:
        device = "cpu"
    draws = [
        torch.randn(shape, generator=generator, device=device) for _ in range(plan.noise_draws)
    ]
    return torch.stack(draws)


def sampler_plan(
    policy: DiffusionPolicy, sampler: str | None = None, steps: int | None = None
) -> SamplerPlan:
    """The policy's own sampler by default; `sampler`/`steps` pick another one on the same
    noise schedule (e.g. DDIM with fewer steps: faster, and not the model's own sampler, so
    measure its accuracy before using it)."""
    c = policy.config
    sampler = sampler or c.sampler
    steps = steps or (c.num_inference_steps if sampler == c.sampler else c.num_train_timesteps)
    if sampler not in ("ddpm", "ddim"):
        raise HannesError(f"unknown sampler {sampler!r}; samplers: ddpm, ddim")
    if not 1 <= steps <= c.num_train_timesteps:
        raise HannesError(f"steps must be in 1..{c.num_train_timesteps}, got {steps}")
    if sampler == "ddpm" and steps != c.num_train_timesteps:
        raise HannesError("the ddpm sampler runs every train step: use sampler ddim for fewer")
    if (sampler, steps) == (c.sampler, c.num_inference_steps):
        return SamplerPlan.from_scheduler(_sample_scheduler(policy), steps)
    return SamplerPlan.from_scheduler(make_scheduler(c, sampler), steps)


def _sample_scheduler(policy: DiffusionPolicy):
    """A fresh copy of the policy's sampling scheduler (set_timesteps mutates a scheduler)."""
    return type(policy.sample_scheduler).from_config(policy.sample_scheduler.config)
