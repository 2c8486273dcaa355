"""What the palm camera saw in filmed closed-loop trials: one row per trial, a frame every
half second, each row labelled with how the trial ended, how P/S turned and when the hand
started closing. Whether a failure lost the object from view early, or closed over it, shows
at a glance (docs/ablations.md, finding 45).

    .venv/bin/hannes eval --policy CHECKPOINT --objects 006_mustard_bottle --trials 5 \\
        --no-record --videos 15 --out runs/reproduce-v36/mustard_films
    .venv/bin/python benchmarks/figure_trial_films.py runs/reproduce-v36/mustard_films \\
        --out docs/images/mustard_bottle_v36_palm.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import av
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from figure_object_hues import save_grid, show_image

from hannes_imitation.evaluate import filmed_trials


def palm_frames(video: Path, times_s: list[float]) -> list[np.ndarray]:
    """The palm camera's half (the left one) of the film's frames nearest `times_s`, decoding
    no further than the last of them."""
    nearest = [(np.inf, None)] * len(times_s)
    with av.open(str(video)) as film:
        for frame in film.decode(film.streams.video[0]):
            t = float(frame.time)
            if t > max(times_s) + 1.0:
                break
            for k, target in enumerate(times_s):
                if abs(t - target) < nearest[k][0]:
                    nearest[k] = (abs(t - target), frame.to_ndarray(format="rgb24"))
    return [image[:, : image.shape[1] // 2] for _, image in nearest]


def label(trial: dict) -> str:
    extra = trial["extra"]
    closed = extra.get("close_started_s")
    return "\n".join(
        [
            f"{trial['scenario']} {trial['index']}: {'lifted' if trial['success'] else 'failed'}",
            f"P/S {extra.get('ps_turn', '?')}",
            f"closed at {closed:.1f} s" if closed is not None else "never closed",
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a `hannes eval` folder with videos")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--every", type=float, default=0.5, help="seconds between frames")
    parser.add_argument("--frames", type=int, default=7)
    args = parser.parse_args()
    trials = json.loads((args.folder / "results.json").read_text())["trials"]
    films = {int(p.name.split("_")[1]): p for p in args.folder.glob("video_*.mp4")}
    filmed = filmed_trials(len(trials), len(films))
    times_s = [0.2 + args.every * k for k in range(args.frames)]
    fig, axes = plt.subplots(
        len(films), args.frames, figsize=(1.6 * args.frames, 1.25 * len(films)), squeeze=False
    )
    for row, n in zip(axes, sorted(films), strict=True):
        for ax, image in zip(row, palm_frames(films[n], times_s), strict=True):
            show_image(ax, image)
        trial = trials[filmed[n]]
        row[0].set_ylabel(label(trial), fontsize=7, rotation=0, ha="right", va="center")
    for ax, t in zip(axes[0], times_s, strict=True):
        ax.set_title(f"{t:.1f} s", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    save_grid(fig, f"palm camera, {args.folder.name}", args.out)


if __name__ == "__main__":
    main()
