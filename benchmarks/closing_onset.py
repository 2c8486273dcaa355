"""Does the learned policy start closing where the expert does? Offline, per object.

The closed loop shows objects (the unseen mug) over which the hand never closes, with the wrist
right and the user waiting at the grasp pose. Offline the question splits in two: does the
policy start closing from what it sees, before its own hand encoder moves, or does it only
follow a closure once the encoder shows one? This script takes expert episodes the policy never
trained on (`hannes sim collect --seed` other than the run's), finds where the expert's hand
reference first rises (`ONSET_UNITS`), and draws the policy's first executed hand action
around it, per object, as recorded and with the hand encoder held at its start value.

    hannes sim collect --objects 025_mug,013_apple --scenarios all --episodes-per-object 4 \\
        --seed 999 --out /tmp/onset.zarr
    .venv/bin/python benchmarks/closing_onset.py --out docs/images/closing_onset_v15.png \\
        --checkpoint runs/reproduce-v15/run/checkpoints/best /tmp/onset.zarr [--table FILE.md]
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
import torch.nn.functional as F
from failure_modes import report_parser, save_figure, write_report

from hannes_imitation.data.store import DatasetStore
from hannes_imitation.data.windows import (
    ACTION_KEYS,
    ENCODER_KEYS,
    IMAGE_KEY,
    observation_steps,
)
from hannes_imitation.device import CONTROL_PERIOD_S
from hannes_imitation.policy.checkpoint import load_policy
from hannes_imitation.provenance import machine_label, policy_label

ONSET_UNITS = 5.0  # the expert's hand reference above this: closing has started
STEPS = np.arange(-8, 7)  # control steps around the onset


def onset_step(reference: np.ndarray) -> int | None:
    """The first step where the expert's hand reference is above ONSET_UNITS, None if never."""
    rising = np.flatnonzero(reference > ONSET_UNITS)
    return int(rising[0]) if len(rising) else None


def hand_actions(policy, images, encoders, steps: np.ndarray) -> np.ndarray:
    """The policy's first executed hand action with its newest observation at each step."""
    index = torch.from_numpy(observation_steps(steps, policy.config.obs_lags))
    generator = torch.Generator("cpu").manual_seed(0)
    chunk = policy.predict(images[index], torch.from_numpy(encoders)[index], generator)
    return chunk.executed.float().numpy()[:, 0, 0]


def zoomed(images: torch.Tensor, factor: float) -> torch.Tensor:
    """(N, 3, H, W) uint8 frames with their centre magnified `factor` times, as if the palm were
    nearer the object (or the object larger): the probe of whether the closing decision rests
    on how large the object looks."""
    if factor == 1.0:
        return images
    height, width = images.shape[-2:]
    h, w = round(height / factor), round(width / factor)
    top, left = (height - h) // 2, (width - w) // 2
    centre = images[..., top : top + h, left : left + w].float()
    size = (height, width)
    return F.interpolate(centre, size=size, mode="bilinear", antialias=True).round().byte()


def around_onsets(
    policy, stores: list[Path], zoom: float = 1.0
) -> dict[str, dict[str, list[np.ndarray]]]:
    """object -> {"expert", "policy", "encoder held"} -> one trace over STEPS per episode, the
    frames magnified `zoom` times."""
    out: dict[str, dict[str, list[np.ndarray]]] = {}
    for path in stores:
        store = DatasetStore(path)
        for episode in range(store.n_episodes):
            data = store.episode(episode, (IMAGE_KEY, *ENCODER_KEYS, *ACTION_KEYS))
            reference = data[ACTION_KEYS[0]][:, 0]
            onset = onset_step(reference)
            if onset is None:
                continue
            steps = np.clip(onset + STEPS, 0, len(reference) - 1)
            images = zoomed(torch.from_numpy(data[IMAGE_KEY]).permute(0, 3, 1, 2), zoom)
            encoders = np.concatenate([data[k] for k in ENCODER_KEYS], 1)
            held = encoders.copy()
            held[:, 0] = encoders[0, 0]
            traces = out.setdefault(str(store.labels[episode].get("object", "?")), {})
            traces.setdefault("expert", []).append(reference[steps])
            traces.setdefault("policy", []).append(hand_actions(policy, images, encoders, steps))
            traces.setdefault("encoder held", []).append(hand_actions(policy, images, held, steps))
    return out


def table(traces: dict) -> str:
    before = STEPS <= 0
    lines = [
        f"The policy's hand action (units, 0 = open) around the expert's closing onset (its "
        f"reference first above {ONSET_UNITS:g}), on held-out expert episodes: the mean over the "
        f"{int(before.sum())} steps up to the onset, and {STEPS[-1]} steps after it.",
        "",
        "| object | episodes | policy, up to the onset | policy, +0.3 s | encoder held, +0.3 s "
        "| expert, +0.3 s |",
        "|---|---|---|---|---|---|",
    ]
    for name, t in traces.items():
        p, h, e = (np.array(t[k]) for k in ("policy", "encoder held", "expert"))
        lines.append(
            f"| {name} | {len(p)} | {p[:, before].mean():.1f} | {p[:, -1].mean():.1f} "
            f"| {h[:, -1].mean():.1f} | {e[:, -1].mean():.1f} |"
        )
    return "\n".join(lines) + "\n"


def figure(traces: dict, out: Path, title: str) -> None:
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    seconds = STEPS * CONTROL_PERIOD_S
    for name, t in traces.items():
        line = ax.plot(seconds, np.mean(t["policy"], 0), lw=1.6, label=f"{name}: policy")[0]
        ax.plot(seconds, np.mean(t["encoder held"], 0), lw=1.0, ls=":", color=line.get_color())
    expert = np.concatenate([t["expert"] for t in traces.values()])
    ax.plot(seconds, expert.mean(0), color="black", ls="--", lw=1.0, label="expert reference")
    ax.axvline(0, color="grey", lw=0.6)
    ax.set_xlabel("s from the expert's closing onset")
    ax.set_ylabel("hand action (units, 0 = open)")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(title + "\n(dotted: the hand encoder held at its start value)", fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = report_parser(
        __doc__,
        "stores",
        "expert dataset stores the policy did not train on",
        "Offline: the policy's hand around the expert's closing onset",
    )
    parser.add_argument("--checkpoint", required=True, help="run/checkpoints/best")
    parser.add_argument(
        "--zoom",
        type=float,
        default=1.0,
        help="magnify the frames' centre this many times (>= 1): does the object's apparent "
        "size start the closing?",
    )
    args = parser.parse_args()
    if args.zoom < 1.0:
        parser.error(f"--zoom must be at least 1, not {args.zoom:g}")
    policy = load_policy(args.checkpoint, "cpu")
    traces = around_onsets(policy, [Path(s) for s in args.stores], args.zoom)
    label = f"{args.checkpoint}: {policy_label(args.checkpoint)}; {machine_label()}"
    if args.zoom != 1.0:
        label = f"frames magnified {args.zoom:g}x; {label}"
    figure(traces, args.out, f"{args.title}\n{textwrap.fill(label, 80)}")
    write_report(table(traces), args.table)


if __name__ == "__main__":
    main()
