"""Observability benchmark: can the policy see how far the palm is from the object?

The scripted expert closes the hand when the palm reaches the object; a policy has to see that
from palm frames alone. This collects expert approaches (policy palm frames up to the step where
the expert starts closing, with the distance from the palm's surface, where the camera sits, to
the nearest collision surface of the object), trains a small probe CNN for a fixed number of
steps on one CPU core and tests it on HELD-OUT objects (the 5 unseen ones) in HELD-OUT scenes
(other seeds: other poses, lighting, colours, paths), in all three scenarios. It also reports
how many frames at the closing step are nearly flat (grey-level std < 10), over all 20 objects x
3 scenarios.

The probe sees what a policy observing two frames 0.2 s apart sees (`PAIR_LAG`): the newest palm
frame and an earlier one, so that how fast the object grows in view (looming) can tell its
distance where its size alone cannot (the unseen objects have sizes the probe never saw).

    # one simulation (PYTHONPATH picks which source tree is measured):
    PYTHONPATH=src .venv/bin/python benchmarks/bench_observability.py collect \
        --frames /tmp/new.npz --out /tmp/new.json
    # the probe again on the same frames:
    .venv/bin/python benchmarks/bench_observability.py probe --frames /tmp/new.npz --out ...
    # the report from two runs (writes benchmarks/results/observability.md and a plot):
    .venv/bin/python benchmarks/bench_observability.py report /tmp/old.json /tmp/new.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import mujoco
import numpy as np
import torch
from torch import nn

from hannes_imitation.sim.collect import episode_seed
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.expert import ScriptedExpert
from hannes_imitation.sim.objects import load_objects_file
from hannes_imitation.tasks import SCENARIOS, SEEN_OBJECTS, UNSEEN_OBJECTS

FLAT_STD = 10.0
NEAR_M = 0.10
FAR_M = 0.35  # frames farther than this are left out of the probe's data
TRAIN_SCENES, TEST_SEEDS = 6, (100, 101)  # training scenes per seen object: seeds 0..N-1
PROBE_INPUTS = {"64x48": (64, 48), "128x96": (128, 96)}  # (w, h): half or all of the policy frame
PAIR_LAG = 4  # control periods between the probe's two frames (0.2 s: `obs_stride=4`)
TRAIN_STEPS = 6000  # fixed, so that the machine's load does not set the probe's training
FRAME_KEYS = ("frames", "distance", "episode")


def palm_object_distance(sim: GraspSim) -> float:
    """Distance (m) from the palm box (the camera's face) to the object's collision geoms."""
    m, d = sim.model, sim.data
    palm = m.geom("palm").id
    fromto = np.zeros(6)
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == sim._object and m.geom_contype[g]]
    return min(mujoco.mj_geomDistance(m, d, palm, g, 1.0, fromto) for g in geoms)


def approach(scenario: str, object_name: str, seed: int, objects=None):
    """Policy frames and palm-object distances of an expert trial up to its closing step
    (`objects`: user objects by name, as `load_objects_file` reads them)."""
    sim = GraspSim(scenario, object_name, seed, objects=objects)
    if hasattr(ScriptedExpert, "for_trial"):
        expert = ScriptedExpert.for_trial(sim, seed)
    else:  # the old simulation's source tree, measured for comparison, predates for_trial
        expert = ScriptedExpert(sim, np.random.default_rng(seed + 1))
    observation, frames, distances = sim.observe(), [], []
    while not sim.done:
        command = expert.act(sim)
        frames.append(observation.image)
        distances.append(palm_object_distance(sim))
        if expert.closing:
            break
        observation = sim.step(command)
    sim.close()
    return np.stack(frames), np.array(distances)


def collect(args) -> None:
    """Expert approaches of every object and scenario -> policy frames with their distances."""
    data = {"train": ([], [], []), "test": ([], [], [])}
    closing_std = []
    t0 = time.perf_counter()
    for split, objects, seeds in (
        ("train", SEEN_OBJECTS, range(args.train_scenes)),
        ("test", UNSEEN_OBJECTS, TEST_SEEDS),
    ):
        for scenario in SCENARIOS:
            for name in objects:
                for k in seeds:
                    frames, dist = approach(scenario, name, episode_seed(0, scenario, name, k))
                    grey = cv2.cvtColor(frames[-1], cv2.COLOR_RGB2GRAY)
                    closing_std.append((scenario, name, k, float(grey.std()), float(dist[-1])))
                    episode = len(data[split][0])
                    data[split][0].append(frames)
                    data[split][1].append(dist)
                    data[split][2].append(np.full(len(dist), episode))
    arrays = {
        f"{key}_{split}": np.concatenate(data[split][i])
        for split in data
        for i, key in enumerate(FRAME_KEYS)
    }
    np.savez(
        args.frames,
        **arrays,
        closing=json.dumps(closing_std),
        label=args.label,
        train_scenes=args.train_scenes,
    )
    print(f"collected in {time.perf_counter() - t0:.0f} s")
    probe(args)


def collect_shapes(args) -> None:
    """Expert approaches to the objects of an objects file (random shapes), for training only:
    more seen shapes for the probe to read distance from, in the same scenes' variety."""
    objects = load_objects_file(args.objects_file)
    frames, distances, episodes = [], [], []
    t0 = time.perf_counter()
    for scenario in SCENARIOS:
        for name in objects:
            for k in range(args.scenes):
                seed = episode_seed(0, scenario, name, k)
                images, dist = approach(scenario, name, seed, objects)
                episodes.append(np.full(len(dist), len(frames)))
                frames.append(images)
                distances.append(dist)
    np.savez(
        args.frames,
        frames_train=np.concatenate(frames),
        distance_train=np.concatenate(distances),
        episode_train=np.concatenate(episodes),
        shapes=len(objects),
        # the old simulation's source tree, measured for comparison, predates printed objects
        printed=sum(getattr(obj, "print_look", None) is not None for obj in objects.values()),
        scenes=args.scenes,
    )
    print(f"collected {len(frames)} approaches in {time.perf_counter() - t0:.0f} s")


def training_frames(saved, extra: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The training frames, distances and episode ids of a collection and of the (loaded) shape
    collections joined after it (their episodes renumbered to follow its own)."""
    frames, distances, episodes, offset = [], [], [], 0
    for part in [saved, *extra]:
        frames.append(part["frames_train"])
        distances.append(part["distance_train"])
        episodes.append(part["episode_train"] + offset)
        offset = episodes[-1].max() + 1
    return np.concatenate(frames), np.concatenate(distances), np.concatenate(episodes)


def frame_pairs(
    frames: np.ndarray, episode: np.ndarray, size: tuple[int, int], lag: int = PAIR_LAG
) -> np.ndarray:
    """(T, 2, h, w, 3) probe-sized frames: each step's frame `lag` steps earlier in its own
    episode (its first frame where the approach is younger) and its own."""
    small = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in frames])
    steps = np.arange(len(small))
    first = np.searchsorted(episode, episode)  # episodes are stored one after another
    earlier = np.maximum(steps - lag, first)
    return np.stack([small[earlier], small], axis=1)


def probe(args) -> None:
    """Train and test the probe on collected frames; write the result JSON."""
    saved = np.load(args.frames)
    shapes = [np.load(path) for path in args.extra_train]
    size = PROBE_INPUTS[args.input]
    split = {}
    for name in ("train", "test"):
        if name == "train":
            frames, distance, episode = training_frames(saved, shapes)
        else:
            frames, distance, episode = (saved[f"{key}_test"] for key in FRAME_KEYS)
        keep = distance < FAR_M
        split[name] = frame_pairs(frames, episode, size)[keep], distance[keep]
    (x_train, y_train), (x_test, y_test) = split["train"], split["test"]
    closing_std = json.loads(str(saved["closing"]))
    started = time.perf_counter()
    model = train_probe(x_train, y_train, args.train_steps)
    seconds = time.perf_counter() - started
    predicted = _predict(model, x_test)
    error = np.abs(predicted - y_test)
    near = y_test < NEAR_M
    near_train = y_train < NEAR_M  # how well it fits its own frames: is it data or capacity?
    fit_error = np.abs(_predict(model, x_train[near_train]) - y_train[near_train])
    stds = np.array([c[3] for c in closing_std])
    result = {
        "label": str(saved["label"]),
        "input": args.input,
        "train_scenes": int(saved["train_scenes"]),
        "train_shapes": sum(int(part["shapes"]) for part in shapes),
        "train_shapes_printed": sum(int(part["printed"]) for part in shapes),
        "frames": {"train": len(y_train), "test": len(y_test)},
        "train_steps": args.train_steps,
        "train_seconds": round(seconds, 1),
        "probe_median_error_m_near": float(np.median(error[near])),
        "probe_median_error_m_far": float(np.median(error[~near])),
        "probe_fit_error_m_near": float(np.median(fit_error)),
        "test_distance": y_test.tolist(),
        "test_predicted": predicted.tolist(),
        "flat_fraction": float(np.mean(stds < FLAT_STD)),
        "closing_std_mean": float(stds.mean()),
        "closing_std_p10": float(np.percentile(stds, 10)),
        "closing": closing_std,
    }
    print({k: v for k, v in result.items() if not isinstance(v, list)})
    Path(args.out).write_text(json.dumps(result))


def _probe() -> nn.Module:
    layers, c = [], 6  # two RGB frames stacked
    for out in (16, 32, 48, 64):
        layers += [nn.Conv2d(c, out, 3, stride=2, padding=1), nn.BatchNorm2d(out), nn.ReLU()]
        c = out
    return nn.Sequential(
        *layers,
        nn.AdaptiveAvgPool2d((3, 4)),  # the same head for either input size
        nn.Flatten(),
        nn.Linear(64 * 3 * 4, 64),
        nn.ReLU(),
        nn.Linear(64, 1),
    )


def _tensor(pairs: np.ndarray) -> torch.Tensor:
    """(N, 2, h, w, 3) uint8 -> (N, 6, h, w) in -0.5..0.5."""
    n, _, h, w, _ = pairs.shape
    x = torch.from_numpy(pairs).permute(0, 1, 4, 2, 3).reshape(n, 6, h, w)
    return x.float() / 255 - 0.5


def _predict(model: nn.Module, pairs: np.ndarray) -> np.ndarray:
    """The distances (m) the probe reads from frame pairs."""
    with torch.no_grad():
        chunks = [model(_tensor(pairs[i : i + 256])) for i in range(0, len(pairs), 256)]
    return np.exp(torch.cat(chunks).squeeze(1).numpy())


def train_probe(x_train, y_train, steps: int) -> nn.Module:
    """Train on log distance (every centimetre near contact counts as much as ten far away) for
    `steps` batches with a cosine-decayed rate; returns the probe in eval mode."""
    torch.manual_seed(0)
    torch.set_num_threads(1)
    model = _probe()
    optimiser = torch.optim.AdamW(model.parameters(), 2e-3, weight_decay=1e-4)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, steps)
    y = torch.from_numpy(np.log(np.clip(y_train, 0.002, None))).float()
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        batch = rng.integers(0, len(x_train), 64)
        images = _tensor(x_train[batch])
        if rng.random() < 0.5:  # mirror: the distance does not depend on left and right
            images = images.flip(3)
        loss = nn.functional.smooth_l1_loss(model(images).squeeze(1), y[batch], beta=0.1)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
    print(f"probe: {steps} steps in {time.perf_counter() - t0:.0f} s, last loss {loss.item():.3f}")
    return model.eval()


def _shapes(run: dict) -> str:
    """The random shapes a run trained on, e.g. "45 printed"."""
    shapes, printed = run.get("train_shapes", 0), run.get("train_shapes_printed", 0)
    if not shapes:
        return "none"
    return {0: f"{shapes} plain", shapes: f"{shapes} printed"}.get(
        printed, f"{shapes} ({printed} printed)"
    )


def _run_name(run: dict) -> str:
    shapes = _shapes(run)
    return run["label"] if shapes == "none" else f"{run['label']} + {shapes} shapes"


def report(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [json.loads(Path(p).read_text()) for p in args.runs]
    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 4.2), sharey=True)
    for ax, run in zip(np.atleast_1d(axes), runs, strict=True):
        d, p = np.array(run["test_distance"]) * 100, np.array(run["test_predicted"]) * 100
        ax.scatter(d, p, s=3, alpha=0.3)
        ax.plot([0, 35], [0, 35], "k--", lw=1)
        ax.set(
            xlim=(0, 35),
            ylim=(0, 35),
            xlabel="true palm-object distance (cm)",
            title=f"{_run_name(run)}: median error {100 * run['probe_median_error_m_near']:.1f} cm"
            " below 10 cm",
        )
    np.atleast_1d(axes)[0].set_ylabel("probe's estimate (cm)")
    fig.tight_layout()
    plot = Path(args.plot)
    plot.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(plot, dpi=110)

    def as_trained(key: str, default: object) -> str:  # what the runs did, not the defaults
        return "/".join(sorted({str(run.get(key, default)) for run in runs}))

    lines = [
        "# Observability: palm-to-object distance from palm frames",
        "",
        f"A probe CNN (4 conv layers; input: two {as_trained('input', '64x48')} palm frames",
        f"{PAIR_LAG} control periods apart) trained for {as_trained('train_steps', TRAIN_STEPS)}",
        "steps on one CPU core on the expert's approaches to the 15 seen objects",
        f"({as_trained('train_scenes', 3)} scenes each, seeds from 0), tested on the 5 unseen",
        "objects in held-out scenes (seeds 100-101: other poses, lighting, colours, paths), all",
        "three scenarios. Distance: from the palm's surface (where the camera sits) to the nearest",
        "collision surface of the object (`mj_geomDistance`). Flat frames: grey-level std < 10 of",
        "the 96x128 policy frame at the step where the scripted expert starts closing, over all 20",
        "objects x 3 scenarios (the training scenes of the seen, 100-101 of the unseen objects).",
        "The fit column is the probe's error on its own training frames below 10 cm: far below",
        "the test error, the probe lacks data or variety; near it, capacity or information.",
        "",
        "Random shapes: the objects of `hannes sim random-objects` added to the probe's training",
        "(`shapes`, two scenes per shape and scenario; the test objects stay the unseen five).",
        "",
        "| simulation | random shapes in training | probe median error, last 10 cm | 10-35 cm |"
        " fit, last 10 cm | flat frames at closing | closing-frame grey std (mean / lowest tenth)"
        " | test frames |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for run in runs:
        lines.append(
            f"| {run['label']} | {_shapes(run)} | "
            f"**{100 * run['probe_median_error_m_near']:.2f} cm** | "
            f"{100 * run['probe_median_error_m_far']:.2f} cm | "
            f"{100 * run.get('probe_fit_error_m_near', float('nan')):.2f} cm | "
            f"**{100 * run['flat_fraction']:.0f} %** | "
            f"{run['closing_std_mean']:.1f} / {run['closing_std_p10']:.1f} | "
            f"{run['frames']['test']} |"
        )
    lines += ["", f"![probe estimates]({Path(args.plot).relative_to(Path(args.out).parent)})"]
    lines += ["", "Reproduce:", "", "```bash", *args.commands, "```", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="expert approaches -> frames (.npz), then the probe")
    c.add_argument("--label", default="new")
    c.add_argument("--train-scenes", type=int, default=TRAIN_SCENES, help="per seen object")
    p = sub.add_parser("probe", help="the probe alone, on frames collected before")
    for command in (c, p):
        command.add_argument("--frames", required=True, help="the .npz of collected frames")
        command.add_argument("--out", required=True, help="the result JSON")
        command.add_argument("--train-steps", type=int, default=TRAIN_STEPS)
        command.add_argument("--input", choices=PROBE_INPUTS, default="64x48")
        command.add_argument(
            "--extra-train", nargs="*", default=[], help="`shapes` collections to train on too"
        )
    shapes = sub.add_parser("shapes", help="training approaches to an objects file's objects")
    shapes.add_argument("--objects-file", required=True, help="e.g. `hannes sim random-objects`")
    shapes.add_argument("--scenes", type=int, default=2, help="per object and scenario")
    shapes.add_argument("--frames", required=True, help="the .npz to write")
    r = sub.add_parser("report")
    r.add_argument("runs", nargs="+")
    r.add_argument("--out", default="benchmarks/results/observability.md")
    r.add_argument("--plot", default="benchmarks/results/observability.png")
    r.add_argument("--commands", nargs="*", default=[])
    args = parser.parse_args()
    commands = {"collect": collect, "shapes": collect_shapes, "probe": probe, "report": report}
    commands[args.command](args)


if __name__ == "__main__":
    main()
