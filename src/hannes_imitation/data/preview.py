"""`hannes dataset preview`: a picture of what a store holds, to look at before training on it.

One row per shown episode: palm frames from start to end (what the policy sees) and the
recorded actions and encoders over time, so a camera that sees nothing or a hand that never
closes is obvious at a glance.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..device import CONTROL_PERIOD_S, DOFS, ENCODED_DOFS
from .schema import IMAGE_KEY
from .store import DatasetStore

FRAMES_PER_ROW = 4
DOF_COLOURS = {"hand": "tab:red", "wrist_FE": "tab:green", "wrist_PS": "navy"}


def pick_episodes(store: DatasetStore, count: int) -> list[int]:
    """The first episode of each scenario, then further ones in order, up to `count`."""
    firsts = list(dict.fromkeys(store.scenarios).keys())
    chosen = [store.scenarios.index(s) for s in firsts]
    chosen += [i for i in range(store.n_episodes) if i not in chosen]
    return sorted(chosen[:count])


def plot_preview(store: DatasetStore, out: str | Path, episodes: list[int]) -> Path:
    out = Path(out)
    fig, axes = plt.subplots(
        len(episodes),
        FRAMES_PER_ROW + 1,
        figsize=(3.0 * (FRAMES_PER_ROW + 2), 2.4 * len(episodes)),
        gridspec_kw={"width_ratios": [1] * FRAMES_PER_ROW + [2.2]},
        squeeze=False,
    )
    for row, episode in zip(axes, episodes, strict=True):
        data = store.episode(episode)
        n = len(data[IMAGE_KEY])
        label = store.labels[episode]
        for ax, step in zip(row, np.linspace(0, n - 1, FRAMES_PER_ROW).astype(int), strict=False):
            ax.imshow(data[IMAGE_KEY][step])
            ax.set_title(f"step {step}", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
        row[0].set_ylabel(
            f"ep {episode}\n{store.scenarios[episode]}\n{label.get('object', '')}", fontsize=8
        )
        ax = row[-1]
        t = np.arange(n) * CONTROL_PERIOD_S
        for d in DOFS:
            ax.plot(t, data[d.action_key][:, 0], color=DOF_COLOURS[d.name], label=f"{d.label} ref")
        twin = ax.twinx()
        for d in ENCODED_DOFS:
            twin.plot(
                t,
                data[d.encoder_key][:, 0],
                color=DOF_COLOURS[d.name],
                ls=":",
                label=f"{d.label} encoder",
            )
        ax.set_xlabel("time [s] (at the control rate)", fontsize=8)
        ax.set_ylabel("command [units]", fontsize=8)
        twin.set_ylabel("encoder (as stored)", fontsize=8)
        ax.tick_params(labelsize=7)
        twin.tick_params(labelsize=7)
    handles = axes[0, -1].get_legend_handles_labels()
    twin_handles = twin.get_legend_handles_labels()
    fig.suptitle(f"{store.path.name}: {store.n_episodes} episodes, {store.n_steps} steps")
    fig.legend(
        handles[0] + twin_handles[0],
        handles[1] + twin_handles[1],
        loc="upper center",
        bbox_to_anchor=(0.5, 0.95),
        ncol=5,
        fontsize=8,
        frameon=False,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.91))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
