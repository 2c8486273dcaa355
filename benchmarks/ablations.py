"""Why does the learned policy close early? Ablations of the CPU preset on one fixed store.

Each variant trains the cpu-small preset as it was before these ablations changed it (ResNet-18,
one noising per sample: `ABLATED_PRESET`) with one change on the same store (seeds fixed), then
is measured the same way:

- offline, on held-out expert demonstrations replayed in the simulation with the palm's
  distance to the grasp pose: the hand action's error where the expert's hand is at 0 (far from
  closing), its spread over sampling seeds, and the hand error binned by distance;
- in closed loop (`hannes eval`: controller, safety filter, simulated user), on a fixed set of
  seen and unseen objects x the 3 scenarios; invalid trials count as failures. Each trial also
  says when the hand started closing against when the user's approach arrived.

Variants with `source` reuse another's training and change only inference (EMA off: the raw
weights; the DDIM sampler). Every stage writes its output under OUT/VARIANT/ and is skipped
when that output exists, so an interrupted run continues (`train --resume` for a training cut
short). `--report` writes docs/ablations.md and its figures from whatever has finished.

    .venv/bin/python benchmarks/ablations.py --source runs/reproduce-v2/dataset.zarr \\
        --out runs/ablations [--only base no-encoders] [--report docs/ablations.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hannes_imitation.data.store import DatasetStore, building_store
from hannes_imitation.data.windows import observation_steps
from hannes_imitation.evaluate import evaluate
from hannes_imitation.folders import file_written_atomically, write_text_atomically
from hannes_imitation.policy.checkpoint import load_policy, save_policy
from hannes_imitation.policy.config import preset
from hannes_imitation.provenance import machine_label
from hannes_imitation.sim.collect import run_demo
from hannes_imitation.tasks import SCENARIOS, SEEN_OBJECTS
from hannes_imitation.train import BEST, LAST, STATE_FILE, train
from hannes_imitation.training_state import read_state

STORE_DEMOS_PER_CELL = 1  # demos per (seen object, scenario) in the ablation store: 45 episodes
HELD_OUT_OBJECTS = ("004_sugar_box", "013_apple", "021_bleach_cleanser", "044_flat_screwdriver")
HELD_OUT_INDEX = 50  # demo index of the held-out replays: never collected into a store
EVAL_SEEN = ("004_sugar_box", "008_pudding_box", "013_apple", "021_bleach_cleanser")
EVAL_SEEN += ("044_flat_screwdriver", "061_foam_brick")
EVAL_UNSEEN = ("006_mustard_bottle", "011_banana", "025_mug")
EVAL_SEED = 2025  # closed-loop trial seeds, the same for every variant
SAMPLING_SEEDS = 4  # offline: samples per step, for the spread
DISTANCE_BINS_CM = (0, 1, 3, 10, 30, 100)
ENCODER_PROBE_UNITS = (0, 20, 40, 60)
EARLY_UNITS = 20.0  # offline: a predicted hand above this where the expert's is 0 would close


@dataclass(frozen=True)
class Variant:
    name: str
    what: str
    overrides: tuple[str, ...] = ()  # `--set` assignments on the cpu-small preset
    source: str | None = None  # reuse this variant's training...
    inference: str | None = None  # ...with "raw-weights" (no EMA) or "ddim"
    run: str | None = None  # a run trained elsewhere (on another store): only measured here
    baseline: str | None = None  # a built-in policy (`hannes eval --policy`): nothing trained


BASE_EPOCHS = 10
# cpu-small as it was when these ablations chose its encoder and noisings: every variant's base
ABLATED_PRESET = ("vision_backbone=resnet18", "noisings_per_sample=1")
VARIANTS = (
    Variant("base", "cpu-small, 10 epochs", (f"epochs={BASE_EPOCHS}",)),
    Variant(
        "no-encoders",
        "encoder inputs masked (causal confusion check)",
        (f"epochs={BASE_EPOCHS}", "encoder_inputs=false"),
    ),
    Variant("no-ema", "base's raw weights (EMA off)", source="base", inference="raw-weights"),
    Variant("ddim", "base with the DDIM sampler (10 steps)", source="base", inference="ddim"),
    Variant(
        "resnet10",
        "lighter encoder: ResNet-10 (1 block per stage)",
        (f"epochs={BASE_EPOCHS}", "vision_backbone=resnet10"),
    ),
    Variant(
        "resnet10-noisings-4",
        "ResNet-10, 4 noisings per sample (one image encoding each)",
        (f"epochs={BASE_EPOCHS}", "vision_backbone=resnet10", "noisings_per_sample=4"),
    ),
    Variant(
        "full-store",
        "ResNet-10 on the whole v2 store (437 demos), 4 epochs: 2,696 steps",
        ("vision_backbone=resnet10", "epochs=4"),
        run="runs/reproduce-v2/run",
    ),
    Variant(
        "full-store-noisings-4",
        "ResNet-10, 4 noisings per sample, the whole v2 store, 3 epochs: 2,022 steps",
        ("vision_backbone=resnet10", "noisings_per_sample=4", "epochs=3"),
        run="runs/long/resnet10-n4-e3",
    ),
    Variant(
        "full-store-crop",
        "full-store-noisings-4 with random crops of 90 % of the frame (44x58 of 48x64)",
        ("vision_backbone=resnet10", "noisings_per_sample=4", "epochs=3", "crop_shape=[44,58]"),
        run="runs/long/crop-n4-e3",
    ),
    Variant(
        "full-store-stride-4",
        "full-store-noisings-4 observing frames 4 steps (0.2 s) apart instead of consecutive",
        ("vision_backbone=resnet10", "noisings_per_sample=4", "epochs=3", "obs_stride=4"),
        run="runs/long/stride4-n4-e3",
    ),
    Variant(
        "full-store-stride-4-long",
        "full-store-stride-4 trained longer: 10 epochs, 6,740 steps",
        ("vision_backbone=resnet10", "noisings_per_sample=4", "epochs=10", "obs_stride=4"),
        run="runs/long/stride4-n4-e10",
    ),
    Variant(
        "full-store-colour",
        "full-store-stride-4 with colour jitter: brightness, contrast, saturation x(0.6-1.4), "
        "hue +-0.5 turn, one draw per sample",
        (
            "vision_backbone=resnet10",
            "noisings_per_sample=4",
            "epochs=3",
            "obs_stride=4",
            "colour_jitter=0.4",
            "hue_jitter=0.5",
        ),
        run="runs/long/colour-stride4-n4-e3",
    ),
    Variant(
        "naive",
        "baseline: the wrist never moves, the user closes the hand at grasp distance",
        baseline="naive",
    ),
    Variant(
        "crop",
        "random-crop augmentation, 90 % of the frame (44x58 of 48x64)",
        (f"epochs={BASE_EPOCHS}", "crop_shape=[44,58]"),
    ),
    Variant("epochs-3", "3 epochs", ("epochs=3",)),
    Variant("epochs-30", "30 epochs", ("epochs=30",)),
    Variant(
        "image-96x128",
        "resnet10-noisings-4 at the paper's image size, 96x128",
        (
            f"epochs={BASE_EPOCHS}",
            "vision_backbone=resnet10",
            "noisings_per_sample=4",
            "image_shape=[96,128]",
        ),
    ),
    Variant(
        "obs-4",
        "4 observed frames instead of 2",
        (f"epochs={BASE_EPOCHS}", "obs_steps=4"),
    ),
)
BY_NAME = {v.name: v for v in VARIANTS}


def build_store(source: Path, out: Path) -> Path:
    """The first STORE_DEMOS_PER_CELL demos of each (seen object, scenario) of `source`."""
    path = out / "store.zarr"
    if path.exists():
        return path
    store = DatasetStore(source)
    kept: dict[tuple, int] = {}
    with building_store(path) as writer:
        for i, label in enumerate(store.labels):
            cell = (label["scenario"], label["object"])
            if label["object"] in SEEN_OBJECTS and kept.get(cell, 0) < STORE_DEMOS_PER_CELL:
                kept[cell] = kept.get(cell, 0) + 1
                writer.append(store.episode(i), label)
    return path


def held_out_demos(out: Path) -> dict[str, np.ndarray]:
    """Expert demonstrations never stored, with the palm's distance to the grasp pose."""
    path = out / "held_out.npz"
    if not path.exists():
        parts: dict[str, list] = {"images": [], "encoders": [], "actions": [], "distance": []}
        parts["episode"] = []
        demos = [(s, o) for s in SCENARIOS for o in HELD_OUT_OBJECTS]
        for n, (scenario, name) in enumerate(demos):
            demo = run_demo(scenario, name, HELD_OUT_INDEX)
            for key, value in (
                ("images", demo.images),
                ("encoders", demo.encoders),
                ("actions", demo.actions),
                ("distance", demo.distance_to_grasp_m),
                ("episode", np.full(len(demo.actions), n)),
            ):
                parts[key].append(value)
        arrays = {k: np.concatenate(v) for k, v in parts.items()}
        with file_written_atomically(path) as tmp, tmp.open("wb") as file:
            np.savez_compressed(file, **arrays)
    return dict(np.load(path))


def episode_starts(episodes: np.ndarray) -> np.ndarray:
    """Per step of the held-out replays, the index of its episode's first step."""
    first = {e: np.flatnonzero(episodes == e)[0] for e in np.unique(episodes)}
    return np.array([first[e] for e in episodes])


def checkpoint_of(variant: Variant, out: Path) -> Path:
    """The variant's checkpoint, derived from its source's run for inference-only variants."""
    if variant.run is not None:
        return Path(variant.run) / BEST
    if variant.source is None:
        return out / variant.name / "run" / BEST
    folder = out / variant.name / "checkpoint"
    if folder.exists():
        return folder
    source = out / variant.source / "run"
    policy = load_policy(source / BEST)
    if variant.inference == "raw-weights":
        policy.load_state_dict(read_state(source / LAST / STATE_FILE)["model"])
    elif variant.inference == "ddim":
        from hannes_imitation.policy.diffusion import DiffusionPolicy

        config = dataclasses.replace(policy.config, sampler="ddim")
        ddim = DiffusionPolicy(config, policy.normalizer)
        ddim.load_state_dict(policy.state_dict())
        policy = ddim
    save_policy(policy, folder, extra={"ablation": variant.name})
    return folder


def train_variant(variant: Variant, store: Path, out: Path) -> float:
    """Train (or finish training) the variant; its training wall time in seconds."""
    run = out / variant.name / "run"
    timing = out / variant.name / "train_s.json"
    if timing.exists():
        return json.loads(timing.read_text())["train_s"]
    if variant.run is not None:  # trained elsewhere: its training loop's own time
        from ablations_report import training_minutes

        return 60 * training_minutes(Path(variant.run))
    started = time.perf_counter()
    config = preset("cpu-small").with_overrides([*ABLATED_PRESET, *variant.overrides])
    if (run / LAST / STATE_FILE).exists():
        train(None, run, resume=True)
    else:
        train(store, run, config)
    spent = time.perf_counter() - started
    timing.write_text(json.dumps({"train_s": round(spent, 1), "machine": machine_label()}))
    return spent


def offline(policy, demos: dict[str, np.ndarray]) -> dict:
    """The hand action's error and spread over sampling seeds on the held-out replays."""
    import torch

    index = np.arange(len(demos["episode"]))
    window = observation_steps(index, policy.config.obs_lags, episode_starts(demos["episode"]))
    images = torch.from_numpy(demos["images"][window]).permute(0, 1, 4, 2, 3)
    encoders = torch.from_numpy(demos["encoders"][window]).float()
    hands = []
    for seed in range(SAMPLING_SEEDS):
        generator = torch.Generator().manual_seed(seed)
        chunks = [
            policy.predict(images[i : i + 256], encoders[i : i + 256], generator).executed[:, 0]
            for i in range(0, len(images), 256)
        ]
        hands.append(torch.cat(chunks).numpy())
    predicted = np.stack(hands)  # (seeds, T, 3)
    expert = demos["actions"]
    hand_error = np.abs(predicted[..., 0] - expert[None, :, 0])
    open_steps = expert[:, 0] == 0
    distance_cm = demos["distance"] * 100
    bins = []
    for low, high in itertools.pairwise(DISTANCE_BINS_CM):
        sel = (distance_cm >= low) & (distance_cm < high)
        bins.append(
            {
                "from_cm": low,
                "to_cm": high,
                "steps": int(sel.sum()),
                "hand_error": float(hand_error[:, sel].mean()) if sel.any() else None,
            }
        )
    return {
        "hand_vs_encoder": encoder_sensitivity(policy, images, encoders, open_steps),
        "hand_error_open": float(hand_error[:, open_steps].mean()),
        "hand_error_open_p90": float(np.percentile(hand_error[:, open_steps], 90)),
        "hand_spread_open": float(predicted[:, open_steps, 0].std(axis=0).mean()),
        "early_close_steps": float((predicted[:, open_steps, 0] > EARLY_UNITS).mean()),
        "hand_error": float(hand_error.mean()),
        "fe_error": float(np.abs(predicted[..., 1] - expert[None, :, 1]).mean()),
        "ps_error": float(np.abs(predicted[..., 2] - expert[None, :, 2]).mean()),
        "by_distance": bins,
    }


def encoder_sensitivity(policy, images, encoders, open_steps: np.ndarray) -> dict:
    """The mean predicted hand where the expert's is 0, with the hand encoder's reading set to
    0, 20, 40 and 60 units: how much the policy copies its own hand's state (causal
    confusion) rather than reading the images. One sampling seed."""
    import torch

    steps = np.flatnonzero(open_steps)
    out = {}
    for units in ENCODER_PROBE_UNITS:
        probe = encoders[steps].clone()
        probe[..., 0] = units
        generator = torch.Generator().manual_seed(0)
        hands = [
            policy.predict(images[steps[i : i + 256]], probe[i : i + 256], generator).executed
            for i in range(0, len(steps), 256)
        ]
        out[str(units)] = float(torch.cat(hands)[:, 0, 0].mean())
    return out


def still_wrist_offline(demos: dict[str, np.ndarray]) -> dict:
    """Offline errors of a wrist that never moves (P/S at 0, F/E held at its start): the
    floor a learned wrist has to beat on the held-out replays."""
    start = episode_starts(demos["episode"])
    expert = demos["actions"]
    return {
        "fe_error": float(np.abs(expert[:, 1] - demos["encoders"][start, 1]).mean()),
        "ps_error": float(np.abs(expert[:, 2]).mean()),
    }


def closed_loop(policy: str, out: Path, workers: int) -> dict:
    results = {}
    for side, objects in (("seen", EVAL_SEEN), ("unseen", EVAL_UNSEEN)):
        folder = out / f"eval_{side}"
        if (folder / "results.json").exists():
            report = json.loads((folder / "results.json").read_text())
        else:
            if folder.exists():  # an interrupted evaluation: start it again
                shutil.rmtree(folder)
            report = evaluate(
                policy,
                SCENARIOS,
                objects,
                1,
                folder,
                workers=workers,
                seed=EVAL_SEED,
                videos=1,
                inference="exact",
            )
        results[side] = summarize(report)
    return results


def summarize(report: dict) -> dict:
    """The evaluation's overall success (its table counts invalid trials as failures), its
    invalid trials and how often the wrist was right."""
    trials = report["trials"]
    overall = report["table"]["overall"]
    return {
        "trials": overall["trials"],
        "won": overall["successes"],
        "invalid": sum(bool(t["sim_invalid"]) for t in trials),
        "wrist_right": sum(bool(t["extra"].get("wrist_right")) for t in trials),
    }


def run_variant(variant: Variant, store: Path, out: Path, workers: int) -> dict:
    folder = out / variant.name
    result_path = folder / "result.json"
    if result_path.exists():
        return json.loads(result_path.read_text())
    folder.mkdir(parents=True, exist_ok=True)
    result = {"variant": dataclasses.asdict(variant), "train_s": None, "config": None}
    if variant.baseline is not None:
        result["offline"] = still_wrist_offline(held_out_demos(out))
        result["closed_loop"] = closed_loop(variant.baseline, folder, workers)
    else:
        if variant.source is None:
            result["train_s"] = train_variant(variant, store, out)
        checkpoint = checkpoint_of(variant, out)
        policy = load_policy(checkpoint)
        result["config"] = policy.config.to_dict()
        result["offline"] = offline(policy, held_out_demos(out))
        result["closed_loop"] = closed_loop(str(checkpoint), folder, workers)
    result["machine"] = machine_label()
    write_text_atomically(result_path, json.dumps(result, indent=2))
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", type=Path, default=Path("runs/reproduce-v2/dataset.zarr"))
    parser.add_argument("--out", type=Path, default=Path("runs/ablations"))
    parser.add_argument("--only", nargs="*", choices=list(BY_NAME), help="variants to run")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--report", type=Path, help="write the write-up (no runs)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.report:
        from ablations_report import write_report

        write_report(args.out, args.report, VARIANTS)
        return 0
    store = build_store(args.source, args.out)
    held_out_demos(args.out)
    for variant in [BY_NAME[n] for n in args.only] if args.only else VARIANTS:
        print(f"[{variant.name}] {variant.what}", flush=True)
        result = run_variant(variant, store, args.out, args.workers)
        loop = result["closed_loop"]
        print(
            f"[{variant.name}] seen {loop['seen']['won']}/{loop['seen']['trials']}, unseen "
            f"{loop['unseen']['won']}/{loop['unseen']['trials']}, offline P/S error "
            f"{result['offline']['ps_error']:.1f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
