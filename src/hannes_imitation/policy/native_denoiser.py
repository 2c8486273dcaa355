"""The sampling loop in C++ (`NativeDenoiser`): `FusedDenoiser`'s computation without a
framework's per-operation overhead, which dominates the loop at batch 1 on a CPU.

The source, ``native_denoiser.cpp``, ships as package data; it is compiled once per source,
flags, machine and compiler with the system's g++ and kept in `cache_dir()`/native, then loaded
with ctypes. Without a compiler (or off Linux) `native_available()` is False and FastPolicy
uses another loop.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import HannesError
from .cache import cache_dir
from .fused_denoiser import FusedDenoiser, residual_blocks
from .unet import ConditionalResidualBlock1D, ConditionalUnet1D

SOURCE = "native_denoiser.cpp"
FLAGS = ("-O3", "-march=native", "-shared", "-fPIC", "-std=c++17")


def native_source() -> str:
    """The C++ loop's source (package data next to this module)."""
    return resources.files(__package__).joinpath(SOURCE).read_text()


@functools.cache
def _native_library():
    """The compiled loop's entry point, built on first use and cached on disk; None when no
    C++ compiler is available or the build fails (tried once per process)."""
    compiler = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
    if compiler is None or platform.system() != "Linux":
        return None
    try:
        source = native_source()
        key = hashlib.sha256(
            (source + " ".join(FLAGS) + platform.node() + compiler).encode()
        ).hexdigest()[:20]
        lib = cache_dir() / "native" / f"denoise-{key}.so"
        if not lib.is_file():
            _compile(compiler, source, lib)
        handle = ctypes.CDLL(str(lib))
    except (OSError, subprocess.SubprocessError):
        return None
    fn = handle.hannes_denoise
    fn.restype = ctypes.c_int
    p, i, f = ctypes.c_void_p, ctypes.c_int, ctypes.c_float
    fn.argtypes = [p, ctypes.c_long, p, i, i, i, i, i, i, i, i, p, p, p, f, p, i, i, p]
    return fn


def _compile(compiler: str, source: str, lib: Path) -> None:
    """Build `source` into the shared library `lib`, in a temporary folder beside it, then
    move it in place (atomic: concurrent builders race harmlessly)."""
    lib.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        src = Path(tmp) / "denoise.cpp"
        src.write_text(source)
        built = Path(tmp) / lib.name
        subprocess.run(
            [compiler, *FLAGS, str(src), "-o", str(built)],
            check=True,
            capture_output=True,
            timeout=300,
        )
        built.replace(lib)


def native_available() -> bool:
    """Whether the C++ sampling loop could be built and loaded here."""
    return _native_library() is not None


def _conv_weight(conv: nn.Module) -> list[torch.Tensor]:
    """A Conv1d's (out, in, k) or ConvTranspose1d's (in, out, k) weight as [in][k][out]."""
    w = conv.weight.detach().float()
    w = w.permute(0, 2, 1) if isinstance(conv, nn.ConvTranspose1d) else w.permute(1, 2, 0)
    return [w.reshape(-1), conv.bias.detach().float()]


def _native_weights(unet: ConditionalUnet1D) -> torch.Tensor:
    """All U-Net parameters flattened in the order native_denoiser.cpp reads them."""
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
        first = residual_blocks(unet)[0]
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
