"""The whole reverse diffusion as one torch module (`FusedDenoiser`).

At batch 1 the loop is ~100 tiny operations per step, bound by per-operation overhead, so
everything that does not depend on the chunk is precomputed: the sampler's coefficients (a
`SamplerPlan`) and the diffusion-step part of every FiLM layer. The torch loop, the C++ loop
(`native_denoiser`) and the ONNX graph (`onnx_denoiser`) all start from this module.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from .sampler import SamplerPlan
from .unet import ConditionalResidualBlock1D, ConditionalUnet1D


def residual_blocks(unet: ConditionalUnet1D) -> list[ConditionalResidualBlock1D]:
    """The FiLM blocks in the order the U-Net's forward uses them."""
    blocks: list[ConditionalResidualBlock1D] = []
    for res1, res2, _ in unet.down_modules:
        blocks += [res1, res2]
    blocks += list(unet.mid_modules)
    for res1, res2, _ in unet.up_modules:
        blocks += [res1, res2]
    return blocks


class FusedDenoiser(nn.Module):
    """The whole reverse diffusion for a condition and pre-drawn noise, as one module:

    (cond (B, cond_dim), noise (noise_draws, B, horizon, dofs)) -> normalized (B, horizon, dofs)

    The U-Net's convolutions and norms are the policy's own modules. FiLM: every block's
    Linear(Mish(cat(step_embedding, cond))) splits into a step part, precomputed for each planned
    step, and a condition part, one matrix product of all blocks together per call. Those FiLM
    terms are computed from the weights at construction: build a new one after training."""

    def __init__(self, unet: ConditionalUnet1D, plan: SamplerPlan):
        super().__init__()
        self.unet = unet
        self.plan = plan
        blocks = residual_blocks(unet)
        linears = [b.cond_encoder[1] for b in blocks]
        step_dim = unet.step_encoder[-1].out_features
        self.sizes = [lin.out_features for lin in linears]  # per block: (scale, bias) or bias
        with torch.no_grad():
            weight = torch.cat([lin.weight[:, step_dim:] for lin in linears])
            steps = torch.tensor(plan.timesteps, device=weight.device)
            embed = F.mish(unet.step_encoder(steps))  # (steps, step_dim)
            film_step = torch.cat(
                [F.linear(embed, lin.weight[:, :step_dim], lin.bias) for lin in linears], dim=1
            )
        self.register_buffer("film_weight", weight.detach().clone(), persistent=False)
        self.register_buffer("film_step", film_step.unsqueeze(-1), persistent=False)
        std = torch.tensor([s for s in plan.noise_std if s > 0], device=weight.device)
        self.register_buffer("noise_std", std.view(-1, 1, 1, 1), persistent=False)

    def _block(self, block, x, film):
        out = block.blocks[0](x)
        if block.predict_scale:
            scale, bias = film.chunk(2, dim=1)
            out = torch.addcmul(bias, scale, out)
        else:
            out = out + film
        out = block.blocks[1](out)
        return out + block.residual_conv(x)

    def _unet(self, x: torch.Tensor, films: Sequence[torch.Tensor]) -> torch.Tensor:
        unet, i, skips = self.unet, 0, []
        for res1, res2, downsample in unet.down_modules:
            x = self._block(res2, self._block(res1, x, films[i]), films[i + 1])
            i += 2
            skips.append(x)
            x = downsample(x)
        for res in unet.mid_modules:
            x = self._block(res, x, films[i])
            i += 1
        for res1, res2, upsample in unet.up_modules:
            x = torch.cat((x, skips.pop()), dim=1)
            x = upsample(self._block(res2, self._block(res1, x, films[i]), films[i + 1]))
            i += 2
        return unet.final_conv(x)

    def forward(self, cond: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        plan = self.plan
        film_cond = F.linear(F.mish(cond), self.film_weight).unsqueeze(-1)  # (B, total, 1)
        x = noise[0].transpose(1, 2)  # (B, dofs, horizon): the U-Net's layout, kept throughout
        step_noise = (noise[1:] * self.noise_std).transpose(2, 3) if len(noise) > 1 else None
        drawn = 0
        for k in range(plan.steps):
            films = (film_cond + self.film_step[k]).split(self.sizes, dim=1)
            m = self._unet(x, films)
            x0 = (
                m * plan.x0_m[k]
                if plan.x0_x[k] == 0
                else torch.add(x * plan.x0_x[k], m, alpha=plan.x0_m[k])
            )
            if plan.clip is not None:
                x0 = x0.clamp(-plan.clip, plan.clip)
            out = x0 * plan.prev_x0[k]
            if plan.prev_x[k]:
                out = torch.add(out, x, alpha=plan.prev_x[k])
            if plan.prev_m[k]:
                out = torch.add(out, m, alpha=plan.prev_m[k])
            if plan.noise_std[k] > 0:
                out = out + step_noise[drawn]
                drawn += 1
            x = out
        return x.transpose(1, 2)
