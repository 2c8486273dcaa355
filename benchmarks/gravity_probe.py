"""Does a policy's image encoder carry the camera's roll? A linear probe on frozen features.

Finding 36 trained a gravity head into the encoder (`gravity_loss_weight`) and lost the new
objects' grasps for it. The cheaper question first: does the encoder trained on actions alone
already carry the roll? This script encodes single frames of the run's training episodes with
the checkpoint's frozen encoder, fits a ridge regression from the 512 features to the recorded
`data/camera_gravity`, and scores the normalised prediction on the held-out episodes (and on
the episodes of any further store, such as demonstrations of new objects), beside one
constant direction (the training frames' mean): the angle between predicted and recorded
gravity, mean and 90th percentile, per scenario.

    .venv/bin/python benchmarks/gravity_probe.py \\
        --checkpoint runs/reproduce-v27/run/checkpoints/best \\
        --store runs/reproduce-v27/training.zarr \\
        --table docs/results-NAME/gravity_probe.md unseen=runs/reproduce-v26/unseen_probe.zarr
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hannes_imitation.data.schema import GRAVITY_KEY, IMAGE_KEY
from hannes_imitation.data.store import DatasetStore
from hannes_imitation.data.windows import episode_identities
from hannes_imitation.policy.checkpoint import load_policy
from hannes_imitation.provenance import machine_label, policy_label
from hannes_imitation.validate import (
    angle_deg,
    encode_each_frame,
    image_roll_deg,
    select_episodes,
)

RIDGE = 1e-3  # per frame, on standardised features: keeps 512 unknowns stable on ~10^4 frames


def encode(policy, store, episodes, every: int, batch: int = 512) -> tuple[np.ndarray, ...]:
    """(features (N, 512), recorded gravity (N, 3), scenario per frame) of every `every`-th
    frame of `episodes`, each frame encoded on its own."""
    features, gravity, scenarios = [], [], []
    for e in tqdm(episodes, desc="encode", unit="episode"):
        data = store.episode(e, (IMAGE_KEY, GRAVITY_KEY))
        images = data[IMAGE_KEY][::every]
        features.append(encode_each_frame(policy, images, "cpu", batch).float().numpy())
        gravity.append(data[GRAVITY_KEY][::every])
        scenarios += [store.scenarios[e]] * len(images)
    return np.concatenate(features), np.concatenate(gravity), np.array(scenarios)


class RidgeProbe:
    """A ridge regression from standardised features to gravity, read as a unit direction."""

    def __init__(self, features: np.ndarray, target: np.ndarray):
        self.mean, self.scale = features.mean(0), features.std(0) + 1e-6
        x = (features - self.mean) / self.scale
        gram = x.T @ x + RIDGE * len(x) * np.eye(x.shape[1])
        self.bias = target.mean(0)
        self.weights = np.linalg.solve(gram, x.T @ (target - self.bias))

    def __call__(self, features: np.ndarray) -> np.ndarray:
        predicted = ((features - self.mean) / self.scale) @ self.weights + self.bias
        return predicted / np.linalg.norm(predicted, axis=1, keepdims=True)


def rows(name: str, probe: RidgeProbe, constant, features, gravity, scenarios) -> list[str]:
    """Markdown rows: the probe's and the constant's angle, all frames and per scenario."""
    predicted = probe(features)
    out = []
    for group in ["all", *sorted(set(scenarios))]:
        keep = np.ones(len(scenarios), bool) if group == "all" else scenarios == group
        error = angle_deg(predicted[keep], gravity[keep])
        fixed = angle_deg(constant, gravity[keep]).mean()
        out.append(
            f"| {name} | {group} | {keep.sum()} | {error.mean():.1f} | "
            f"{np.percentile(error, 90):.1f} | {fixed:.1f} |"
        )
    return out


def first_per_scenario(store, episodes) -> list[int]:
    """The first of `episodes` in each scenario, in scenario order."""
    first = {}
    for e in episodes:
        first.setdefault(store.scenarios[e], e)
    return [first[s] for s in sorted(first)]


def plot_rolls(policy, probe: RidgeProbe, groups: list[tuple], path: Path, caption: str) -> None:
    """The camera's roll in the picture, recorded and as the probe reads it frame by frame,
    for one episode per scenario of each (name, store, episodes) group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = [(n, store, e) for n, store, eps in groups for e in first_per_scenario(store, eps)]
    columns = 3
    lines = -(-len(chosen) // columns)
    fig, axes = plt.subplots(lines, columns, figsize=(4 * columns, 2.8 * lines), squeeze=False)
    for ax in axes.flat[len(chosen) :]:
        ax.axis("off")
    for ax, (name, store, e) in zip(axes.flat, chosen, strict=False):
        features, gravity, _ = encode(policy, store, [e], 1)
        ax.plot(image_roll_deg(gravity), color="black", label="recorded")
        ax.plot(image_roll_deg(probe(features)), color="navy", label="probe")
        label = store.labels[e].get("object", "?")
        ax.set_title(f"{name}: {store.scenarios[e]}, {label}", fontsize=9)
        ax.set_xlabel("step")
    axes[0, 0].set_ylabel("camera roll (deg)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(caption, fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--store", type=Path, required=True, help="the run's training store")
    parser.add_argument("others", nargs="*", help="NAME=STORE: more stores to score, whole")
    parser.add_argument("--every", type=int, default=8, help="encode every N-th frame")
    parser.add_argument("--table", type=Path, help="also write the table here (Markdown)")
    parser.add_argument("--figure", type=Path, help="draw example rolls here (PNG)")
    args = parser.parse_args()

    policy = load_policy(args.checkpoint, "cpu")
    store = DatasetStore(args.store)
    val, train = select_episodes("val", args.checkpoint, store, episode_identities(store))
    fitted = encode(policy, store, train, args.every)
    probe = RidgeProbe(*fitted[:2])
    constant = fitted[1].mean(0) / np.linalg.norm(fitted[1].mean(0))
    lines = [
        f"Linear probe on the frozen encoder of `{args.checkpoint}`, fitted on "
        f"{len(fitted[0])} frames of {len(train)} training episodes (every "
        f"{args.every}th frame); angle to the recorded gravity, degrees.",
        "",
        "| episodes | scenario | frames | probe mean | probe p90 | constant mean |",
        "|---|---|---|---|---|---|",
        *rows("training (fitted)", probe, constant, *fitted),
        *rows("held out", probe, constant, *encode(policy, store, val, args.every)),
    ]
    groups = [("held out", store, val)]
    for other in args.others:
        name, _, path = other.partition("=")
        extra = DatasetStore(path)
        groups.append((name, extra, range(extra.n_episodes)))
        lines += rows(name, probe, constant, *encode(policy, extra, groups[-1][2], 1))
    if args.figure:
        caption = f"linear probe on {policy_label(str(args.checkpoint))}; {machine_label()}"
        plot_rolls(policy, probe, groups, args.figure, caption)
    text = "\n".join(lines) + "\n"
    if args.table:
        args.table.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
