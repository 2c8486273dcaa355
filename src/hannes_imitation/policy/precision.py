"""Which arithmetic training runs in: ``mixed_precision`` "auto", "bf16" or "no" (fp32).

"auto" is bf16 autocast where the hardware computes bf16 natively (a CPU with AMX or AVX-512
BF16, a GPU with bf16) and fp32 elsewhere: on a CPU without them oneDNN emulates bf16 and a
convolution runs several times slower than in fp32. A run records the resolved value in its
config, so `--resume` continues in the precision it started in, whatever machine it is on.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path

PRECISIONS = ("auto", "no", "bf16")
#: /proc/cpuinfo flags of native bf16 arithmetic (AMX tiles or AVX-512 BF16 dot products)
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@functools.cache
def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bf16 in hardware (Linux: from /proc/cpuinfo's flags)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    flags = next((line for line in text.splitlines() if line.startswith("flags")), "")
    return any(flag in flags.split() for flag in NATIVE_BF16_FLAGS)


def native_bf16(device) -> bool:
    """Whether `device` (a torch.device or its type) computes bf16 natively."""
    import torch

    kind = getattr(device, "type", str(device).split(":")[0])
    if kind == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return kind == "cpu" and cpu_has_native_bf16()


def resolve_precision(setting: str, device) -> str:
    """ "bf16" or "no": `setting` with "auto" decided for `device`."""
    if setting == "auto":
        return "bf16" if native_bf16(device) else "no"
    return setting


def autocast(precision: str, device):
    """The context the forward pass of a step runs in: bf16 autocast, or nothing for fp32."""
    import torch

    if precision != "bf16":
        return contextlib.nullcontext()
    kind = getattr(device, "type", str(device).split(":")[0])
    return torch.autocast(kind, torch.bfloat16)
