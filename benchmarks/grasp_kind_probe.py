"""Does the palm camera tell a side grasp from a top grasp on objects it never saw, once the
objects' colours no longer do? A probe of the colour shortcut behind the wrist's wrong preset.

Among the paper's 15 seen objects the three taken from the side are white, blue and
white-and-yellow, while the yellow power drill, pear and tennis ball are taken from the top, so a
new yellow bottle (the mustard bottle, a side grasp) may look like a top grasp. This trains the
small probe CNN of `bench_observability.py` (two frames 0.2 s apart at 64x48, as the policy sees
them; `--lag` sets another spacing) to tell the grasp kind (`sim.grasp.taken_from_side`) from
the approach frames of expert demonstrations (from the start of the trial to the expert's
closing onset), in these arms:

- `plain`: a store of the 15 objects in their own colours;
- `frame hue`: the same store, each training pair's hue turned at random, whole frame
  (`appearance.rotate_hue`; as the policy's colour jitter with hue 0.5 does; `--no-frame-hue`
  leaves it out);
- `object hue`: a store of the same demonstrations collected with `--object-hue-jitter 0.5`
  (only the object's colours turned; the scene as it was), where `--object-hue` gives it;
- `height swap` and `height swap + hue`: the same collected with `--height-swap 0.5` (half the
  flat-bottomed objects' demos with the object stretched or squashed across the side-grasp
  height), without and with `--object-hue-jitter 0.5`, where `--height-swap` and
  `--height-swap-hue` give them.

and tests each on held-out demonstrations in their own colours: the 15 seen objects in new
scenes and the 5 unseen ones, per object and by time before closing. Two probe seeds per arm.

`--target turn` asks the decision the policy acts on instead: which way the expert turns P/S
(its command's sign), on the frames where it turns; that needs the grasp kind and the wrist's
roll, which only the view tells (P/S has no encoder). `--roll` gives the probe's head the
camera's gravity direction too (privileged: the store's `camera_gravity`), an upper bound on
what a roll estimator beside the policy could add.

    .venv/bin/python benchmarks/grasp_kind_probe.py --plain runs/reproduce-v33p/dataset.zarr \\
        --object-hue runs/reproduce-v34/dataset.zarr --test runs/probe/seen.zarr \\
        runs/probe/unseen.zarr --out docs/images/grasp_kind_probe.png \\
        --table benchmarks/results/grasp_kind_probe.md
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from bench_observability import PAIR_LAG, PROBE_INPUTS, _probe, _tensor, frame_pairs
from failure_modes import save_figure
from tqdm import tqdm

from hannes_imitation.data.schema import GRAVITY_KEY
from hannes_imitation.data.store import DatasetStore
from hannes_imitation.device import CONTROL_PERIOD_S
from hannes_imitation.sim.appearance import rotate_hue
from hannes_imitation.sim.grasp import taken_from_side
from hannes_imitation.sim.objects import get_object

SIZE = PROBE_INPUTS["64x48"]
CLOSING_UNITS = 5.0  # the expert's hand command past this: closing has started
TRAIN_STEPS = 1500
SEEDS = (0, 1)
BINS_S = ((0.0, 1.0), (1.0, 2.0), (2.0, 99.0))  # time before the expert's closing onset
WHAT = {  # per target: what the probe reads, and from which frames
    "kind": ("the grasp kind (side or top)", "approach frames"),
    "turn": ("which way the expert turns P/S", "frames where the expert turns P/S"),
}


def side_grasp(object_name: str) -> bool:
    return taken_from_side(get_object(object_name).half_extents())


def demo_side_grasp(label: dict) -> bool:
    """The grasp kind of one demo: its object's, or that of the height a height swap gave it."""
    if "object_height_m" in label:
        return taken_from_side((0.0, 0.0, label["object_height_m"] / 2))
    return side_grasp(label["object"])


def approach_pairs(path: Path, lag: int = PAIR_LAG) -> dict[str, np.ndarray]:
    """Every approach step's probe pair (its frame and the one `lag` steps before), with its
    episode's object, its label (side grasp) and how long before the expert's closing onset it
    is (s)."""
    store = DatasetStore(path)
    frames, objects, side, before, episode, turn, gravity = [], [], [], [], [], [], []
    for e, label in enumerate(tqdm(store.labels, desc=f"read {path.name}", unit="demo")):
        start, stop = store.episode_bounds(e)
        hand = store.read("ref_move_hand", start, stop)
        closing = (
            int(np.argmax(hand > CLOSING_UNITS)) if (hand > CLOSING_UNITS).any() else len(hand)
        )
        images = store.read("image_in_hand", start, start + closing + 1)
        turn.append(store.read("ref_move_wrist_PS", start, start + len(images)).ravel())
        gravity.append(store.read(GRAVITY_KEY, start, start + len(images)))
        frames.append(images)
        objects += [label["object"]] * len(images)
        side += [demo_side_grasp(label)] * len(images)
        before.append((closing - np.arange(len(images))) * CONTROL_PERIOD_S)
        episode += [e] * len(images)
    episode = np.array(episode)
    return {
        "pairs": frame_pairs(np.concatenate(frames), episode, SIZE, lag),
        "object": np.array(objects),
        "side": np.array(side),
        "before_s": np.concatenate(before),
        "turn": np.concatenate(turn),
        "gravity": np.concatenate(gravity).astype(np.float32),
    }


def for_target(data: dict, target: str) -> dict:
    """The frames and labels of `target`: every approach frame's grasp kind ("kind", label
    side), or the frames where the expert turns P/S and which way ("turn", label positive)."""
    if target == "kind":
        return {**data, "label": data["side"]}
    keep = data["turn"] != 0
    return {**{k: v[keep] for k, v in data.items()}, "label": data["turn"][keep] > 0}


def hue_turned(pairs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Each pair's two frames turned by one random share of the hue circle."""
    return np.stack([rotate_hue(pair, rng.uniform(-0.5, 0.5)) for pair in pairs])


class Probe(torch.nn.Module):
    """`bench_observability`'s probe CNN; with `roll` its head also gets the newest frame's
    camera gravity direction (3 numbers)."""

    def __init__(self, roll: bool):
        super().__init__()
        net = _probe()
        self.roll = roll
        self.trunk = net[:-1]
        self.head = torch.nn.Linear(net[-1].in_features + 3, 1) if roll else net[-1]

    def forward(self, images: torch.Tensor, gravity: torch.Tensor) -> torch.Tensor:
        features = self.trunk(images)
        if self.roll:
            features = torch.cat([features, gravity], 1)
        return self.head(features).squeeze(1)


def train(data: dict, seed: int, frame_hue: bool, mirror: bool, roll: bool) -> torch.nn.Module:
    """The probe, `TRAIN_STEPS` batches of 64 with a cosine-decayed rate, both labels drawn
    equally often (the store has about one side grasp in five); `mirror`: half the batches
    mirrored left to right (a mirrored view is the same grasp kind, but not the same turn)."""
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    model = Probe(roll)
    optimiser = torch.optim.AdamW(model.parameters(), 2e-3, weight_decay=1e-4)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, TRAIN_STEPS)
    rng = np.random.default_rng(seed)
    groups = [np.flatnonzero(data["label"] == kind) for kind in (False, True)]
    for _ in range(TRAIN_STEPS):
        batch = np.concatenate([rng.choice(g, 32) for g in groups])
        pairs = data["pairs"][batch]
        if frame_hue:
            pairs = hue_turned(pairs, rng)
        images = _tensor(pairs)
        if mirror and rng.random() < 0.5:
            images = images.flip(3)
        target = torch.from_numpy(data["label"][batch]).float()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(
            model(images, torch.from_numpy(data["gravity"][batch])), target
        )
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
    return model.eval()


def probability(model: torch.nn.Module, data: dict) -> np.ndarray:
    pairs, gravity = data["pairs"], torch.from_numpy(data["gravity"])
    with torch.no_grad():
        chunks = [
            model(_tensor(pairs[i : i + 512]), gravity[i : i + 512])
            for i in range(0, len(pairs), 512)
        ]
    return torch.sigmoid(torch.cat(chunks)).numpy()


def scores(tests: dict, models: list) -> dict:
    """Per object and time bin, the share of frames whose label the probes get right (pooled
    over the probe seeds)."""
    out = defaultdict(dict)
    for name, data in tests.items():
        right = np.mean([(probability(m, data) > 0.5) == data["label"] for m in models], 0)
        for obj in dict.fromkeys(data["object"]):
            here = data["object"] == obj
            out[obj]["all"] = float(right[here].mean())
            for lo, hi in BINS_S:
                sel = here & (data["before_s"] >= lo) & (data["before_s"] < hi)
                out[obj][f"{lo:g}-{hi:g} s"] = float(right[sel].mean()) if sel.any() else np.nan
            out[obj]["test"] = name
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plain", type=Path, help="the 15 objects' store")
    parser.add_argument("--object-hue", type=Path, help="... collected with hues")
    parser.add_argument("--height-swap", type=Path, help="... collected with height swaps")
    parser.add_argument("--height-swap-hue", type=Path, help="... with height swaps and hues")
    parser.add_argument("--no-frame-hue", action="store_true", help="leave out the frame hue arm")
    parser.add_argument("--test", type=Path, nargs="+", required=True, help="held-out stores")
    parser.add_argument("--out", type=Path, required=True, help="the figure (PNG)")
    parser.add_argument("--table", type=Path, required=True, help="the table (Markdown)")
    parser.add_argument("--target", choices=("kind", "turn"), default="kind")
    parser.add_argument("--roll", action="store_true", help="give the probe the camera's roll")
    parser.add_argument(
        "--lag", type=int, default=PAIR_LAG, help="control periods between the two frames"
    )
    args = parser.parse_args()
    if not (args.plain or args.object_hue or args.height_swap or args.height_swap_hue):
        parser.error("give at least one training store")
    tests = {p.stem: for_target(approach_pairs(p, args.lag), args.target) for p in args.test}
    arms = {}
    if args.plain:
        plain = for_target(approach_pairs(args.plain, args.lag), args.target)
        arms["plain"] = (plain, False)
        if not args.no_frame_hue:
            arms["frame hue"] = (plain, True)
    for arm, store in (
        ("object hue", args.object_hue),
        ("height swap", args.height_swap),
        ("height swap + hue", args.height_swap_hue),
    ):
        if store:
            arms[arm] = (for_target(approach_pairs(store, args.lag), args.target), False)
    results, seconds = {}, {}
    for arm, (data, frame_hue) in arms.items():
        started = time.perf_counter()
        models = [
            train(data, seed, frame_hue, mirror=args.target == "kind", roll=args.roll)
            for seed in tqdm(SEEDS, desc=arm, unit="probe")
        ]
        seconds[arm] = (time.perf_counter() - started) / len(SEEDS)
        results[arm] = scores(tests, models)
    first = next(iter(arms))
    objects = list(results[first])
    what, frames = WHAT[args.target]
    heading = what[0].upper() + what[1:] + (", the camera's roll given," if args.roll else "")
    columns = ["all", *(f"{lo:g}-{hi:g} s" for lo, hi in BINS_S)]
    lines = [
        f"{heading} read from two palm frames {args.lag * CONTROL_PERIOD_S:g} s apart (64x48), "
        f"{TRAIN_STEPS} probe steps, {len(SEEDS)} probe seeds pooled; share of {frames} right, "
        "in time before the expert's closing onset. Train: "
        + ", ".join(f"{a} {s:.0f} s" for a, s in seconds.items()),
        "",
        "| object | test | kind | " + " | ".join(f"{a}: {c}" for a in arms for c in columns) + " |",
        "|---|---|---|" + "---|" * (len(arms) * len(columns)),
    ]
    for obj in objects:
        row = [f"{100 * results[a][obj][c]:.0f} %" for a in arms for c in columns]
        kind = "side" if side_grasp(obj) else "top"
        lines.append(
            f"| {obj} | {results[first][obj]['test']} | {kind} | " + " | ".join(row) + " |"
        )
    for name in tests:
        for arm in arms:
            group = [results[arm][o]["all"] for o in objects if results[arm][o]["test"] == name]
            lines.append(f"\n{name}, {arm}: mean over objects {100 * np.mean(group):.0f} %")
    args.table.parent.mkdir(parents=True, exist_ok=True)
    args.table.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    fig, ax = plt.subplots(figsize=(11, 4.2))
    width = 0.8 / len(arms)
    x = np.arange(len(objects))
    for i, arm in enumerate(arms):
        ax.bar(
            x + (i - (len(arms) - 1) / 2) * width,
            [100 * results[arm][o]["all"] for o in objects],
            width,
            label=arm,
        )
    ax.set_xticks(
        x,
        [f"{o}\n({'side' if side_grasp(o) else 'top'})" for o in objects],
        rotation=70,
        fontsize=7,
    )
    ax.axhline(50, color="grey", lw=0.8, ls=":")
    ax.set_ylabel(f"{frames} right (%)", fontsize=8)
    ax.set_title(
        f"{heading} from two palm frames (pair lag {args.lag} steps),\nprobe trained on "
        f"the 15 seen objects' demos: {', '.join(arms)}",
        fontsize=9,
    )
    ax.legend(fontsize=8, loc="lower left", ncols=3)
    save_figure(fig, args.out)
    print(args.out)


if __name__ == "__main__":
    main()
