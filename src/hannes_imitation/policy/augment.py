"""Colour jitter of training observations, one draw per sample shared by its observed frames.

Why: on the simulation's held-out objects the policy's closing decision follows the object's
colour (a white baseball is never grasped, an orange rubber ball of its size nearly always), so
training may randomize brightness, contrast, saturation and hue to push the decision onto
shape and distance. The frames of one observation get the same draw, so what changes between
them is the approach, not the jitter.

torchvision's ``ColorJitter`` draws one set of factors per call; calling it per sample costs a
quarter of a CPU training step, so the same operations are applied here batched, with one
factor per sample: brightness scales, contrast and saturation blend with the grey mean and the
grey image (as torchvision's do), and hue turns colours about the grey axis of RGB space.
"""

from __future__ import annotations

import math

import torch
from torch import nn

# ITU-R 601 luma weights, as torchvision's rgb_to_grayscale
LUMA = (0.299, 0.587, 0.114)


def _grey(x: torch.Tensor) -> torch.Tensor:
    """(..., 3, H, W) -> (..., 1, H, W) luma."""
    w = x.new_tensor(LUMA).view(3, 1, 1)
    return (x * w).sum(dim=-3, keepdim=True)


def hue_rotation(turns: torch.Tensor) -> torch.Tensor:
    """(B,) fractions of a turn -> (B, 3, 3) rotations of RGB about the grey axis (Rodrigues)."""
    angle = turns * 2 * math.pi
    axis = 1 / math.sqrt(3)  # the unit grey axis (1, 1, 1) / sqrt(3)
    cross = axis * turns.new_tensor([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])
    eye = torch.eye(3, dtype=turns.dtype, device=turns.device)
    c, s = angle.cos().view(-1, 1, 1), angle.sin().view(-1, 1, 1)
    return c * eye + s * cross + (1 - c) * torch.full_like(eye, axis * axis)


class ColourJitter(nn.Module):
    """(B, T, 3, H, W) in [0, 1] -> the same, jittered per sample; identity in eval mode.

    Brightness, contrast and saturation factors are uniform in [1 - strength, 1 + strength]
    (clamped at 0), the hue rotation uniform in +-`hue` turns (at most 0.5)."""

    def __init__(self, strength: float, hue: float):
        super().__init__()
        self.strength = float(strength)
        self.hue = float(hue)

    @property
    def active(self) -> bool:
        return self.training and (self.strength > 0 or self.hue > 0)

    def _factors(self, n: int, like: torch.Tensor) -> torch.Tensor:
        u = torch.rand(n, 3, device=like.device, dtype=like.dtype) * 2 - 1
        return (1 + self.strength * u).clamp(min=0).view(n, 3, 1, 1, 1, 1)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if not self.active:
            return images
        b = len(images)
        brightness, contrast, saturation = self._factors(b, images).unbind(1)
        x = (images * brightness).clamp(0, 1)
        mean = _grey(x).mean(dim=(-3, -2, -1), keepdim=True)
        x = (mean + contrast * (x - mean)).clamp(0, 1)
        grey = _grey(x)
        x = (grey + saturation * (x - grey)).clamp(0, 1)
        if self.hue:
            turns = (torch.rand(b, device=x.device, dtype=x.dtype) * 2 - 1) * self.hue
            x = torch.einsum("bij,btjhw->btihw", hue_rotation(turns), x).clamp(0, 1)
        return x
