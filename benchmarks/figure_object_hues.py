"""docs/images/object_hues.png: what `--object-hue-jitter` shows the policy in training.

Each row is one expert demonstration's palm frame (96x128, as the policy sees it) 1 s before the
expert starts closing; the columns are the same demonstration collected with the object's
colours turned by the given share of the hue circle (`GraspSim(object_hue=...)`). The scene,
the wrist and every random draw are the same in a row: only the object's colour changes, so
the background cues stay and the object's colour no longer tells a side grasp from a top one.

    .venv/bin/python benchmarks/figure_object_hues.py --out docs/images/object_hues.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from failure_modes import save_figure

from hannes_imitation.device import CONTROL_PERIOD_S
from hannes_imitation.sim.collect import episode_seed
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.expert import ScriptedExpert

# side grasps of the paper's seen objects, two top grasps, and the unseen bottle they fail on
OBJECTS = (
    ("004_sugar_box", "table"),
    ("019_pitcher_base", "shelf"),
    ("021_bleach_cleanser", "table"),
    ("035_power_drill", "table"),
    ("016_pear", "shelf"),
    ("006_mustard_bottle", "table"),
)
TURNS = (0.0, -1 / 3, -1 / 6, 1 / 6, 1 / 3, 1 / 2)
STEPS_BEFORE_CLOSING = round(1.0 / CONTROL_PERIOD_S)  # 1 s
CLOSING_UNITS = 5.0  # the expert's hand command past this: closing has started


def frames(
    scenario: str, object_name: str, seed: int, hue: float = 0.0, objects: dict | None = None
) -> list:
    """The policy's palm frames of an expert trial up to the expert's closing onset
    (`objects`: the object's spec by name, e.g. height-swapped)."""
    sim = GraspSim(scenario, object_name, seed, object_hue=hue, objects=objects)
    expert = ScriptedExpert.for_trial(sim, seed)
    observation, shown = sim.observe(), []
    while not sim.done:
        shown.append(observation.image)
        command = expert.act(sim)
        if command[0] > CLOSING_UNITS:
            break
        observation = sim.step(command)
    sim.close()
    return shown


def show_image(ax, image) -> None:
    """One frame in a grid of frames: no axes."""
    ax.imshow(image)
    ax.set_xticks([])
    ax.set_yticks([])


def save_grid(fig, title: str, out: Path) -> None:
    """The grid of frames with its title, written to `out`."""
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)
    print(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images/object_hues.png"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    fig, axes = plt.subplots(
        len(OBJECTS), len(TURNS), figsize=(1.9 * len(TURNS), 1.55 * len(OBJECTS))
    )
    for row, (name, scenario) in enumerate(OBJECTS):
        seed = episode_seed(args.seed, scenario, name, 0)
        for column, hue in enumerate(TURNS):
            shown = frames(scenario, name, seed, hue)
            ax = axes[row, column]
            show_image(ax, shown[max(len(shown) - STEPS_BEFORE_CLOSING, 0)])
            if row == 0:
                ax.set_title(f"hue {hue:+.2f} turn" if hue else "own colours", fontsize=8)
            if column == 0:
                ax.set_ylabel(f"{name}\n({scenario})", fontsize=7)
    save_grid(
        fig,
        "--object-hue-jitter: the same demonstration with the object's colours turned "
        "(palm frames 1 s before closing)",
        args.out,
    )


if __name__ == "__main__":
    main()
