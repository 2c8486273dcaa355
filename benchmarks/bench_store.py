"""Dataset store benchmark: append throughput, random training-window reads, peak memory.

Builds a synthetic store of the paper's size (450 episodes) and reads random windows of
To + Tp steps from it the way a training loader does, to show that reads stream from disk
(peak RSS stays far below the store's size). Prints figures; asserts nothing.

    .venv/bin/python benchmarks/bench_store.py [--episodes 450] [--steps 200] [--reads 2000]
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hannes_imitation.data.schema import DATA_KEYS, IMAGE_SHAPE, LOWDIM_KEYS
from hannes_imitation.data.store import DatasetStore, StoreWriter

WINDOW = 10  # To = 2 observations + Tp = 8 actions, overlapping as in training


def _episode(rng: np.random.Generator, steps: int) -> dict[str, np.ndarray]:
    """Smooth frames (a moving gradient plus sensor noise) compress like camera images do."""
    h, w, _ = IMAGE_SHAPE
    yy, xx = np.mgrid[0:h, 0:w]
    phase = rng.uniform(0, 2 * np.pi, 3)
    t = np.arange(steps)[:, None, None, None]
    base = 127 + 100 * np.sin(xx[None, ..., None] / 17 + yy[None, ..., None] / 23 + t / 30 + phase)
    noise = rng.normal(0, 4, (steps, h, w, 3))
    episode = {"image_in_hand": np.clip(base + noise, 0, 255).astype(np.uint8)}
    for key in LOWDIM_KEYS:
        episode[key] = np.cumsum(rng.normal(0, 1, steps)).astype(np.float32)
    return episode


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=450)
    parser.add_argument("--steps", type=int, default=200, help="steps per episode")
    parser.add_argument("--reads", type=int, default=2000, help="random windows to read")
    parser.add_argument("--dir", default=None, help="where to build the store (default: tmp)")
    args = parser.parse_args()

    workdir = Path(args.dir or tempfile.mkdtemp(prefix="bench_store_"))
    path = workdir / "bench.zarr"
    shutil.rmtree(path, ignore_errors=True)
    rng = np.random.default_rng(0)
    episode = _episode(rng, args.steps)  # one episode reused: generation is not what we time
    t0 = time.perf_counter()
    with StoreWriter.create(path) as writer:
        for _ in tqdm(range(args.episodes), desc="append", unit="episode"):
            writer.append(episode, {"scenario": "table"})
    append_s = time.perf_counter() - t0
    steps = args.episodes * args.steps
    raw_gib = steps * int(np.prod(IMAGE_SHAPE)) / 2**30
    disk_gib = sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 2**30
    rss_after_write = _rss_mib()

    store = DatasetStore(path)
    starts = rng.integers(-1, args.steps - 3, size=args.reads)
    episodes = rng.integers(0, store.n_episodes, size=args.reads)
    latencies = np.empty(args.reads)
    for i in tqdm(range(args.reads), desc="read", unit="window"):
        t = time.perf_counter()
        store.window(int(episodes[i]), int(starts[i]), WINDOW, DATA_KEYS)
        latencies[i] = time.perf_counter() - t

    print(
        f"\nstore: {store.n_episodes} episodes, {steps} steps, images {raw_gib:.2f} GiB raw, "
        f"{disk_gib:.2f} GiB on disk"
    )
    print(
        f"append: {steps / append_s:,.0f} steps/s ({raw_gib * 1024 / append_s:,.0f} MiB/s of "
        f"images), {append_s / args.episodes * 1000:.1f} ms per episode"
    )
    print(
        f"random {WINDOW}-step windows, all keys: median {np.median(latencies) * 1000:.2f} ms, "
        f"p90 {np.percentile(latencies, 90) * 1000:.2f} ms, {args.reads / latencies.sum():,.0f}/s"
    )
    print(
        f"peak RSS: {rss_after_write:,.0f} MiB after writing, {_rss_mib():,.0f} MiB after reading"
    )
    if not args.dir:
        shutil.rmtree(workdir)


if __name__ == "__main__":
    main()
