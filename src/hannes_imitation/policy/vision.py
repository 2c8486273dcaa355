"""The palm-camera encoder: torchvision's ResNet-18 from scratch, one 512-d feature per image.

``backbone="resnet10"`` is the same network with one residual block per stage instead of two
(torchvision's ResNet class, 1.7x the training speed on a CPU), for the CPU preset's ablation.

BatchNorm is replaced by GroupNorm by default, as the paper and Diffusion Policy intend (small,
correlated batches make batch statistics poor; the authors' code kept BatchNorm by accident, and
``norm="batch"`` keeps it to match their checkpoints). Images are normalized once, from uint8 or
[0, 1] floats with ImageNet's mean and std; ``image_norm="authors"`` reproduces the authors'
double normalization (to [-1, 1], then ImageNet's mean and std), which checkpoints imported from
their code need.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models.resnet import BasicBlock, ResNet

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
FEATURE_DIM = 512
BLOCKS_PER_STAGE = {"resnet18": [2, 2, 2, 2], "resnet10": [1, 1, 1, 1]}


def unit_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 images to floats in [0, 1]; float images (already in [0, 1]) as float32."""
    return images.float() / 255.0 if images.dtype == torch.uint8 else images.float()


def _group_norm_like(bn: nn.BatchNorm2d) -> nn.GroupNorm:
    """diffusion_policy's replacement: 16 channels per group."""
    return nn.GroupNorm(num_groups=bn.num_features // 16, num_channels=bn.num_features)


def _replace_batch_norm(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, _group_norm_like(child))
        else:
            _replace_batch_norm(child)


class ImageEncoder(nn.Module):
    """(N, 3, H, W) uint8 or float in [0, 1] -> (N, 512) features."""

    def __init__(
        self,
        image_shape: tuple[int, int],
        norm: str = "group",
        crop_shape: tuple[int, int] | None = None,
        image_norm: str = "imagenet",
        backbone: str = "resnet18",
    ):
        super().__init__()
        self.image_shape = tuple(image_shape)
        self.image_norm = image_norm
        self.crop_shape = tuple(crop_shape) if crop_shape else None
        net = ResNet(BasicBlock, BLOCKS_PER_STAGE[backbone])  # = resnet18(weights=None)
        net.fc = nn.Identity()
        if norm == "group":
            _replace_batch_norm(net)
        self.backbone = net
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), False)

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        x = unit_float(images)
        if tuple(x.shape[-2:]) != self.image_shape:
            x = F.interpolate(x, size=self.image_shape, mode="area")
        if self.crop_shape:
            x = self._random_crop(x) if self.training else self._centre_crop(x)
        if self.image_norm == "authors":
            x = x * 2.0 - 1.0
        return (x - self.mean) / self.std

    def _centre_crop(self, x: torch.Tensor) -> torch.Tensor:
        (h, w), (ch, cw) = x.shape[-2:], self.crop_shape
        top, left = (h - ch) // 2, (w - cw) // 2
        return x[..., top : top + ch, left : left + cw]

    def _random_crop(self, x: torch.Tensor) -> torch.Tensor:
        """An independent crop per image (diffusion_policy's CropRandomizer)."""
        (h, w), (ch, cw) = x.shape[-2:], self.crop_shape
        tops = torch.randint(0, h - ch + 1, (len(x),)).tolist()
        lefts = torch.randint(0, w - cw + 1, (len(x),)).tolist()
        return torch.stack(
            [img[:, t : t + ch, s : s + cw] for img, t, s in zip(x, tops, lefts, strict=True)]
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.backbone(self.preprocess(images))
