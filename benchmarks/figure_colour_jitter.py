"""docs/images/colour_jitter.png: what the policy sees in training with colour jitter.

Left column: a palm frame of a demonstration 1 s before the expert starts closing; the other
columns: the same frame under independent draws of the `full-store-colour` ablation's jitter
(`policy/augment.py`). The jitter leaves shape and distance alone and makes colour an unreliable
cue for which object it is.

    .venv/bin/python benchmarks/figure_colour_jitter.py --store runs/reproduce-v2/dataset.zarr
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from failure_modes import save_figure

from hannes_imitation.data.store import DatasetStore
from hannes_imitation.device import CONTROL_PERIOD_S
from hannes_imitation.policy.augment import ColourJitter

OBJECTS = ("004_sugar_box", "013_apple", "017_orange", "019_pitcher_base", "035_power_drill")
DRAWS = 5
STEPS_BEFORE_CLOSING = round(1.0 / CONTROL_PERIOD_S)  # 1 s
CLOSING_UNITS = 5.0  # the expert's hand command past this: closing has started


def frame_before_closing(store: DatasetStore, episode: int) -> np.ndarray:
    start, stop = store.episode_bounds(episode)
    hand = store.read("ref_move_hand", start, stop)
    closing = int(np.argmax(hand > CLOSING_UNITS)) if (hand > CLOSING_UNITS).any() else len(hand)
    step = start + max(closing - STEPS_BEFORE_CLOSING, 0)
    return store.read("image_in_hand", step, step + 1)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("docs/images/colour_jitter.png"))
    args = parser.parse_args()
    store = DatasetStore(args.store)
    names = [label.get("object") for label in store.labels]
    jitter = ColourJitter(0.4, 0.5).train()
    torch.manual_seed(0)
    fig, axes = plt.subplots(len(OBJECTS), DRAWS + 1, figsize=(2 * (DRAWS + 1), 1.6 * len(OBJECTS)))
    for row, name in enumerate(OBJECTS):
        image = frame_before_closing(store, names.index(name))
        x = torch.from_numpy(image).permute(2, 0, 1).float().div(255)
        draws = jitter(x.expand(DRAWS, 1, *x.shape))[:, 0]
        shown = [x, *draws]
        for column, frame in enumerate(shown):
            ax = axes[row, column]
            ax.imshow(frame.permute(1, 2, 0).numpy())
            ax.set_xticks([])
            ax.set_yticks([])
        axes[row, 0].set_ylabel(name, fontsize=8)
    axes[0, 0].set_title("recorded", fontsize=9)
    for column in range(1, DRAWS + 1):
        axes[0, column].set_title(f"jitter draw {column}", fontsize=9)
    fig.suptitle("colour jitter 0.4, hue 0.5 turn: palm frames 1 s before the expert closes")
    save_figure(fig, args.out)
    print(args.out)


if __name__ == "__main__":
    main()
