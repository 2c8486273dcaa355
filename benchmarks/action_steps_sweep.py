"""How many actions of a chunk to execute: lifted rate and failure kinds per executed horizon Ta,
from `hannes eval --action-steps TA` results of one checkpoint.

The paper predicts 8 actions and executes 4 before it looks again. Fewer re-samples the plan
more often (more reactive, less consistent); more commits longer to one sample. Each Ta may
pool several evaluation folders (other evaluation seeds); the trials are sorted as
`failure_modes.py` sorts them, so the figure shows which failure a horizon moves.

    R=runs/reproduce-v28
    .venv/bin/python benchmarks/action_steps_sweep.py --out docs/images/action_steps_v28.png \\
        1=$R/policy_unseen_ta1_seed1000,$R/policy_unseen_ta1_seed2000 \\
        4=$R/policy_unseen,$R/policy_unseen_seed2000 [--table FILE.md]
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from failure_modes import KINDS, outcome, report_parser, save_figure, write_report

from hannes_imitation.evaluate import wilson_interval


def load(specs: list[str]) -> list[tuple[int, list[dict]]]:
    """(Ta, the pooled trials of its folders), by increasing Ta."""
    rows = []
    for spec in specs:
        steps, _, folders = spec.partition("=")
        trials = []
        for folder in folders.split(","):
            trials += json.loads((Path(folder) / "results.json").read_text())["trials"]
        rows.append((int(steps), trials))
    return sorted(rows)


def tally(rows) -> list[tuple[int, int, Counter]]:
    """(Ta, trials, how many ended each way) per horizon, each trial sorted once."""
    return [(steps, len(trials), Counter(outcome(t) for t in trials)) for steps, trials in rows]


def table(tallies) -> str:
    lines = [
        "| executed actions per chunk (Ta) | trials | lifted | " + " | ".join(KINDS[1:]) + " |",
        "|---" * (len(KINDS) + 2) + "|",
    ]
    for steps, n, counts in tallies:
        low, high = wilson_interval(counts["lifted"], n)
        lifted = f"{100 * counts['lifted'] / n:.0f} % [{100 * low:.0f}-{100 * high:.0f}]"
        cells = " | ".join(str(counts.get(k, 0)) for k in KINDS[1:])
        lines.append(f"| {steps} | {n} | {lifted} ({counts['lifted']}) | {cells} |")
    return "\n".join(lines) + "\n"


def figure(tallies, out: Path, title: str) -> None:
    fig, (rate, kinds) = plt.subplots(1, 2, figsize=(11, 3.8))
    steps = [s for s, _, _ in tallies]
    for s, n, counts in tallies:
        share = counts["lifted"] / n
        low, high = wilson_interval(counts["lifted"], n)
        rate.errorbar(
            s, share, [[share - low], [high - share]], fmt="o", color="tab:blue", capsize=3
        )
    rate.set(
        xlabel="executed actions per chunk (Ta)",
        ylabel="lifted (95 % Wilson)",
        xticks=steps,
        ylim=(0, 1),
    )
    rate.grid(alpha=0.3)
    for kind in KINDS[1:]:
        shares = [counts[kind] / n for _, n, counts in tallies]
        if any(shares):
            kinds.plot(steps, shares, marker="o", label=kind)
    kinds.set(xlabel="executed actions per chunk (Ta)", ylabel="share of trials", xticks=steps)
    kinds.legend(fontsize=7)
    kinds.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = report_parser(
        __doc__,
        "horizons",
        "TA=EVAL_FOLDER[,EVAL_FOLDER...] (results.json inside, pooled)",
        "Diffusion Policy: executed actions per chunk",
    )
    args = parser.parse_args()
    tallies = tally(load(args.horizons))
    figure(tallies, args.out, args.title)
    write_report(table(tallies), args.table)


if __name__ == "__main__":
    main()
