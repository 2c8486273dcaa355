"""Which way the learned policy's P/S went, by how far from its plan the wrist started, from
`hannes eval` results.

Every trial starts with P/S 30-80° off its plan (`sim/env._initial_wrist`): a side grasp
(planned near 0°) starts pronated by that much, a top grasp (planned near 90°) short of it. Only
above 60° is the start angle itself a side grasp's alone, so a policy that reads the grasp kind
from the view should turn right at any start, and one that reads it wrongly shows where. Each
bar is a 10° bin of start offsets, split by where P/S was when the hand started closing
(`evaluate.ps_turn`), with the share lifted above it.

    .venv/bin/python benchmarks/turn_by_start.py --out docs/images/turn_by_start_v37.png \\
        seen=runs/reproduce-v37/policy_seen \\
        unseen=runs/reproduce-v37/policy_unseen,runs/reproduce-v37/policy_unseen_seed2000 \\
        [--table FILE.md]
"""

from __future__ import annotations

import json
from itertools import pairwise
from pathlib import Path

import numpy as np
from failure_modes import named, report_parser, save_figure, write_report
from matplotlib import pyplot as plt
from wrist_choice import preset

BINS = np.arange(30, 81, 10)  # degrees off the plan at the start (outside 30-80: the nearest bin)
TURNS = ("on plan", "wrong way", "not turned", "short", "past")
COLOURS = ("tab:green", "tab:red", "tab:grey", "tab:orange", "tab:purple")


def trials(folders: str) -> list[dict]:
    """The trials of comma-separated evaluation folders, pooled."""
    pooled = []
    for folder in folders.split(","):
        pooled += json.loads((Path(folder) / "results.json").read_text())["trials"]
    return pooled


def start_offset(trial: dict) -> float:
    extra = trial["extra"]
    return abs(extra["ps_start_deg"] - extra["ps_plan_deg"])


def binned(chosen: list[dict]) -> list[dict]:
    """Per start bin: how many trials, lifted, and each way P/S ended."""
    which = [min(max(int((start_offset(t) - BINS[0]) // 10), 0), len(BINS) - 2) for t in chosen]
    rows = []
    for i, (low, high) in enumerate(pairwise(BINS)):
        inside = [t for t, w in zip(chosen, which, strict=True) if w == i]
        rows.append(
            {
                "bin": f"{low}-{high}°",
                "trials": len(inside),
                "lifted": sum(bool(t["success"]) for t in inside),
                **{turn: sum(t["extra"]["ps_turn"] == turn for t in inside) for turn in TURNS},
            }
        )
    return rows


def table(groups: dict[str, list[dict]]) -> str:
    lines = [
        "Where P/S was when the hand started closing, by how far from its plan the wrist "
        "started (*side*: planned near 0°, *top*: near 90°). Invalid trials count as failures.",
        "",
        "| group | preset | start off plan | trials | lifted | " + " | ".join(TURNS) + " |",
        "|---|---|---|---|---|" + "---|" * len(TURNS),
    ]
    for name, chosen in groups.items():
        for kind in ("side", "top"):
            for row in binned([t for t in chosen if preset(t) == kind]):
                if row["trials"]:
                    cells = [str(row[turn]) for turn in TURNS]
                    lines.append(
                        f"| {name} | {kind} | {row['bin']} | {row['trials']} | {row['lifted']} | "
                        + " | ".join(cells)
                        + " |"
                    )
    return "\n".join(lines) + "\n"


def figure(groups: dict[str, list[dict]], out: Path, title: str) -> None:
    fig, axes = plt.subplots(
        len(groups), 2, figsize=(9, 2.6 * len(groups)), sharey=True, squeeze=False
    )
    for row_axes, (name, chosen) in zip(axes, groups.items(), strict=True):
        for ax, kind in zip(row_axes, ("side", "top"), strict=True):
            rows = binned([t for t in chosen if preset(t) == kind])
            x = np.arange(len(rows))
            bottom = np.zeros(len(rows))
            for turn, colour in zip(TURNS, COLOURS, strict=True):
                counts = np.array([r[turn] for r in rows], float)
                ax.bar(x, counts, 0.7, bottom=bottom, color=colour, label=turn)
                bottom += counts
            for i, r in enumerate(rows):
                if r["trials"]:
                    ax.annotate(
                        f"{r['lifted']}/{r['trials']} lifted",
                        (i, r["trials"]),
                        ha="center",
                        va="bottom",
                        fontsize=6,
                    )
            ax.set_xticks(x, [r["bin"] for r in rows], fontsize=7)
            ax.set_title(f"{name}, {kind} grasps", fontsize=8)
        row_axes[0].set_ylabel("trials")
    axes[0][0].set_ylim(0, 1.35 * axes[0][0].get_ylim()[1])  # shared: room for the labels
    axes[0][0].set_xlabel("P/S off its plan at the start")
    axes[0][0].legend(fontsize=6, title="P/S when closing", title_fontsize=6, ncol=3)
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = report_parser(
        __doc__,
        "groups",
        "NAME=EVAL_FOLDER[,EVAL_FOLDER...] (a results.json in each, pooled)",
        "Diffusion Policy: where P/S went, by its start off the plan",
    )
    args = parser.parse_args()
    groups = {name: trials(folders) for name, folders in named(args.groups).items()}
    figure(groups, args.out, args.title)
    write_report(table(groups), args.table)


if __name__ == "__main__":
    main()
