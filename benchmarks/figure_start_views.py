"""docs/images/start_views.png: what the palm camera sees at the start of a trial.

The wrist starts 30-80 degrees off the grasp pose and the user aims the palm camera at the object
(`sim/user.py: start_in_view`): top row, the first palm frame of six trials; bottom row, the same
moment from the scene camera, with the P/S offset from the plan in the title.

    .venv/bin/python benchmarks/figure_start_views.py [--out docs/images/start_views.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hannes_imitation.sim.collect import episode_seed
from hannes_imitation.sim.env import GraspSim

SCENES = (
    ("table", "004_sugar_box"),
    ("table", "013_apple"),
    ("shelf", "035_power_drill"),
    ("shelf", "006_mustard_bottle"),
    ("handover", "024_bowl"),
    ("handover", "021_bleach_cleanser"),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images/start_views.png"))
    args = parser.parse_args()
    fig, axes = plt.subplots(2, len(SCENES), figsize=(3 * len(SCENES), 5))
    for column, (scenario, name) in enumerate(SCENES):
        sim = GraspSim(scenario, name, episode_seed(2000, scenario, name, 1))
        palm = sim.reset().image
        offset = np.degrees(sim.initial_wrist[0] - sim.plan.ps_rad)
        axes[0, column].imshow(palm)
        axes[0, column].set_title(f"{scenario}, {name}\nP/S {offset:+.0f}° off plan", fontsize=8)
        axes[1, column].imshow(sim.render("external", 320, 240))
        sim.close()
    for ax in axes.flat:
        ax.axis("off")
    fig.suptitle("First palm frame (top, 128x96 policy frame) and the scene (bottom)", fontsize=10)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
