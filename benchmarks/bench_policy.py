"""Policy benchmark at the paper's configuration: eager inference latency (batch 1), training
samples/s reading a store as `hannes train` does, and peak memory. Prints figures; asserts
nothing.

The store is synthetic and of the paper's size (450 episodes) unless --store names one. Its
frames are decoded once into RAM when they fit (as `hannes train` does), else streamed from disk
(--stream forces that); peak RSS includes the decoded frames. --precision auto is `hannes
train`'s default (bf16 where the hardware has native bf16, else fp32).

    .venv/bin/python benchmarks/bench_policy.py [--episodes 450] [--steps 80] [--store PATH]
        [--batch-size 256] [--train-steps 5] [--latency-runs 30] [--device cpu]
        [--precision auto|no|bf16] [--stream]
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from hannes_imitation.bench import time_calls, training_rate
from hannes_imitation.data.store import DatasetStore, StoreWriter
from hannes_imitation.data.windows import (
    BatchWindows,
    WindowDataset,
    episode_windows,
    frames_in_memory,
)
from hannes_imitation.device import CAMERA
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.diffusion import DiffusionPolicy
from hannes_imitation.policy.normalizer import fit_normalizer
from hannes_imitation.policy.precision import PRECISIONS, resolve_precision


def build_store(path: Path, episodes: int, steps: int) -> Path:
    """Episodes with noisy images (about as incompressible as camera frames) and ramps."""
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (8, 12, 3), dtype=np.uint8)
    with StoreWriter.create(path) as writer:
        for e in tqdm(range(episodes), desc="building store", unit="episode"):
            t = np.linspace(0, 1, steps, dtype=np.float32)
            frames = np.repeat(np.repeat(base, 12, 0), 11, 1)[: CAMERA.policy_height]
            frames = np.broadcast_to(
                frames[:, : CAMERA.policy_width], (steps, *CAMERA.policy_shape)
            )
            noise = rng.integers(0, 24, (steps, *CAMERA.policy_shape), dtype=np.uint8)
            images = (frames + (t[:, None, None, None] * 80 + e) + noise).astype(np.uint8)
            writer.append(
                {
                    "image_in_hand": images,
                    "ref_move_hand": 100 * t,
                    "ref_move_wrist_FE": 50 + 30 * np.sin(6 * t + e),
                    "ref_move_wrist_PS": np.where(t < 0.4, 30.0, 0.0),
                    "mes_hand": 3000 + 24000 * t,
                    "mes_wrist_FE": 3000 + 240 * (50 + 30 * np.sin(6 * t + e)),
                },
                {
                    "scenario": ("table", "shelf", "-")[e % 3],
                    "object": f"obj{e % 15}",
                    "source": "benchmark",
                    "seed": e,
                },
            )
    return path


def peak_rss_mib() -> tuple[float, float]:
    """(this process, largest child such as a loader worker), in MiB."""
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return own, children


def latency(policy, config, device, runs: int) -> np.ndarray:
    images = torch.randint(
        0, 256, (1, config.obs_steps, 3, *CAMERA.policy_shape[:2]), dtype=torch.uint8, device=device
    )
    encoders = torch.full((1, config.obs_steps, 2), 15000.0, device=device)
    sync = torch.cuda.synchronize if device.type == "cuda" else None
    return time_calls(lambda i: policy.predict(images, encoders), runs, warmup=3, sync=sync)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=450)
    parser.add_argument("--steps", type=int, default=80, help="steps per episode (4 s at 20 Hz)")
    parser.add_argument("--store", type=Path, help="use this store instead of building one")
    parser.add_argument("--batch-size", type=int, default=256, help="paper: 256")
    parser.add_argument("--train-steps", type=int, default=5)
    parser.add_argument("--latency-runs", type=int, default=30)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", choices=PRECISIONS, default="auto")
    parser.add_argument("--stream", action="store_true", help="stream frames from disk")
    args = parser.parse_args()
    device = torch.device(args.device)
    config = PolicyConfig(batch_size=args.batch_size, num_workers=args.workers)

    tmp = Path(tempfile.mkdtemp(prefix="bench_policy_"))
    try:
        store_path = args.store or build_store(tmp / "bench.zarr", args.episodes, args.steps)
        store = DatasetStore(store_path)
        size = sum(f.stat().st_size for f in Path(store_path).rglob("*") if f.is_file())
        print(
            f"store: {store.n_episodes} episodes, {store.n_steps} steps, "
            f"{size / 2**20:.0f} MiB on disk"
        )
        episodes = range(store.n_episodes)
        torch.manual_seed(0)
        policy = DiffusionPolicy(config, fit_normalizer(store, episodes)).to(device)
        params = sum(p.numel() for p in policy.parameters())
        print(
            f"policy: paper configuration, {params:,} parameters, fp32 eager, {device}, "
            f"{torch.get_num_threads()} threads"
        )

        policy.eval()
        ms = latency(policy, config, device, args.latency_runs)
        print(
            f"inference (batch 1, {config.num_inference_steps} DDPM steps): median "
            f"{np.median(ms):.1f} ms, p90 {np.percentile(ms, 90):.1f} ms "
            f"({1000 / np.median(ms):.1f} Hz)"
        )

        windows = episode_windows(
            store, episodes, config.obs_steps, config.horizon, config.action_steps
        )
        frames = None if args.stream else frames_in_memory(store)
        if frames is not None:
            data = BatchWindows(frames, store, windows, config.obs_steps, config.horizon)
            loader = DataLoader(
                data, batch_size=config.batch_size, shuffle=True, collate_fn=BatchWindows.collate
            )
            source = f"frames in RAM ({frames.nbytes / 2**20:.0f} MiB, decoded once)"
        else:
            data = WindowDataset(store_path, windows, config.obs_steps, config.horizon)
            loader = DataLoader(
                data, batch_size=config.batch_size, shuffle=True, num_workers=config.num_workers
            )
            source = f"frames streamed from disk ({config.num_workers} loader worker(s))"
        batches = iter(loader)
        precision = resolve_precision(args.precision, device)
        rate = training_rate(policy, batches, args.train_steps, device, precision)
        del batches  # stops the loader workers, so their peak RSS is counted below
        print(
            f"training: {rate:.1f} samples/s (batch {config.batch_size}, "
            f"{'bf16' if precision == 'bf16' else 'fp32'}, {source}; {len(windows):,} "
            f"windows = {len(windows) / rate / 60:.1f} min per epoch)"
        )
        own, child = peak_rss_mib()
        print(
            f"peak RSS: {own:.0f} MiB main process, {child:.0f} MiB largest loader worker "
            f"(store {size / 2**20:.0f} MiB)"
        )
        if device.type == "cuda":
            print(f"peak GPU memory: {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
