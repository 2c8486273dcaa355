"""Training in bf16 autocast against fp32 on one fixed store: the loss curves (is bf16 within the
noise of fp32?) and `hannes train`'s own samples/s for each preset. Prints figures, writes a PNG
of the curves; asserts nothing.

Loss curves: the same training steps as `hannes train` (AdamW, warm-up + cosine schedule,
encoder channels-last, batches gathered from frames in RAM), at the cpu-small configuration
with --batch-size and --image-shape, for fp32 with two seeds (their gap is the noise) and bf16
with the first.
Speed: one epoch of `train()` per preset at batch 64 in the precision `mixed_precision=auto`
resolves to here, and its "samples_per_s" (the training loop only, validation excluded).

    .venv/bin/python benchmarks/bench_training.py [--episodes 24] [--steps 100] \\
        [--batch-size 32] [--image-shape 48x64] [--loss-threads 1] [--threads 2] \\
        [--png OUT.png] [--skip-speed]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from bench_policy import build_store

from hannes_imitation.data.store import DatasetStore
from hannes_imitation.data.windows import BatchWindows, episode_windows, frames_in_memory
from hannes_imitation.policy.config import preset
from hannes_imitation.policy.diffusion import DiffusionPolicy
from hannes_imitation.policy.normalizer import fit_normalizer
from hannes_imitation.policy.precision import autocast, cpu_has_native_bf16, resolve_precision
from hannes_imitation.train import train

CURVES = (("no", 0), ("no", 1), ("bf16", 0))  # (precision, seed)
SMOOTH = 10


def loss_curve(store, config, steps: int, precision: str, seed: int) -> list[float]:
    """Per-step training loss of `steps` steps from seed `seed`, as `hannes train` steps."""
    from diffusers.optimization import get_cosine_schedule_with_warmup

    episodes = range(store.n_episodes)
    windows = episode_windows(
        store, episodes, config.obs_steps, config.horizon, config.action_steps
    )
    data = BatchWindows(frames_in_memory(store), store, windows, config.obs_steps, config.horizon)
    torch.manual_seed(seed)
    policy = DiffusionPolicy(config, fit_normalizer(store, episodes)).train()
    policy.vision.to(memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(
        policy.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    schedule = get_cosine_schedule_with_warmup(optimizer, config.warmup_steps, steps)
    g = torch.Generator().manual_seed(seed)
    losses = []
    order = torch.randperm(len(data), generator=g)
    for step in range(steps):
        start = (step * config.batch_size) % (len(data) - config.batch_size)
        batch = data.__getitems__(order[start : start + config.batch_size].tolist())
        with autocast(precision, "cpu"):
            loss = policy.loss(batch["images"], batch["encoders"], batch["actions"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
    return losses


def smooth(values, n: int = SMOOTH) -> np.ndarray:
    return np.convolve(values, np.ones(n) / n, mode="valid")


def plot(curves: dict[str, list[float]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, losses in curves.items():
        ax.plot(np.arange(SMOOTH - 1, len(losses)), smooth(losses), label=name)
    ax.set_xlabel("training step")
    ax.set_ylabel(f"loss (moving average of {SMOOTH})")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def epoch_rate(store_path: Path, name: str, out: Path, threads: int) -> dict:
    """One epoch of `train()` at batch 64: samples/s of its training loop."""
    torch.set_num_threads(threads)
    config = replace(preset(name), batch_size=64, epochs=1, num_workers=1)
    result = train(store_path, out / name, config, progress=False)
    saved = json.loads((out / name / "config.json").read_text())
    return {
        "preset": name,
        "precision": saved["mixed_precision"],
        "samples_per_s": result.history[-1]["samples_per_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--steps", type=int, default=100, help="steps per loss curve")
    parser.add_argument("--episode-steps", type=int, default=80)
    parser.add_argument("--batch-size", type=int, default=32, help="loss curves' batch")
    parser.add_argument("--image-shape", default="48x64", help="loss curves' images, HxW")
    parser.add_argument("--loss-threads", type=int, default=1, help="threads for the curves")
    parser.add_argument("--threads", type=int, default=2, help="threads for the speed rows")
    parser.add_argument("--png", type=Path, default=Path("benchmarks/results/training_loss.png"))
    parser.add_argument("--skip-speed", action="store_true")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_training_"))
    try:
        store_path = build_store(tmp / "store.zarr", args.episodes, args.episode_steps)
        store = DatasetStore(store_path)
        print(
            f"store: {store.n_episodes} episodes x {args.episode_steps} steps (synthetic, "
            f"fixed); native bf16 here: {cpu_has_native_bf16()}"
        )
        torch.set_num_threads(args.loss_threads)
        shape = tuple(int(v) for v in args.image_shape.split("x"))
        config = replace(preset("cpu-small"), batch_size=args.batch_size, image_shape=shape)
        curves = {}
        for precision, seed in CURVES:
            t0 = time.perf_counter()
            losses = loss_curve(store, config, args.steps, precision, seed)
            name = f"{'bf16' if precision == 'bf16' else 'fp32'}, seed {seed}"
            curves[name] = losses
            print(
                f"{name}: loss first {np.mean(losses[:SMOOTH]):.4f}, last "
                f"{np.mean(losses[-SMOOTH:]):.4f} ({time.perf_counter() - t0:.0f} s)"
            )
        names = list(curves)
        half = args.steps // 2
        base = smooth(curves[names[0]])[half:]
        noise = np.mean(np.abs(smooth(curves[names[1]])[half:] - base) / base)
        gap = np.mean(np.abs(smooth(curves[names[2]])[half:] - base) / base)
        print(
            f"second half, smoothed, relative to fp32 seed 0: fp32 seed 1 differs by "
            f"{100 * noise:.1f} % (the noise), bf16 seed 0 by {100 * gap:.1f} %"
        )
        title = (
            f"cpu-small at {args.image_shape}, batch {args.batch_size}, "
            f"{store.n_episodes}-episode synthetic store"
        )
        plot(curves, args.png, title)
        print(f"wrote {args.png}")
        if not args.skip_speed:
            auto = resolve_precision("auto", "cpu")
            print(f"speed: mixed_precision=auto resolves to {auto!r} here")
            for name in ("cpu-small", "paper"):
                row = epoch_rate(store_path, name, tmp / "runs", args.threads)
                print(
                    f"train() one epoch, {row['preset']}, batch 64, {row['precision']}, "
                    f"{args.threads} threads: {row['samples_per_s']:.1f} samples/s"
                )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
