"""Real-time inference: the sampling loop fused, the encoder prepacked and cached per frame.

`FastPolicy` wraps a trained `DiffusionPolicy` (same weights, nothing retrained) and predicts the
same chunk faster:

- The denoising loop is one module (`FusedDenoiser`): the scheduler's per-step coefficients are
  precomputed from the diffusers scheduler, and so is the diffusion-step part of every FiLM
  layer (the step embedding depends on the step only), so a U-Net call is convolutions, norms
  and Mish; the observation part of all FiLM layers is one matrix product per `predict`. At
  batch 1 the loop is ~100 tiny operations per step, bound by per-operation overhead, so on a
  CPU it runs by default in C++ (`NativeDenoiser`, compiled once with the system's g++), else
  in ONNX Runtime, else in torch.
- The noise is drawn up front in the order diffusers' sampler draws it (the initial chunk, then
  one tensor per DDPM step with t > 0), so for the same generator the actions equal the eager
  ones: `draw_noise` + `sample(noise=...)` is exactly `DiffusionPolicy.sample`.
- The ResNet-18 runs with its convolution weights prepacked for oneDNN, channels-last, in fp32
  (mode ``exact``) or bf16 on AMX (mode ``fast``, actions within 1 % of each DoF's range).
- Frames can be encoded as they arrive (`observe(frame, key)`), so that at prediction time only
  the newest frame is on the critical path (`predict(..., frame_keys=...)`).
- On a GPU the encoder and the loop are replayed as CUDA graphs (unverified here: written and
  reviewed, not run; nothing in the tests needs a GPU).

The whole policy also exports to ONNX (`onnx_export`: `hannes export`, `OnnxPolicy`).
"""

from __future__ import annotations

import copy
import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..device import DOFS
from ..errors import HannesError
from .config import PolicyConfig
from .diffusion import ActionPrediction, DiffusionPolicy
from .unet import ConditionalResidualBlock1D, ConditionalUnet1D
from .vision import FEATURE_DIM, ImageEncoder

MODES = ("exact", "fast")
#: Where the sampling loop runs. "auto": on a CPU "native" (C++, built once with the system's
#: g++), else "onnxruntime" when installed, else "torch"; on a GPU "torch" (CUDA graphs).
DENOISERS = ("auto", "native", "onnxruntime", "torch")


# --- the sampler, as per-step coefficients ----------------------------------------------------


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
        from diffusers import DDIMScheduler, DDPMScheduler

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


# --- the denoising loop as one module ---------------------------------------------------------


def _residual_blocks(unet: ConditionalUnet1D) -> list[ConditionalResidualBlock1D]:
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
        blocks = _residual_blocks(unet)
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


# --- the image encoder, prepacked ------------------------------------------------------------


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


# --- the sampling loop in C++ -----------------------------------------------------------------

NATIVE_SOURCE = r"""
// The whole reverse diffusion of hannes-imitation's ConditionalUnet1D, batch items one after
// the other, activations as [time][channel] rows. Weights arrive flattened in the order this
// code reads them (see fast.py: _native_weights); the FiLM terms and the sampler's
// coefficients are precomputed in Python. Single-threaded: the work is ~1 MFLOP per step.
#include <cmath>
#include <cstring>
#include <vector>

namespace {

struct Reader {
  const float* p;
  const float* take(long n) { const float* q = p; p += n; return q; }
};

// y[to][co] = b[co] + sum_{ci,k} x[to * stride + k - pad][ci] * w[(ci * K + k) * co_n + co].
// At batch 1 the loop is bound by streaming the U-Net's 3.9 MB of weights, not by arithmetic.
void conv(const float* __restrict__ x, int t_in, int ci_n, const float* __restrict__ w,
          const float* __restrict__ b, int co_n, int K, int stride, int pad, float* __restrict__ y,
          int t_out) {
  for (int t = 0; t < t_out; ++t) {
    float* __restrict__ yt = y + (long)t * co_n;
    for (int co = 0; co < co_n; ++co) yt[co] = b[co];
    for (int k = 0; k < K; ++k) {
      const int ts = t * stride + k - pad;
      if (ts < 0 || ts >= t_in) continue;
      const float* xt = x + (long)ts * ci_n;
      for (int ci = 0; ci < ci_n; ++ci) {
        const float xv = xt[ci];
        const float* __restrict__ wr = w + ((long)ci * K + k) * co_n;
        for (int co = 0; co < co_n; ++co) yt[co] += xv * wr[co];
      }
    }
  }
}

// ConvTranspose1d: y[ti * stride - pad + k][co] += x[ti][ci] * w[(ci * K + k) * co_n + co]
void conv_transpose(const float* __restrict__ x, int t_in, int ci_n,
                    const float* __restrict__ w, const float* __restrict__ b, int co_n, int K,
                    int stride, int pad, float* __restrict__ y, int t_out) {
  for (int t = 0; t < t_out; ++t)
    for (int co = 0; co < co_n; ++co) y[(long)t * co_n + co] = b[co];
  for (int ti = 0; ti < t_in; ++ti) {
    const float* xt = x + (long)ti * ci_n;
    for (int k = 0; k < K; ++k) {
      const int to = ti * stride - pad + k;
      if (to < 0 || to >= t_out) continue;
      float* __restrict__ yt = y + (long)to * co_n;
      for (int ci = 0; ci < ci_n; ++ci) {
        const float xv = xt[ci];
        const float* __restrict__ wr = w + ((long)ci * K + k) * co_n;
        for (int co = 0; co < co_n; ++co) yt[co] += xv * wr[co];
      }
    }
  }
}

// x * tanh(softplus(x)) with one exp: tanh(log(1 + e)) = (e^2 + 2e) / (e^2 + 2e + 2), e = exp(x);
// above 20, softplus(x) = x (torch's threshold) and tanh(x) rounds to 1.
inline float mish(float v) {
  if (v > 20.f) return v;
  const float e = std::exp(v);
  const float n = e * (e + 2.f);
  return v * n / (n + 2.f);
}

// GroupNorm (biased variance, eps 1e-5, affine), then Mish, in place on h[T][C]: statistics
// per channel, then per group (two passes, double), then one vectorizable pass per row.
void group_norm_mish(float* __restrict__ h, int T, int C, int G, const float* __restrict__ gamma,
                     const float* __restrict__ beta) {
  constexpr int CMAX = 1024;
  float scale[CMAX], shift[CMAX];
  double mean_c[CMAX];
  const int cg = C / G;
  const double n = (double)T * cg;
  for (int c = 0; c < C; ++c) mean_c[c] = 0.0;
  for (int t = 0; t < T; ++t)
    for (int c = 0; c < C; ++c) mean_c[c] += h[(long)t * C + c];
  for (int g = 0; g < G; ++g) {
    double sum = 0.0;
    for (int c = g * cg; c < (g + 1) * cg; ++c) sum += mean_c[c];
    const double mean = sum / n;
    double sq = 0.0;
    for (int t = 0; t < T; ++t)
      for (int c = g * cg; c < (g + 1) * cg; ++c) {
        const double d = h[(long)t * C + c] - mean;
        sq += d * d;
      }
    const double rstd = 1.0 / std::sqrt(sq / n + 1e-5);
    for (int c = g * cg; c < (g + 1) * cg; ++c) {
      scale[c] = (float)(rstd * gamma[c]);
      shift[c] = (float)(beta[c] - mean * rstd * gamma[c]);
    }
  }
  for (int t = 0; t < T; ++t) {
    float* __restrict__ row = h + (long)t * C;
    for (int c = 0; c < C; ++c) row[c] = mish(row[c] * scale[c] + shift[c]);
  }
}

struct Net {
  const float* weights;
  const int* dims;
  int levels, input_dim, horizon, K, G, scaled;
  std::vector<float> a, b, h, tmp, cat;
  std::vector<std::vector<float>> skips;
};

// ConditionalResidualBlock1D: x[T][ci] -> out[T][co]; `film` advances past this block's terms.
void res_block(Net& n, Reader& r, const float* x, int T, int ci, int co, const float*& film,
               float* out) {
  const int K = n.K;
  const float* w1 = r.take((long)ci * K * co);
  const float* b1 = r.take(co);
  const float* g1 = r.take(co);
  const float* e1 = r.take(co);
  const float* w2 = r.take((long)co * K * co);
  const float* b2 = r.take(co);
  const float* g2 = r.take(co);
  const float* e2 = r.take(co);
  float* h = n.h.data();
  float* tmp = n.tmp.data();
  conv(x, T, ci, w1, b1, co, K, 1, K / 2, h, T);
  group_norm_mish(h, T, co, n.G, g1, e1);
  if (n.scaled) {
    for (int t = 0; t < T; ++t)
      for (int c = 0; c < co; ++c) {
        float& v = h[(long)t * co + c];
        v = film[c] * v + film[co + c];
      }
    film += 2 * co;
  } else {
    for (int t = 0; t < T; ++t)
      for (int c = 0; c < co; ++c) h[(long)t * co + c] += film[c];
    film += co;
  }
  conv(h, T, co, w2, b2, co, K, 1, K / 2, tmp, T);
  group_norm_mish(tmp, T, co, n.G, g2, e2);
  if (ci != co) {
    const float* wr = r.take((long)ci * co);
    const float* br = r.take(co);
    conv(x, T, ci, wr, br, co, 1, 1, 0, out, T);
    for (long i = 0; i < (long)T * co; ++i) out[i] += tmp[i];
  } else {
    for (long i = 0; i < (long)T * co; ++i) out[i] = tmp[i] + x[i];
  }
}

// One U-Net call: sample[T][input_dim] -> eps[T][input_dim]; returns the weights read.
long unet(Net& n, const float* sample, const float* film, float* eps) {
  Reader r{n.weights};
  float* x = n.a.data();
  float* y = n.b.data();
  int T = n.horizon, C = n.input_dim;
  std::memcpy(x, sample, sizeof(float) * T * C);
  for (int l = 0; l < n.levels; ++l) {
    const int co = n.dims[l];
    res_block(n, r, x, T, C, co, film, y);
    res_block(n, r, y, T, co, co, film, x);
    C = co;
    std::memcpy(n.skips[l].data(), x, sizeof(float) * T * C);
    if (l < n.levels - 1) {  // Conv1d(C, C, 3, stride 2, pad 1)
      const float* w = r.take((long)C * 3 * C);
      const float* b = r.take(C);
      const int t_out = (T - 1) / 2 + 1;
      conv(x, T, C, w, b, C, 3, 2, 1, y, t_out);
      T = t_out;
      std::swap(x, y);
    }
  }
  for (int m = 0; m < 2; ++m) {
    res_block(n, r, x, T, C, C, film, y);
    std::swap(x, y);
  }
  for (int l = n.levels - 2; l >= 0; --l) {  // up: (c_in, c_out) = (dims[l], dims[l + 1])
    const int c_in = n.dims[l], c_out = n.dims[l + 1];
    const float* skip = n.skips[l + 1].data();
    float* cat = n.cat.data();
    for (int t = 0; t < T; ++t) {
      std::memcpy(cat + (long)t * 2 * c_out, x + (long)t * C, sizeof(float) * C);
      std::memcpy(cat + (long)t * 2 * c_out + C, skip + (long)t * c_out, sizeof(float) * c_out);
    }
    res_block(n, r, cat, T, 2 * c_out, c_in, film, x);
    res_block(n, r, x, T, c_in, c_in, film, y);
    C = c_in;
    const float* w = r.take((long)C * 4 * C);  // ConvTranspose1d(C, C, 4, stride 2, pad 1)
    const float* b = r.take(C);
    conv_transpose(y, T, C, w, b, C, 4, 2, 1, x, 2 * T);
    T = 2 * T;
  }
  const float* w = r.take((long)C * n.K * C);  // final Conv1dBlock, then Conv1d(C, input, 1)
  const float* b = r.take(C);
  const float* g = r.take(C);
  const float* e = r.take(C);
  conv(x, T, C, w, b, C, n.K, 1, n.K / 2, y, T);
  group_norm_mish(y, T, C, n.G, g, e);
  const float* wf = r.take((long)C * n.input_dim);
  const float* bf = r.take(n.input_dim);
  conv(y, T, C, wf, bf, n.input_dim, 1, 1, 0, eps, T);
  return r.p - n.weights;
}

}  // namespace

// coef: steps x 6 = (x0_x, x0_m, prev_x0, prev_x, prev_m, noise_std); clip < 0: no clipping.
// noise: draws x batch x horizon x input_dim; out: batch x horizon x input_dim.
// Returns 0; 1 when the noise has too few draws; 2 when `weights` is not n_weights long; 3 when
// a level has more than 1024 channels.
extern "C" int hannes_denoise(const float* weights, long n_weights, const int* dims, int levels,
                              int input_dim,
                              int horizon, int kernel, int groups, int scaled, int steps,
                              int film_size, const float* film_cond, const float* film_step,
                              const float* coef, float clip, const float* noise, int draws,
                              int batch, float* out) {
  Net n;
  n.weights = weights;
  n.dims = dims;
  n.levels = levels;
  n.input_dim = input_dim;
  n.horizon = horizon;
  n.K = kernel;
  n.G = groups;
  n.scaled = scaled;
  int cmax = input_dim;
  for (int l = 0; l < levels; ++l) {
    if (dims[l] > 1024) return 3;
    cmax = dims[l] * 2 > cmax ? dims[l] * 2 : cmax;
  }
  const long size = (long)horizon * cmax;
  n.a.assign(size, 0.f);
  n.b.assign(size, 0.f);
  n.h.assign(size, 0.f);
  n.tmp.assign(size, 0.f);
  n.cat.assign(size, 0.f);
  n.skips.assign(levels, std::vector<float>(size, 0.f));
  const long chunk = (long)horizon * input_dim;
  std::vector<float> film(film_size), eps(chunk), x0(chunk);
  for (int bi = 0; bi < batch; ++bi) {
    float* x = out + bi * chunk;
    std::memcpy(x, noise + bi * chunk, sizeof(float) * chunk);
    int drawn = 1;
    for (int k = 0; k < steps; ++k) {
      const float* fs = film_step + (long)k * film_size;
      const float* fc = film_cond + (long)bi * film_size;
      for (int i = 0; i < film_size; ++i) film[i] = fc[i] + fs[i];
      if (unet(n, x, film.data(), eps.data()) != n_weights) return 2;
      const float* c = coef + 6 * k;
      const float* z = nullptr;
      if (c[5] > 0.f) {
        if (drawn >= draws) return 1;
        z = noise + ((long)drawn * batch + bi) * chunk;
        ++drawn;
      }
      for (long i = 0; i < chunk; ++i) {
        float v = c[0] * x[i] + c[1] * eps[i];
        if (clip >= 0.f) v = v < -clip ? -clip : (v > clip ? clip : v);
        float nx = c[2] * v + c[3] * x[i] + c[4] * eps[i];
        if (z) nx += c[5] * z[i];
        x[i] = nx;
      }
    }
  }
  return 0;
}
"""


def _native_library():
    """The compiled loop (built once per source and machine, cached); None when no C++
    compiler is available or the build fails."""
    global _NATIVE
    if _NATIVE is not None:
        return _NATIVE or None
    import ctypes
    import hashlib
    import os
    import platform
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path

    _NATIVE = False
    compiler = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
    if compiler is None or platform.system() != "Linux":
        return None
    flags = ["-O3", "-march=native", "-shared", "-fPIC", "-std=c++17"]
    key = hashlib.sha256(
        (NATIVE_SOURCE + " ".join(flags) + platform.node() + compiler).encode()
    ).hexdigest()[:20]
    root = os.environ.get("HANNES_IMITATION_CACHE")
    folder = Path(root) if root else Path.home() / ".cache" / "hannes-imitation"
    lib = folder / "native" / f"denoise-{key}.so"
    try:
        if not lib.is_file():
            lib.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
                src = Path(tmp) / "denoise.cpp"
                src.write_text(NATIVE_SOURCE)
                built = Path(tmp) / lib.name
                subprocess.run(
                    [compiler, *flags, str(src), "-o", str(built)],
                    check=True,
                    capture_output=True,
                    timeout=300,
                )
                built.replace(lib)  # atomic: concurrent builders race harmlessly
        handle = ctypes.CDLL(str(lib))
    except (OSError, subprocess.SubprocessError):
        return None
    fn = handle.hannes_denoise
    fn.restype = ctypes.c_int
    p, i, f = ctypes.c_void_p, ctypes.c_int, ctypes.c_float
    fn.argtypes = [p, ctypes.c_long, p, i, i, i, i, i, i, i, i, p, p, p, f, p, i, i, p]
    _NATIVE = fn
    return fn


_NATIVE = None


def native_available() -> bool:
    """Whether the C++ sampling loop could be built and loaded here."""
    return _native_library() is not None


def _conv_weight(conv: nn.Module) -> list[torch.Tensor]:
    """A Conv1d's (out, in, k) or ConvTranspose1d's (in, out, k) weight as [in][k][out]."""
    w = conv.weight.detach().float()
    w = w.permute(0, 2, 1) if isinstance(conv, nn.ConvTranspose1d) else w.permute(1, 2, 0)
    return [w.reshape(-1), conv.bias.detach().float()]


def _native_weights(unet: ConditionalUnet1D) -> torch.Tensor:
    """All U-Net parameters flattened in the order NATIVE_SOURCE reads them."""
    parts: list[torch.Tensor] = []

    def block(res: ConditionalResidualBlock1D) -> None:
        for conv_block in res.blocks:
            conv, norm = conv_block[0], conv_block[1]
            parts.extend(_conv_weight(conv))
            parts.extend([norm.weight.detach().float(), norm.bias.detach().float()])
        if isinstance(res.residual_conv, nn.Conv1d):
            parts.extend(_conv_weight(res.residual_conv))

    for res1, res2, downsample in unet.down_modules:
        block(res1)
        block(res2)
        if isinstance(downsample, nn.Conv1d):
            parts.extend(_conv_weight(downsample))
    for res in unet.mid_modules:
        block(res)
    for res1, res2, upsample in unet.up_modules:
        block(res1)
        block(res2)
        parts.extend(_conv_weight(upsample))
    final_block, final_conv = unet.final_conv
    parts.extend(_conv_weight(final_block[0]))
    parts.extend([final_block[1].weight.detach().float(), final_block[1].bias.detach().float()])
    parts.extend(_conv_weight(final_conv))
    return torch.cat([p.reshape(-1) for p in parts]).contiguous().cpu()


class NativeDenoiser:
    """`FusedDenoiser`'s computation in C++ (fp32, one thread): the same (cond, noise) ->
    normalized chunk, without a framework's per-operation overhead. CPU only."""

    def __init__(self, fused: FusedDenoiser):
        fn = _native_library()
        if fn is None:
            raise HannesError("the native denoiser needs a C++ compiler (g++) on Linux")
        unet, plan = fused.unet, fused.plan
        convs = [m for m in unet.modules() if isinstance(m, (nn.Conv1d, nn.ConvTranspose1d))]
        norms = [m for m in unet.modules() if isinstance(m, nn.GroupNorm)]
        first = _residual_blocks(unet)[0]
        kernel = first.blocks[0][0].kernel_size[0]
        if len({m.num_groups for m in norms}) != 1 or any(c.bias is None for c in convs):
            raise HannesError("the native denoiser expects the policy's ConditionalUnet1D")
        if max(lvl[0].out_channels for lvl in unet.down_modules) > 1024:
            raise HannesError("the native denoiser supports at most 1024 channels per level")
        self.fn = fn
        self.fused = fused
        self.weights = _native_weights(unet)
        dims = [lvl[0].out_channels for lvl in unet.down_modules]
        self.dims = torch.tensor(dims, dtype=torch.int32)
        self.input_dim = unet.final_conv[1].out_channels
        self.kernel, self.groups = kernel, norms[0].num_groups
        self.scaled = int(first.predict_scale)
        self.film_step = fused.film_step.squeeze(-1).float().contiguous().cpu()
        self.coef = torch.tensor(
            list(
                zip(
                    plan.x0_x,
                    plan.x0_m,
                    plan.prev_x0,
                    plan.prev_x,
                    plan.prev_m,
                    plan.noise_std,
                    strict=True,
                )
            ),
            dtype=torch.float32,
        ).contiguous()
        self.clip = float(plan.clip) if plan.clip is not None else -1.0
        self.plan = plan

    def __call__(self, cond: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        fused = self.fused
        film = F.linear(F.mish(cond.float()), fused.film_weight).contiguous()
        noise = noise.float().contiguous()
        draws, batch, horizon, dofs = noise.shape
        out = torch.empty((batch, horizon, dofs), dtype=torch.float32)
        code = self.fn(
            self.weights.data_ptr(),
            self.weights.numel(),
            self.dims.data_ptr(),
            len(self.dims),
            self.input_dim,
            horizon,
            self.kernel,
            self.groups,
            self.scaled,
            self.plan.steps,
            film.shape[1],
            film.data_ptr(),
            self.film_step.data_ptr(),
            self.coef.data_ptr(),
            self.clip,
            noise.data_ptr(),
            draws,
            batch,
            out.data_ptr(),
        )
        if code == 1:
            raise HannesError(f"the noise has {draws} draws; this sampler needs more")
        if code != 0:
            raise RuntimeError(f"native denoiser: error {code} (weights or shapes do not match)")
        return out


# --- CUDA graphs -----------------------------------------------------------------------------


class _CudaGraphed:
    """`fn(*inputs)` captured once per input shape and replayed: static input buffers are
    filled by copy, the captured output tensor is returned (cloned). CUDA only; unverified in
    this project's CI (no GPU), so any failure to capture falls back to calling `fn`."""

    def __init__(self, fn: Callable[..., torch.Tensor], warmup: int = 3):
        self.fn = fn
        self.warmup = warmup
        self.graphs: dict = {}
        self.failed = False

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        if self.failed:
            return self.fn(*inputs)
        key = tuple((tuple(t.shape), t.dtype) for t in inputs)
        entry = self.graphs.get(key)
        if entry is None:
            try:
                entry = self._capture(inputs)
            except RuntimeError:
                self.failed = True
                return self.fn(*inputs)
            self.graphs[key] = entry
        graph, static_in, static_out = entry
        for buf, t in zip(static_in, inputs, strict=True):
            buf.copy_(t)
        graph.replay()
        return static_out.clone()

    def _capture(self, inputs):
        static_in = [t.clone() for t in inputs]
        stream = torch.cuda.Stream()
        stream.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(stream):
            for _ in range(self.warmup):
                self.fn(*static_in)
        torch.cuda.current_stream().wait_stream(stream)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            static_out = self.fn(*static_in)
        return graph, static_in, static_out


# --- the policy -------------------------------------------------------------------------------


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
    """Encoder readings as (B, To, 2) float32 (one observation (To, 2) is batch 1)."""
    encoders = torch.as_tensor(encoders)
    if encoders.ndim == 2:
        encoders = encoders.unsqueeze(0)
    return encoders.float()


class FeatureCachingPolicy:
    """What every fast runner shares: input shapes, the per-frame feature cache, the noise.

    Subclasses give `config`, `plan`, `device`, `encode(frames)` and
    `_actions(features, encoders, noise)` (device units)."""

    config: PolicyConfig
    plan: SamplerPlan
    device: torch.device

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
        """(B, To, 512) features of an observation. With `frame_keys` (batch 1, one key per
        frame), frames observed before under the same key come from the cache, the others are
        encoded (together) and kept."""
        frames = as_observation_frames(images)
        b, to = frames.shape[:2]
        if frame_keys is None:
            return self.encode(frames.flatten(0, 1)).reshape(b, to, FEATURE_DIM)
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
        zero = torch.zeros((), dtype=torch.float32)
        scale, offset = policy.encoder_affine(zero)
        self._enc_scale, self._enc_offset = scale.to(self.device), offset.to(self.device)
        scale, offset = policy.normalizer.action._scale_offset(zero)
        self._act_scale, self._act_offset = scale.to(self.device), offset.to(self.device)
        self._encode: Callable[[torch.Tensor], torch.Tensor] = self.encoder
        self._denoise: Callable[..., torch.Tensor] = self.denoiser
        self.cuda_graphs = bool(cuda_graphs and self.device.type == "cuda")
        if self.cuda_graphs:
            self._encode = _CudaGraphed(self.encoder)
            self._denoise = _CudaGraphed(self.denoiser)
        cpu = self.device.type == "cpu"
        if denoiser == "auto":
            denoiser = "torch"
            if cpu and native_available():
                denoiser = "native"
            elif cpu and onnx_available():
                denoiser = "onnxruntime"
        if denoiser in ("native", "onnxruntime") and not cpu:
            raise HannesError(f"the {denoiser} denoiser runs on the CPU only")
        self.denoiser_backend = denoiser
        self._session = None
        if denoiser == "native":
            self._denoise = NativeDenoiser(self.denoiser)
        elif denoiser == "onnxruntime":
            from .onnx_export import denoiser_session

            self._session = denoiser_session(policy, self.plan)

    def encode(self, frames) -> torch.Tensor:
        """(N, 3, H, W) or (N, H, W, 3) uint8 frames -> (N, 512) fp32 features."""
        with torch.inference_mode():
            return self._encode(as_frames(frames).to(self.device, non_blocking=True))

    def condition(self, features: torch.Tensor, encoders) -> torch.Tensor:
        """(B, To, 512) features and (B, To, 2) encoder ticks -> (B, cond_dim), as
        `DiffusionPolicy.global_condition` computes it."""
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
        return (chunk - self._act_offset) / self._act_scale


def onnx_available() -> bool:
    """Whether the ONNX denoiser can be built here (exporter and runtime installed)."""
    import importlib.util

    return all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "onnxruntime"))


def sampler_plan(
    policy: DiffusionPolicy, sampler: str | None = None, steps: int | None = None
) -> SamplerPlan:
    """The policy's own sampler by default; `sampler`/`steps` pick another one on the same
    noise schedule (e.g. DDIM with fewer steps: faster, and not the model's own sampler, so
    measure its accuracy before using it)."""
    from .diffusion import make_scheduler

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
        return SamplerPlan.from_scheduler(make_sample_scheduler(policy), steps)
    return SamplerPlan.from_scheduler(make_scheduler(c, sampler), steps)


def make_sample_scheduler(policy: DiffusionPolicy):
    """A fresh copy of the policy's sampling scheduler (set_timesteps mutates a scheduler)."""
    return type(policy.sample_scheduler).from_config(policy.sample_scheduler.config)
