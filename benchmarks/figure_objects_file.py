"""A picture of every object of an objects file, as the simulation shows it: the first palm
frame of a table trial (what the policy sees: the user aims the camera at the object).

    MUJOCO_GL=egl .venv/bin/python benchmarks/figure_objects_file.py \\
        docs/examples/ycb_extra_objects.json --out docs/images/ycb_extra_objects.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from failure_modes import save_figure

from hannes_imitation.sim.collect import episode_seed
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.objects import load_objects_file

COLUMNS = 6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("objects_file", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    objects = load_objects_file(args.objects_file)
    rows = -(-len(objects) // COLUMNS)
    fig, axes = plt.subplots(rows, COLUMNS, figsize=(2.4 * COLUMNS, 2.3 * rows), squeeze=False)
    for ax, name in zip(axes.flat, objects, strict=False):
        sim = GraspSim("table", name, episode_seed(2000, "table", name, 0), objects=objects)
        ax.imshow(sim.reset().image)
        sim.close()
        height = 2 * objects[name].half_extents()[2] * 100
        ax.set_title(f"{name}\n{height:.0f} cm tall, {objects[name].mass * 1000:.0f} g", fontsize=8)
    for ax in axes.flat:
        ax.axis("off")
    fig.suptitle(f"The objects of {args.objects_file} in the simulation", fontsize=10)
    save_figure(fig, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
