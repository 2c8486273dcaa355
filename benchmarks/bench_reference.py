"""This project's inference and training speed beside the reference Diffusion Policy's, measured
in one run, in alternating rounds, so that the ratios hold on a shared, loaded machine.

The reference is real-stanford/diffusion_policy's `DiffusionUnetImagePolicy` at the paper's
configuration (ResNet-18 obs encoder shared over the one camera, 96x128 images, U-Net 32/64,
kernel 3, 8 groups, step embedding 32, FiLM scale, 10 DDPM steps, horizon 8, To 2, Ta 4), with
random weights. It runs from a checkout given by path, in its own Python environment (it needs
zarr 2 and its own imports), as a worker subprocess of this script that imports torch and the
checkout only: this file is the whole of what is run there, and no code of theirs is copied.

Inference, batch 1, call by call: one reference `predict_action` (in a worker kept running),
then one call of each of ours, the eager `DiffusionPolicy.predict` and `FastPolicy` exact and
fast with the newest frame encoded (the control loop's case: the previous frame was observed,
untimed, when it arrived), `--runs` times per round; so every path sees the same load. Then
training samples/s at batch 64 (compute only, one synthetic batch repeated): the reference's
`compute_loss` + AdamW, ours fp32 and bf16 autocast. Ratios are taken within a round; the
summary gives their median over rounds.

    .venv/bin/python benchmarks/bench_reference.py --reference CHECKOUT \\
        --reference-python .venv-reference/bin/python [--threads 2] [--rounds 3] [--runs 100] \\
        [--train-steps 6] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

TRAIN_BATCH = 64


# --- the worker: runs in the reference's environment, imports torch and the checkout only ----


def _reference_policy():
    """The reference at the paper's configuration (see the module docstring), random weights,
    with a normalizer fitted on data spread over the device's ranges."""
    import torch
    from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
    from diffusion_policy.common.normalize_util import get_image_range_normalizer
    from diffusion_policy.model.common.normalizer import LinearNormalizer
    from diffusion_policy.model.vision.model_getter import get_resnet
    from diffusion_policy.model.vision.multi_image_obs_encoder import MultiImageObsEncoder
    from diffusion_policy.policy.diffusion_unet_image_policy import DiffusionUnetImagePolicy

    torch.manual_seed(0)
    shape_meta = {
        "obs": {
            "image_in_hand": {"shape": [3, 96, 128], "type": "rgb"},
            "mes_hand": {"shape": [1], "type": "low_dim"},
            "mes_wrist_FE": {"shape": [1], "type": "low_dim"},
        },
        "action": {"shape": [3]},
    }
    encoder = MultiImageObsEncoder(
        shape_meta=shape_meta,
        rgb_model=get_resnet("resnet18"),
        use_group_norm=True,
        share_rgb_model=True,
        imagenet_norm=True,
    )
    scheduler = DDPMScheduler(
        num_train_timesteps=10,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        prediction_type="epsilon",
    )
    policy = DiffusionUnetImagePolicy(
        shape_meta=shape_meta,
        noise_scheduler=scheduler,
        obs_encoder=encoder,
        horizon=8,
        n_action_steps=4,
        n_obs_steps=2,
        diffusion_step_embed_dim=32,
        down_dims=[32, 64],
        kernel_size=3,
        n_groups=8,
        cond_predict_scale=True,
    )
    g = torch.Generator().manual_seed(1)
    normalizer = LinearNormalizer()
    normalizer.fit(
        {
            "action": torch.rand(1000, 3, generator=g) * torch.tensor([100.0, 100.0, 60.0]),
            "mes_hand": 3000 + 24000 * torch.rand(1000, 1, generator=g),
            "mes_wrist_FE": 3000 + 24000 * torch.rand(1000, 1, generator=g),
        }
    )
    normalizer["image_in_hand"] = get_image_range_normalizer()
    policy.set_normalizer(normalizer)
    return policy


def _reference_obs(batch: int, seed: int) -> dict:
    import torch

    g = torch.Generator().manual_seed(seed)
    return {
        "image_in_hand": torch.rand(batch, 2, 3, 96, 128, generator=g),
        "mes_hand": 3000 + 24000 * torch.rand(batch, 2, 1, generator=g),
        "mes_wrist_FE": 3000 + 24000 * torch.rand(batch, 2, 1, generator=g),
    }


def _serve(threads: int) -> None:
    """The reference's inference worker: after warm-up, each line read on stdin asks for one
    timed `predict_action` on the next observation; the milliseconds go back on stdout."""
    import torch

    torch.set_num_threads(threads)
    policy = _reference_policy().eval()
    observations = [_reference_obs(1, i) for i in range(16)]
    with torch.no_grad():
        for obs in observations[:5]:
            policy.predict_action(obs)
        print("ready", flush=True)
        for i, _ in enumerate(sys.stdin):
            t0 = time.perf_counter()
            policy.predict_action(observations[i % len(observations)])
            print((time.perf_counter() - t0) * 1000, flush=True)


def _train_worker(threads: int, steps: int) -> dict:
    """The reference's training samples/s at batch 64 (after one warm-up step)."""
    import torch

    torch.set_num_threads(threads)
    policy = _reference_policy()
    policy.train()
    for m in policy.modules():  # the authors' training keeps BatchNorm frozen (peer-timing.md)
        if isinstance(m, torch.nn.BatchNorm2d):
            m.eval()
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4, weight_decay=1e-6)
    g = torch.Generator().manual_seed(2)
    batch = {
        "obs": _reference_obs(TRAIN_BATCH, 3),
        "action": torch.rand(TRAIN_BATCH, 8, 3, generator=g) * 100,
    }
    t0 = 0.0
    for i in range(steps + 1):
        if i == 1:
            t0 = time.perf_counter()
        loss = policy.compute_loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return steps * TRAIN_BATCH / (time.perf_counter() - t0)


def _reference_command(args, task: str) -> tuple[list[str], dict]:
    env = {**os.environ, "PYTHONPATH": str(Path(args.reference).resolve())}
    env["OMP_NUM_THREADS"] = str(args.threads)
    cmd = [args.reference_python, str(Path(__file__).resolve()), "--worker", task]
    cmd += ["--threads", str(args.threads), "--train-steps", str(args.train_steps)]
    return cmd, env


class ReferenceInference:
    """The reference's inference worker (a subprocess in its own environment), one timed call
    per `call()`."""

    def __init__(self, args):
        cmd, env = _reference_command(args, "infer")
        self.process = subprocess.Popen(
            cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        if self.process.stdout.readline().strip() != "ready":
            sys.exit("the reference worker failed to start (see its error above)")

    def call(self) -> float:
        self.process.stdin.write("\n")
        self.process.stdin.flush()
        return float(self.process.stdout.readline())

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=60)


def reference_training(args) -> float:
    cmd, env = _reference_command(args, "train")
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        sys.exit(f"the reference worker failed: {done.stderr.strip().splitlines()[-1:]}")
    return float(done.stdout.strip().splitlines()[-1])


# --- this project's side ---------------------------------------------------------------------


def our_paths():
    """Eager, exact and fast (C++ loop) at the paper's configuration, random weights."""
    from hannes_imitation.bench import EagerRunner, random_policy
    from hannes_imitation.policy.fast import FastPolicy

    policy = random_policy()
    return policy, {
        "eager": EagerRunner(policy),
        "exact": FastPolicy(policy, "exact"),
        "fast": FastPolicy(policy, "fast"),
    }


def our_call(runner, name: str, frames, encoders, i: int, to: int) -> float:
    """Milliseconds of one of our predictions on observation i = frames (i, i + 1); the fast
    paths observed frame i before (untimed), as a control loop observes each arriving frame."""
    import torch

    keys = None
    if name != "eager":
        runner.observe(frames[i], key=i)
        keys = tuple(range(i, i + to))
    g = torch.Generator().manual_seed(i)
    t0 = time.perf_counter()
    runner.predict(frames[i : i + to][None], encoders[i : i + 1], generator=g, frame_keys=keys)
    return (time.perf_counter() - t0) * 1000


def inference_round(args, policy, paths, reference: ReferenceInference) -> dict[str, list]:
    """`--runs` paired calls: the reference, then each of our paths, on the same load."""
    from hannes_imitation.bench import observations

    to = policy.config.obs_steps
    frames, encoders = observations(policy, args.runs + 5 + to, seed=2)
    for name, runner in paths.items():  # warm-up
        for i in range(3):
            our_call(runner, name, frames, encoders, i, to)
    times: dict[str, list] = {"reference": [], **{name: [] for name in paths}}
    for i in range(3, args.runs + 3):
        times["reference"].append(reference.call())
        for name, runner in paths.items():
            times[name].append(our_call(runner, name, frames, encoders, i, to))
    return times


def our_training(policy, steps: int) -> dict[str, float]:
    import copy

    import torch

    from hannes_imitation.bench import synthetic_batches, training_rate

    rates = {}
    for precision in ("no", "bf16"):
        model = copy.deepcopy(policy)
        batches = synthetic_batches(policy, TRAIN_BATCH)
        rates[precision] = training_rate(
            model, batches, steps, torch.device("cpu"), precision=precision
        )
    return rates


def _stats(ms) -> dict:
    import numpy as np

    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)), "n": len(ms)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", help="a checkout of real-stanford/diffusion_policy")
    parser.add_argument("--reference-python", default=".venv-reference/bin/python")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--runs", type=int, default=100, help="timed calls per path per round")
    parser.add_argument("--train-steps", type=int, default=6, help="0: skip training")
    parser.add_argument("--json", help="also write the measurements here")
    parser.add_argument("--worker", choices=("infer", "train"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker == "infer":
        _serve(args.threads)
        return
    if args.worker == "train":
        print(_train_worker(args.threads, args.train_steps))
        return
    if not args.reference or not (Path(args.reference) / "diffusion_policy").is_dir():
        parser.exit(2, "bench_reference: --reference must name a diffusion_policy checkout\n")
    if not Path(args.reference_python).is_file():
        parser.exit(2, f"bench_reference: no Python at {args.reference_python}\n")

    import torch

    torch.set_num_threads(args.threads)
    policy, paths = our_paths()
    rounds = []
    reference = ReferenceInference(args)
    try:
        for r in range(args.rounds):
            load = os.getloadavg()[0]
            times = inference_round(args, policy, paths, reference)
            row = {"load": load, **{name: _stats(ms) for name, ms in times.items()}}
            if args.train_steps:
                row["train_reference"] = reference_training(args)
                row["train"] = our_training(policy, args.train_steps)
            rounds.append(row)
            print(format_round(r, row), flush=True)
    finally:
        reference.close()
    print(format_summary(rounds))
    if args.json:
        report = {"threads": args.threads, "rounds": rounds}
        Path(args.json).write_text(json.dumps(report, indent=2))


def format_round(r: int, row: dict) -> str:
    ref = row["reference"]
    parts = [
        f"round {r + 1} (load {row['load']:.1f}): reference {ref['median']:.1f}/{ref['p99']:.1f} ms"
    ]
    for name in ("eager", "exact", "fast"):
        s = row[name]
        parts.append(
            f"{name} {s['median']:.2f}/{s['p99']:.2f} ms ({ref['median'] / s['median']:.1f}x, "
            f"p99 {ref['p99'] / s['p99']:.1f}x)"
        )
    if "train" in row:
        t, tr = row["train"], row["train_reference"]
        parts.append(
            f"training b{TRAIN_BATCH}: reference {tr:.1f}, fp32 {t['no']:.1f} "
            f"({t['no'] / tr:.1f}x), bf16 {t['bf16']:.1f} ({t['bf16'] / tr:.1f}x) samples/s"
        )
    return "; ".join(parts)


def format_summary(rounds: list[dict]) -> str:
    import numpy as np

    def med(values) -> float:
        return float(np.median(values))

    lines = ["", "median over rounds of the per-round figures (median / p99 ms, ratios):"]
    lines.append(
        "| path | median ms | p99 ms | vs reference median | vs reference p99 | vs own eager |"
    )
    lines.append("|---|---|---|---|---|---|")
    for name in ("reference", "eager", "exact", "fast"):
        m = med([r[name]["median"] for r in rounds])
        p = med([r[name]["p99"] for r in rounds])
        vs_ref = med([r["reference"]["median"] / r[name]["median"] for r in rounds])
        vs_p99 = med([r["reference"]["p99"] / r[name]["p99"] for r in rounds])
        vs_eager = med([r["eager"]["median"] / r[name]["median"] for r in rounds])
        lines.append(
            f"| {name} | {m:.2f} | {p:.2f} | {vs_ref:.1f}x | {vs_p99:.1f}x | {vs_eager:.1f}x |"
        )
    if "train" in rounds[0]:
        ref = med([r["train_reference"] for r in rounds])
        for key, label in (("no", "fp32"), ("bf16", "bf16")):
            ours = med([r["train"][key] for r in rounds])
            ratio = med([r["train"][key] / r["train_reference"] for r in rounds])
            lines.append(
                f"training batch {TRAIN_BATCH}, {label}: {ours:.1f} samples/s vs reference "
                f"{ref:.1f} ({ratio:.1f}x)"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
