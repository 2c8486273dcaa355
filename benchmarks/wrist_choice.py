"""Which way the learned policy's wrist goes, by the grasp's preset, from `hannes eval` results.

Every trial starts with P/S 30-80° off its plan, and in the simulation's start poses that puts
it between the two presets: a side grasp (P/S planned near 0°) starts pronated, a top grasp
(planned near 90°) starts short of 90°. So the policy must choose, from the palm camera alone,
which way to turn; this script counts how often the wrist ended on plan ("wrist right when
closing", `evaluate.ps_turn`) per preset, and draws it per run and object group.

    .venv/bin/python benchmarks/wrist_choice.py --out docs/images/wrist_choice.png \\
        v10=runs/reproduce-v10 v13=runs/reproduce-v13 [--table FILE.md]

Each RUN folder holds `policy_seen`, `policy_unseen` and, where evaluated, `policy_user`.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from failure_modes import named, report_parser, save_figure, write_report

GROUPS = ("seen", "unseen", "user")
TOP_PLAN_DEG = 45.0  # a plan nearer 90° than 0°: the palm-down preset of a top grasp


def preset(trial: dict) -> str:
    return "top" if abs(trial["extra"]["ps_plan_deg"]) >= TOP_PLAN_DEG else "side"


def counts(run: Path) -> dict[tuple[str, str], tuple[int, int, int]]:
    """(group, preset) -> (wrist right, lifted, trials)."""
    out = {}
    for group in GROUPS:
        path = run / f"policy_{group}" / "results.json"
        if not path.exists():
            continue
        trials = json.loads(path.read_text())["trials"]
        for kind in ("side", "top"):
            chosen = [t for t in trials if preset(t) == kind]
            right = sum(bool(t["extra"]["wrist_right"]) for t in chosen)
            lifted = sum(bool(t["success"]) for t in chosen)
            out[(group, kind)] = (right, lifted, len(chosen))
    return out


def table(runs: dict[str, dict]) -> str:
    lines = [
        "Wrist right when closing (and lifted), per preset: *side* = P/S planned near 0° (side "
        "and handle grasps), *top* = planned near 90° (palm down). Invalid trials count as "
        "failures.",
        "",
        "| run | group | side: wrist right | side: lifted | top: wrist right | top: lifted |",
        "|---|---|---|---|---|---|",
    ]
    for name, c in runs.items():
        for group in GROUPS:
            cells = []
            for kind in ("side", "top"):
                if (group, kind) not in c:
                    cells += ["-", "-"]
                    continue
                right, lifted, n = c[(group, kind)]
                cells += [f"{right}/{n} ({_pct(right, n)})", f"{lifted}/{n} ({_pct(lifted, n)})"]
            if any(cell != "-" for cell in cells):
                lines.append(f"| {name} | {group} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pct(k: int, n: int) -> str:
    return f"{100 * k / n:.0f} %" if n else "-"


def figure(runs: dict[str, dict], out: Path, title: str) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    width = 0.8 / max(len(runs), 1)
    for ax, kind in zip(axes, ("side", "top"), strict=True):
        for i, (name, c) in enumerate(runs.items()):
            rates, labels = [], []
            for group in GROUPS:
                right, _, n = c.get((group, kind), (0, 0, 0))
                rates.append(100 * right / n if n else np.nan)
                labels.append(f"{n}")
            x = np.arange(len(GROUPS)) + (i - (len(runs) - 1) / 2) * width
            bars = ax.bar(x, rates, width, label=name)
            for bar, label in zip(bars, labels, strict=True):
                ax.annotate(label, (bar.get_x() + bar.get_width() / 2, 2), ha="center", fontsize=6)
        ax.axhline(90, color="black", lw=0.8, ls="--")
        ax.set_xticks(range(len(GROUPS)), GROUPS)
        ax.set_title(
            "side grasps (P/S planned near 0°)" if kind == "side" else "top grasps (near 90°)",
            fontsize=9,
        )
        ax.set_ylim(0, 128)  # room above the bars for the legend
        ax.set_yticks(range(0, 101, 20))
    axes[0].set_ylabel("wrist right when closing, % of trials")
    axes[0].legend(fontsize=7, loc="upper center", ncol=4)
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = report_parser(
        __doc__,
        "runs",
        "NAME=RUN_FOLDER (policy_seen etc. inside)",
        "Diffusion Policy: wrist right when closing, per preset (dashed: 90 %)",
    )
    args = parser.parse_args()
    runs = {name: counts(Path(folder)) for name, folder in named(args.runs).items()}
    figure(runs, args.out, args.title + "\n(numbers: trials per bar)")
    write_report(table(runs), args.table)


if __name__ == "__main__":
    main()
