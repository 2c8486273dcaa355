"""Palm-camera frames around the expert's closing onset, one row per object: what a policy has
to start closing on, side by side.

`closing_onset.py` measures that the policy does not start closing over the unseen mug; this
shows why that may be: the frames at the mug's onset against those of the seen objects that look
like it. Each row is the first episode of the object in `--scenario` found in the stores, its
newest frame at the offsets of `OFFSETS_S` from the onset (the expert's hand reference first
above `closing_onset.ONSET_UNITS`).

    .venv/bin/python benchmarks/onset_frames.py --out docs/images/onset_frames.png \\
        --objects 065-g_cups,024_bowl,025_mug runs/reproduce-v13/dataset.zarr /tmp/onset.zarr
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from closing_onset import ONSET_UNITS, onset_step
from failure_modes import save_figure

from hannes_imitation.data.store import DatasetStore
from hannes_imitation.data.windows import ACTION_KEYS, IMAGE_KEY
from hannes_imitation.device import CONTROL_RATE_HZ

OFFSETS_S = (-0.6, -0.4, -0.2, 0.0, 0.3)


def onset_frames(stores: list[Path], objects: list[str], scenario: str) -> dict[str, list]:
    """object -> its frames at OFFSETS_S from the onset (first episode in `scenario` found)."""
    rows: dict[str, list] = {}
    for path in stores:
        store = DatasetStore(path)
        for episode in range(store.n_episodes):
            name = str(store.labels[episode].get("object", "?"))
            if name not in objects or name in rows or store.scenarios[episode] != scenario:
                continue
            data = store.episode(episode, (IMAGE_KEY, ACTION_KEYS[0]))
            onset = onset_step(data[ACTION_KEYS[0]][:, 0])
            if onset is None:
                continue
            last = len(data[IMAGE_KEY]) - 1
            steps = [min(max(onset + round(s * CONTROL_RATE_HZ), 0), last) for s in OFFSETS_S]
            rows[name] = [data[IMAGE_KEY][step] for step in steps]
    return {name: rows[name] for name in objects if name in rows}


def figure(rows: dict[str, list], out: Path, title: str) -> None:
    fig, axes = plt.subplots(len(rows), len(OFFSETS_S), figsize=(10, 1.9 * len(rows) + 0.4))
    for axes_row, (name, frames) in zip(np.atleast_2d(axes), rows.items(), strict=True):
        for ax, frame, offset in zip(axes_row, frames, OFFSETS_S, strict=True):
            ax.imshow(frame)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name}: onset {offset:+.1f} s", fontsize=7)
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stores", nargs="+", help="expert dataset stores")
    parser.add_argument("--objects", required=True, help="comma-separated object names")
    parser.add_argument("--scenario", default="table")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    objects = args.objects.split(",")
    rows = onset_frames([Path(s) for s in args.stores], objects, args.scenario)
    if missing := [name for name in objects if name not in rows]:
        parser.error(f"no {args.scenario} episode with a closing onset for: {', '.join(missing)}")
    title = (
        f"Palm camera around the expert's closing onset ({args.scenario}; reference above "
        f"{ONSET_UNITS:g} units)"
    )
    figure(rows, args.out, title)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
