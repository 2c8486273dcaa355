"""docs/images/height_swaps.png: what `--height-swap` shows the policy in training.

Each row is one of the six training objects a height swap can change (upright boxes and
cylinders), as it is and swapped across the side-grasp height (`sim.height_swap`): the scene
camera at the trial's start, and the policy's palm frame (96x128) 1 s before the expert starts
closing. The scene and the draws are the same in a row; only the object's height, and with it
the grasp the expert plans, changes.

    .venv/bin/python benchmarks/figure_height_swaps.py --out docs/images/height_swaps.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from figure_object_hues import STEPS_BEFORE_CLOSING, frames, save_grid, show_image

from hannes_imitation.sim.collect import episode_seed
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.grasp import taken_from_side
from hannes_imitation.sim.height_swap import SIDE_HEIGHTS_M, TOP_HEIGHTS_M, stretched, swappable
from hannes_imitation.sim.objects import get_object
from hannes_imitation.tasks import SEEN_OBJECTS

SCENARIO = "table"
VIEW = (320, 240)


def scene_view(object_name: str, seed: int, objects: dict) -> tuple[np.ndarray, str]:
    """The scene camera at the trial's start, and the grasp the expert plans."""
    sim = GraspSim(SCENARIO, object_name, seed, objects=objects)
    view = sim.render("external", *VIEW)
    kind = sim.plan.kind
    sim.close()
    return view, kind


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images/height_swaps.png"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    names = [n for n in SEEN_OBJECTS if swappable(get_object(n))]
    fig, axes = plt.subplots(len(names), 4, figsize=(8.4, 1.6 * len(names)))
    for row, name in enumerate(names):
        obj = get_object(name)
        heights = TOP_HEIGHTS_M if taken_from_side(obj.half_extents()) else SIDE_HEIGHTS_M
        height = float(np.mean(heights))
        seed = episode_seed(args.seed, SCENARIO, name, 0)
        for column, (what, spec) in enumerate(
            (("as it is", obj), ("swapped", stretched(obj, height)))
        ):
            view, kind = scene_view(name, seed, {name: spec})
            shown = frames(SCENARIO, name, seed, objects={name: spec})
            tall = 2 * spec.half_extents()[2]
            for k, image in enumerate((view, shown[max(len(shown) - STEPS_BEFORE_CLOSING, 0)])):
                ax = axes[row, 2 * column + k]
                show_image(ax, image)
                ax.set_title(f"{what}, {100 * tall:.0f} cm: {kind}", fontsize=7)
        axes[row, 0].set_ylabel(name, fontsize=7)
    save_grid(
        fig,
        "--height-swap: training objects stretched or squashed across the side-grasp height\n"
        "(scene camera at the start, palm frame 1 s before closing; title: height, planned grasp)",
        args.out,
    )


if __name__ == "__main__":
    main()
