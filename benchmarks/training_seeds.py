"""How far one recipe's closed-loop rates move with the training seed alone: each run's rate on
the same scenes with its 95 % Wilson interval, the target and the visual servo beside them.

A run is `NAME=SPEC`. SPEC is comma-separated evaluation folders (a results.json inside,
pooled; `sim_invalid` trials count as failures), or, for a run whose folders are gone, the
counts its finding recorded as `K/N` (all scenarios) and `K/N:K/N` (then the handover's).
The panels: every trial, and the handover's alone; with several runs a last row pools them (the
recipe's rate over its training seeds; `--pool` names the runs to pool, and is given once per
recipe to compare recipes).

    .venv/bin/python benchmarks/training_seeds.py --out docs/images/training_seeds.png \\
        --table benchmarks/results/training_seeds.md --target 0.8 --servo 244/300:80/100 \\
        v39=232/300:78/100 v40=runs/reproduce-v40/policy_unseen,...
"""

from __future__ import annotations

import re
from pathlib import Path

from failure_modes import named, report_parser, save_figure, write_report
from matplotlib import pyplot as plt
from turn_by_start import trials as pooled_trials

from hannes_imitation.evaluate import wilson_interval

PANELS = ("all scenarios", "handover")
RECORDED_COUNTS = re.compile(r"\d+/\d+(:\d+/\d+)?")  # K/N or K/N:K/N


def counts(spec: str) -> tuple[tuple[int, int], tuple[int, int] | None]:
    """(lifted, trials) over every trial and over the handover's (None where not recorded)."""
    if RECORDED_COUNTS.fullmatch(spec):
        parts = [tuple(int(x) for x in part.split("/")) for part in spec.split(":")]
        return parts[0], parts[1] if len(parts) > 1 else None
    trials = pooled_trials(spec)
    lifted = [bool(t["success"]) and not t.get("sim_invalid") for t in trials]
    handover = [ok for ok, t in zip(lifted, trials, strict=True) if t["scenario"] == "handover"]
    return (sum(lifted), len(lifted)), (sum(handover), len(handover))


def pool(parts: list) -> tuple[int, int] | None:
    """The counts summed, None if any run lacks them."""
    if any(p is None for p in parts):
        return None
    return sum(k for k, _ in parts), sum(n for _, n in parts)


def table(runs: dict, servo) -> str:
    lines = ["| run | all scenarios | handover |", "|---|---|---|"]
    for name, pair in [*runs.items(), *([("visual servo", servo)] if servo else [])]:
        cells = []
        for k_n in pair:
            if k_n is None:
                cells.append("–")
                continue
            (k, n), (low, high) = k_n, wilson_interval(*k_n)
            cells.append(f"{100 * k / n:.1f} % ({k}/{n}, [{100 * low:.0f}-{100 * high:.0f}])")
        lines.append(f"| {name} | {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"


def figure(runs: dict, servo, target: float | None, out: Path, title: str) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9, 0.45 * len(runs) + 1.8), sharey=True)
    names = list(runs)
    for panel, ax in enumerate(axes):
        for y, name in enumerate(names):
            k_n = runs[name][panel]
            if k_n is None:
                continue
            low, high = wilson_interval(*k_n)
            rate = k_n[0] / k_n[1]
            ax.errorbar(rate, y, xerr=[[rate - low], [high - rate]], fmt="o", color="tab:blue")
            ax.annotate(
                f"{k_n[0]}/{k_n[1]}",
                (rate, y),
                textcoords="offset points",
                xytext=(0, 7),
                ha="center",
                fontsize=7,
            )
        if servo and servo[panel]:
            rate = servo[panel][0] / servo[panel][1]
            ax.axvline(rate, color="tab:orange", ls="--", label=f"visual servo {100 * rate:.0f} %")
        if target is not None and panel == 0:
            ax.axvline(target, color="black", lw=0.8, label=f"target {100 * target:.0f} %")
        ax.set_title(PANELS[panel], fontsize=9)
        ax.set_xlim(0.5, 1.0)
        ax.set_xlabel("lifted (95 % Wilson interval)")
        ax.legend(fontsize=7, loc="lower left")
    axes[0].set_yticks(range(len(names)), names, fontsize=8)
    axes[0].set_ylim(len(names) - 0.5, -0.8)  # top down, room for the counts
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = report_parser(
        __doc__,
        "runs",
        "NAME=FOLDERS or NAME=K/N[:K/N]",
        "unseen objects: one recipe, several training seeds",
    )
    parser.add_argument("--target", type=float, help="the target rate over every trial (0-1)")
    parser.add_argument(
        "--pool",
        action="append",
        help="comma-separated NAMEs to pool into one row, once per recipe (default: every run)",
    )
    parser.add_argument("--servo", help="the visual servo on the same scenes: FOLDERS or K/N:K/N")
    args = parser.parse_args()
    runs = {name: counts(spec) for name, spec in named(args.runs).items()}
    named_runs = list(runs)  # before the pooled rows join `runs`
    recipes = [names.split(",") for names in args.pool] if args.pool else [named_runs]
    for pooled in [names for names in recipes if len(names) > 1]:  # a recipe: its runs' trials
        label = "pooled" if pooled == named_runs else f"pooled ({', '.join(pooled)})"
        runs[label] = tuple(pool([runs[name][panel] for name in pooled]) for panel in (0, 1))
    servo = counts(args.servo) if args.servo else None
    figure(runs, servo, args.target, args.out, args.title)
    write_report(table(runs, servo), args.table)


if __name__ == "__main__":
    main()
