"""docs/images/palm_distances.png: the policy's palm frames at 30, 10, 3 and 1 cm from the object.

One expert trial per scenario; for each distance the frame nearest to it (palm surface to the
object's nearest collision surface), labelled with the distance it was taken at.

    .venv/bin/python benchmarks/figure_palm_distances.py [--out docs/images/palm_distances.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from bench_observability import palm_object_distance

from hannes_imitation.device import CAMERA
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.expert import ScriptedExpert

SCENES = (
    ("table", "004_sugar_box", 3),
    ("shelf", "006_mustard_bottle", 1),
    ("handover", "013_apple", 2),
)
DISTANCES_CM = (30, 10, 3, 1)
ZOOM = 3


def trial_frames(scenario: str, object_name: str, seed: int):
    """Policy frames and distances of an expert trial until the hand has closed on the object."""
    sim = GraspSim(scenario, object_name, seed)
    expert = ScriptedExpert.for_trial(sim, seed)
    observation, frames, distances = sim.observe(), [], []
    while not sim.done and not sim.user.lifting:
        frames.append(observation.image)
        distances.append(palm_object_distance(sim))
        observation = sim.step(expert.act(sim))
    sim.close()
    return frames, np.array(distances)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/images/palm_distances.png")
    args = parser.parse_args()
    rows = []
    for scenario, object_name, seed in SCENES:
        frames, distances = trial_frames(scenario, object_name, seed)
        row = []
        for target in DISTANCES_CM:
            i = int(np.argmin(np.abs(distances * 100 - target)))
            panel = cv2.resize(frames[i], None, fx=ZOOM, fy=ZOOM, interpolation=cv2.INTER_NEAREST)
            text = f"{scenario} {distances[i] * 100:.1f} cm"
            cv2.putText(panel, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 2)
            cv2.putText(panel, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
            row.append(panel)
        rows.append(np.concatenate(row, axis=1))
    image = np.concatenate(rows, axis=0)
    caption = np.full((28, image.shape[1], 3), 255, np.uint8)
    text = (
        f"palm camera {CAMERA.raw_width}x{CAMERA.raw_height}, fx {CAMERA.fx}, fy {CAMERA.fy}; "
        f"shown: the {CAMERA.policy_width}x{CAMERA.policy_height} policy input at 30/10/3/1 cm"
    )
    cv2.putText(caption, text, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(np.concatenate([image, caption]), cv2.COLOR_RGB2BGR))
    print(out)


if __name__ == "__main__":
    main()
