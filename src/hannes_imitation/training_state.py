"""The training state that makes a run resumable exactly: what ``checkpoints/last`` holds beside
the weights (model, optimizer, LR schedule, EMA, epoch, history) and every process's RNG.

Plain tensors and numbers only, so it loads with ``torch.load(weights_only=True)``. torch is
imported inside the functions, as in `train`.
"""

from __future__ import annotations

from pathlib import Path

from .folders import file_written_atomically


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

    saved = state.get("rng_by_process") or [state["rng"]]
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
    process's first (also as "rng", as before)."""
    import torch

    state = {
        "model": policy.state_dict(),
        "optimizer": optimizer.state_dict(),
        "lr_schedule": lr_schedule.state_dict(),
        "ema": ema.state_dict() if ema is not None else None,
        "rng": rngs[0],
        "rng_by_process": rngs,
        "epoch": result.epochs_done,
        "history": result.history,
        "best": result.best_val_action_error,
    }
    with file_written_atomically(path) as tmp:
        torch.save(state, tmp)


def load_state(path: Path, policy, optimizer, lr_schedule, ema, accelerator, seed: int) -> dict:
    """Load a saved state into a fresh run's policy, optimizer, schedule and EMA and restore
    this process's RNG; returns the state (its epoch, history and best validation error)."""
    import torch

    # to the CPU first: under several CPU processes the device is "cpu:0", not a location
    state = torch.load(path, map_location="cpu", weights_only=True)
    policy.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    lr_schedule.load_state_dict(state["lr_schedule"])
    if ema is not None:
        ema.load_state_dict(state["ema"])
        ema.to(accelerator.device)
    restore_rng(state, accelerator, seed, state["epoch"])
    return state
