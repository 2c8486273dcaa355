"""Accuracy of the inference paths on a validation set: the eager policy, FastPolicy exact and
fast, and DDIM with fewer steps (an option, not the default), scored as `hannes validate` does
(|executed action - recorded| over each DoF's range), plus each path's deviation from eager.
Speed is `hannes bench`'s job; this script prints a table and asserts nothing.

    .venv/bin/python benchmarks/bench_inference.py --checkpoint RUN/checkpoints/best \\
        --dataset STORE [--episodes val] [--ddim-steps 10,5,3] [--threads 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from hannes_imitation.data.store import DatasetStore
from hannes_imitation.data.windows import episode_identities
from hannes_imitation.device import DOFS
from hannes_imitation.policy.checkpoint import load_policy
from hannes_imitation.policy.fast import FastPolicy
from hannes_imitation.validate import predict_episode, select_episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--episodes", default="val", help="val (default), all, or 0,4,7")
    parser.add_argument("--ddim-steps", default="10,5,3", help="DDIM step counts to score")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    policy = load_policy(args.checkpoint)
    store = DatasetStore(args.dataset)
    episodes, _ = select_episodes(args.episodes, args.checkpoint, store, episode_identities(store))
    span = np.array([d.span for d in DOFS])
    variants = {
        f"eager {policy.config.sampler.upper()} {policy.config.num_inference_steps}": policy,
        "exact (FastPolicy fp32)": FastPolicy(policy, "exact"),
        "fast (FastPolicy bf16)": FastPolicy(policy, "fast"),
    }
    for steps in (int(s) for s in args.ddim_steps.split(",") if s):
        variants[f"DDIM {steps} (fp32, option)"] = FastPolicy(
            policy, "exact", sampler="ddim", steps=steps
        )
    reference = None
    print(
        f"{len(episodes)} episodes; errors: mean |executed - recorded| / DoF range "
        f"(hand, F/E, P/S); deviation: from the eager actions, same seed, % of DoF range"
    )
    for name, runner in variants.items():
        t0 = time.perf_counter()
        predicted, recorded = [], []
        for e in episodes:
            g = torch.Generator().manual_seed(args.seed + e)
            _, pred, rec = predict_episode(runner, store, e, g, torch.device("cpu"), 64)
            predicted.append(pred)
            recorded.append(rec)
        pred, rec = np.concatenate(predicted), np.concatenate(recorded)
        err = np.nanmean(np.abs(pred - rec) / span, axis=(0, 1))
        if reference is None:
            reference = pred
        dev = np.abs(pred - reference) / span * 100
        print(
            f"{name:28} error {err[0]:.4f} / {err[1]:.4f} / {err[2]:.4f}  deviation max "
            f"{np.nanmax(dev):.3f} %, p99 {np.nanpercentile(dev, 99):.3f} %, mean "
            f"{np.nanmean(dev):.4f} %  ({time.perf_counter() - t0:.0f} s)"
        )


if __name__ == "__main__":
    main()
