"""The image encoder for inference (`PackedEncoder`): the policy's ResNet-18 with eval
BatchNorms folded into the convolutions and the weights prepacked for oneDNN, channels-last.

Packing once at construction takes the weight reorder off every call. In fp32 (mode ``exact``)
the features are the eager encoder's; bf16 (mode ``fast``) runs on AMX where the CPU has it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import HannesError
from .vision import ImageEncoder


def _mkldnn_usable(dtype: torch.dtype) -> bool:
    if not (torch.backends.mkldnn.is_available() and torch.backends.mkldnn.enabled):
        return False
    if not hasattr(torch.ops.mkldnn, "_convolution_pointwise"):
        return False
    return dtype != torch.bfloat16 or torch.ops.mkldnn._is_mkldnn_bf16_supported()


class _Conv:
    """A Conv2d (an eval BatchNorm after it folded in) with its weight prepacked for oneDNN on
    CPU, or kept channels-last for cuDNN and the plain CPU kernel; a GroupNorm after it is kept
    and applied after the convolution."""

    def __init__(self, conv: nn.Conv2d, norm: nn.Module | None, dtype, device, in_shape):
        weight = conv.weight.detach()
        bias = conv.bias.detach() if conv.bias is not None else None
        self.norm = None
        if isinstance(norm, nn.BatchNorm2d):  # eval BatchNorm is an affine map: fold it
            scale = norm.weight.double() / torch.sqrt(norm.running_var.double() + norm.eps)
            shift = norm.bias.double() - norm.running_mean.double() * scale
            bias = shift if bias is None else bias.double() * scale + shift
            weight = (weight.double() * scale.view(-1, 1, 1, 1)).to(conv.weight.dtype)
            bias = bias.to(conv.weight.dtype)
        elif norm is not None:
            self.norm = norm
            self.norm_weight = norm.weight.detach().to(device=device, dtype=dtype)
            self.norm_bias = norm.bias.detach().to(device=device, dtype=dtype)
        self.padding = list(conv.padding)
        self.stride = list(conv.stride)
        self.dilation = list(conv.dilation)
        self.groups = conv.groups
        n, _, h, w = in_shape
        out = [
            (size + 2 * p - d * (k - 1) - 1) // s + 1
            for size, p, d, k, s in zip(
                (h, w), self.padding, self.dilation, conv.kernel_size, self.stride, strict=True
            )
        ]
        self.out_shape = [n, conv.out_channels, *out]
        weight = weight.to(device=device, dtype=dtype)
        self.bias = bias.to(device=device, dtype=dtype) if bias is not None else None
        self.packed = torch.device(device).type == "cpu" and _mkldnn_usable(dtype)
        if self.packed:
            self.weight = torch.ops.mkldnn._reorder_convolution_weight(
                weight, self.padding, self.stride, self.dilation, self.groups, list(in_shape)
            )
        else:
            self.weight = weight.contiguous(memory_format=torch.channels_last)

    def __call__(self, x: torch.Tensor, relu: bool = False) -> torch.Tensor:
        fuse_relu = relu and self.norm is None
        if self.packed:
            x = torch.ops.mkldnn._convolution_pointwise(
                x,
                self.weight,
                self.bias,
                self.padding,
                self.stride,
                self.dilation,
                self.groups,
                "relu" if fuse_relu else "none",
                [],
                "",
            )
        else:
            x = F.conv2d(
                x, self.weight, self.bias, self.stride, self.padding, self.dilation, self.groups
            )
            if fuse_relu:
                x = x.relu_()
        if self.norm is not None:
            norm = self.norm
            x = F.group_norm(x, norm.num_groups, self.norm_weight, self.norm_bias, norm.eps)
            if relu:
                x = x.relu_()
        return x


class PackedEncoder:
    """ImageEncoder's ResNet-18 with prepacked convolution weights: (N, 3, H, W) uint8 (any
    memory format; (N, H, W, 3) frames permuted are channels-last already) -> (N, 512) fp32.

    Preprocessing is the encoder's own (resize, centre crop, normalization, in fp32); then the
    network runs channels-last in `dtype` (fp32, or bf16 with AMX/oneDNN)."""

    def __init__(self, encoder: ImageEncoder, dtype=torch.float32, device="cpu"):
        from torchvision.models.resnet import BasicBlock

        self.encoder = encoder.eval()
        self.dtype = dtype
        net = encoder.backbone
        if not isinstance(net.fc, nn.Identity) or any(
            not isinstance(b, BasicBlock) for layer in self._layers(net) for b in layer
        ):
            raise HannesError("PackedEncoder expects the policy's ResNet-18 (BasicBlocks)")
        h, w = encoder.crop_shape or encoder.image_shape
        self.stem = _Conv(net.conv1, net.bn1, dtype, device, [1, 3, h, w])
        n, c, h, w = self.stem.out_shape
        shape = [n, c, (h + 1) // 2, (w + 1) // 2]  # after the 3x3, stride 2, pad 1 max pool
        self.blocks = []
        for layer in self._layers(net):
            for b in layer:
                c1 = _Conv(b.conv1, b.bn1, dtype, device, shape)
                c2 = _Conv(b.conv2, b.bn2, dtype, device, c1.out_shape)
                down = None
                if b.downsample is not None:
                    down = _Conv(b.downsample[0], b.downsample[1], dtype, device, shape)
                self.blocks.append((c1, c2, down))
                shape = c2.out_shape

    @staticmethod
    def _layers(net):
        return (net.layer1, net.layer2, net.layer3, net.layer4)

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """The encoder's own preprocessing (eval: centre crop), then `dtype`, channels-last."""
        x = self.encoder.preprocess(images)
        return x.to(self.dtype).contiguous(memory_format=torch.channels_last)

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        x = self.stem(self.preprocess(images), relu=True)
        x = F.max_pool2d(x, 3, 2, 1)
        for c1, c2, down in self.blocks:
            identity = down(x) if down is not None else x
            x = c2(c1(x, relu=True)).add_(identity).relu_()
        return x.float().mean((2, 3))
