"""The noise-prediction network: a 1-D temporal U-Net conditioned by FiLM.

This is Diffusion Policy's ConditionalUnet1D (Chi et al. 2023) with only what the paper uses:
observation features enter as a global condition, concatenated with a sinusoidal embedding of
the diffusion step, and modulate every residual block with a per-channel scale and bias. At the
paper's sizes (down dims 32, 64; kernel 3; 8 groups; step embedding 32; 1028-d condition) it
has 965,539 parameters, the count the authors printed for their checkpoint.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=steps.device) * -(math.log(10000) / (half - 1)))
        angles = steps.float()[:, None] * freqs[None, :]
        return torch.cat((angles.sin(), angles.cos()), dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish, length preserving."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int):
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; the condition sets a scale and bias (FiLM) between them."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        cond_dim: int,
        kernel_size: int,
        n_groups: int,
        predict_scale: bool,
    ):
        super().__init__()
        self.blocks = nn.ModuleList(
            [
                Conv1dBlock(in_channels, out_channels, kernel_size, n_groups),
                Conv1dBlock(out_channels, out_channels, kernel_size, n_groups),
            ]
        )
        self.out_channels = out_channels
        self.predict_scale = predict_scale
        cond_channels = out_channels * 2 if predict_scale else out_channels
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, cond_channels))
        self.residual_conv = (
            nn.Conv1d(in_channels, out_channels, 1)
            if in_channels != out_channels
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond).unsqueeze(-1)
        if self.predict_scale:
            scale, bias = embed.reshape(len(embed), 2, self.out_channels, 1).unbind(1)
            out = scale * out + bias
        else:
            out = out + embed
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """(B, T, input_dim) noisy trajectory, diffusion step, (B, cond) -> (B, T, input_dim)."""

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        step_embed_dim: int = 32,
        down_dims: tuple[int, ...] = (32, 64),
        kernel_size: int = 3,
        n_groups: int = 8,
        cond_predict_scale: bool = True,
    ):
        super().__init__()
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, step_embed_dim * 4),
            nn.Mish(),
            nn.Linear(step_embed_dim * 4, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim
        dims = [input_dim, *down_dims]
        in_out = list(itertools.pairwise(dims))

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(
                c_in, c_out, cond_dim, kernel_size, n_groups, cond_predict_scale
            )

        self.down_modules = nn.ModuleList(
            nn.ModuleList(
                [
                    block(c_in, c_out),
                    block(c_out, c_out),
                    nn.Conv1d(c_out, c_out, 3, 2, 1) if i < len(in_out) - 1 else nn.Identity(),
                ]
            )
            for i, (c_in, c_out) in enumerate(in_out)
        )
        mid = dims[-1]
        self.mid_modules = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up_modules = nn.ModuleList(
            nn.ModuleList(
                [
                    block(c_out * 2, c_in),
                    block(c_in, c_in),
                    nn.ConvTranspose1d(c_in, c_in, 4, 2, 1),
                ]
            )
            for c_in, c_out in reversed(in_out[1:])
        )
        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], input_dim, 1),
        )

    def forward(
        self, sample: torch.Tensor, step: torch.Tensor | int, global_cond: torch.Tensor
    ) -> torch.Tensor:
        x = sample.transpose(1, 2)
        steps = torch.as_tensor(step, device=sample.device).reshape(-1).expand(len(sample))
        cond = torch.cat((self.step_encoder(steps), global_cond), dim=-1)
        skips = []
        for res1, res2, downsample in self.down_modules:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for res in self.mid_modules:
            x = res(x, cond)
        for res1, res2, upsample in self.up_modules:
            x = torch.cat((x, skips.pop()), dim=1)
            x = upsample(res2(res1(x, cond), cond))
        return self.final_conv(x).transpose(1, 2)
