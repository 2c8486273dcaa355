"""The training state that makes a run resumable exactly: what ``checkpoints/last`` holds beside
the weights (model, optimizer, LR schedule, EMA, epoch, history) and every process's RNG.

One safetensors file, no pickle, like the checkpoints beside it: the tensors are its entries,
and the nesting around them (dicts, lists, numbers, strings) is JSON in the file's metadata, each
tensor there a reference to its entry. A dict key that is not a string (the optimizer's
parameter indices) is kept with its type, so the state loads back exactly as it was saved. torch
is imported inside the functions, as in `train`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .folders import file_written_atomically

STRUCTURE_KEY = "structure"  # the metadata entry that holds the JSON nesting


def process_seed(seed: int, rank: int, epoch: int) -> int:
    """The RNG seed of process `rank` > 0 (the main process keeps the run's own stream)."""
    return seed + 104_729 * rank + 1_299_709 * epoch


def rng_state() -> dict:
    import torch

    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state() if torch.cuda.is_available() else None,
    }


def restore_rng(state: dict, accelerator, seed: int, epoch: int) -> None:
    """This process's RNG from a training state: its own when the number of processes is the
    same; otherwise the main process's is restored and the others are re-seeded."""
    import torch

    saved = state["rng_by_process"]
    rank, n = accelerator.process_index, accelerator.num_processes
    if len(saved) != n and rank > 0:
        torch.manual_seed(process_seed(seed, rank, epoch))
        return
    mine = saved[rank if len(saved) == n else 0]
    torch.set_rng_state(mine["torch"].cpu())
    if accelerator.device.type == "cuda" and mine.get("cuda") is not None:
        torch.cuda.set_rng_state(mine["cuda"].cpu())


def save_state(path: Path, policy, optimizer, lr_schedule, ema, result, rngs: list[dict]) -> None:
    """`result` is the run's `TrainResult` so far. `rngs`: each process's RNG state, the main
    process's first."""
    state = {
        "model": policy.state_dict(),
        "optimizer": optimizer.state_dict(),
        "lr_schedule": lr_schedule.state_dict(),
        "ema": ema.state_dict() if ema is not None else None,
        "rng_by_process": rngs,
        "epoch": result.epochs_done,
        "history": result.history,
        "best": result.best_val_action_error,
    }
    write_state(path, state)


def write_state(path: Path, state: dict) -> None:
    """`state` as one safetensors file, written atomically."""
    from safetensors.torch import save_file

    tensors: dict[str, Any] = {}
    structure = json.dumps(_encode(state, tensors))
    with file_written_atomically(path) as tmp:
        save_file(tensors, str(tmp), metadata={STRUCTURE_KEY: structure})


def read_state(path: Path) -> dict:
    """The state `write_state` wrote, its tensors on the CPU."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt", device="cpu") as f:
        structure = json.loads(f.metadata()[STRUCTURE_KEY])
        names = f.keys()  # a safe_open handle is not iterable
        return _decode(structure, {name: f.get_tensor(name) for name in names})


def _encode(value, tensors: dict) -> Any:
    """JSON for `value`, its tensors moved into `tensors` under their index."""
    import torch

    if isinstance(value, torch.Tensor):
        key = str(len(tensors))
        tensors[key] = value.detach().cpu().contiguous().clone()
        return {"tensor": key}
    if isinstance(value, dict):
        return {"dict": [[_encode(k, tensors), _encode(v, tensors)] for k, v in value.items()]}
    if isinstance(value, tuple):
        return {"tuple": [_encode(v, tensors) for v in value]}
    if isinstance(value, list):
        return [_encode(v, tensors) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"a training state cannot hold {type(value).__name__}")


def _decode(value, tensors: dict) -> Any:
    if isinstance(value, list):
        return [_decode(v, tensors) for v in value]
    if not isinstance(value, dict):
        return value
    ((kind, inner),) = value.items()
    if kind == "tensor":
        return tensors[inner]
    if kind == "tuple":
        return tuple(_decode(v, tensors) for v in inner)
    return {_decode(k, tensors): _decode(v, tensors) for k, v in inner}


def load_state(path: Path, policy, optimizer, lr_schedule, ema, accelerator, seed: int) -> dict:
    """Load a saved state into a fresh run's policy, optimizer, schedule and EMA and restore
    this process's RNG; returns the state (its epoch, history and best validation error)."""
    # to the CPU first: under several CPU processes the device is "cpu:0", not a location
    state = read_state(path)
    policy.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    lr_schedule.load_state_dict(state["lr_schedule"])
    if ema is not None:
        ema.load_state_dict(state["ema"])
        ema.to(accelerator.device)
    restore_rng(state, accelerator, seed, state["epoch"])
    return state
