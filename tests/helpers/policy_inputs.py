"""Observations and the action gap shared by the inference-path tests (fast, ONNX)."""

import torch


def observation(batch: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """`batch` random observations: (B, 2, 3, 96, 128) uint8 frames, (B, 2, 2) encoder ticks."""
    g = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (batch, 2, 3, 96, 128), generator=g).to(torch.uint8)
    encoders = 3000 + 24000 * torch.rand(batch, 2, 2, generator=g)
    return images, encoders


def normalized_gap(policy, a: torch.Tensor, b: torch.Tensor) -> float:
    """Largest difference of two action chunks in the policy's normalized [-1, 1] units."""
    norm = policy.normalizer.action.normalize
    return float((norm(a) - norm(b)).abs().max())
