"""Whether the wrist was right when the hand closed, by when its final closure started against
the user's arrival, from `hannes eval` results.

"Wrist right when closing" is judged at the onset of the closure the hand ends the trial in
(`evaluate.ClosingOnsets`): a closure that starts while the user's forearm is still on its way
is judged with the palm short of its approach, however well P/S turns. This splits one
scenario's trials by that onset, so a run's wrist misses can be told apart into early
closings and turns that were wrong at the right time. Where the results have it (evaluations
since session 45), the wrist at the fingers' first grip of the object is counted beside it.

    .venv/bin/python benchmarks/wrist_by_onset.py --out docs/images/wrist_by_onset_v49.png \\
        v46=runs/reproduce-v46/policy_seen,runs/reproduce-v46/policy_seen_seed2000 \\
        expert=runs/reproduce-v46/expert_seen [--scenario handover] [--table FILE.md]
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from failure_modes import named, report_parser, save_figure, write_report
from matplotlib import pyplot as plt
from turn_by_start import trials

EDGES_S = (-np.inf, -1.0, -0.5, 0.0, 0.5, np.inf)  # final closure onset minus arrival


def onset_s(trial: dict) -> float | None:
    """When the final closure started against the user's arrival; None if it never did."""
    extra = trial["extra"]
    if extra["final_close_s"] is None or extra["arrival_s"] is None:
        return None
    return extra["final_close_s"] - extra["arrival_s"]


def right_at_grip(chosen: list[dict]) -> str:
    """How many gripped the object with the wrist right, of those that gripped it; "–" where
    the results predate the grip's record."""
    if not chosen or "wrist_right_at_grip" not in chosen[0]["extra"]:
        return "–"
    gripped = [t["extra"]["wrist_right_at_grip"] for t in chosen]
    gripped = [right for right in gripped if right is not None]
    return f"{sum(gripped)}/{len(gripped)}"


def _bin_names() -> list[str]:
    names = []
    for low, high in pairwise(EDGES_S):
        if np.isinf(low):
            names.append(f"< {high:+.1f} s")
        elif np.isinf(high):
            names.append(f"≥ {low:+.1f} s")
        else:
            names.append(f"{low:+.1f} to {high:+.1f} s")
    return [*names, "never"]


BIN_NAMES = _bin_names()  # one per pair of edges (low <= onset < high), then "never"


def onset_bin(trial: dict) -> str:
    onset = onset_s(trial)
    if onset is None:
        return "never"
    return BIN_NAMES[int(np.searchsorted(EDGES_S, onset, side="right")) - 1]


def binned(chosen: list[dict]) -> list[dict]:
    """Per onset bin: how many trials, lifted, and with the wrist right or wrong."""
    by_bin = {name: [] for name in BIN_NAMES}
    for trial in chosen:
        by_bin[onset_bin(trial)].append(trial)
    rows = []
    for name, inside in by_bin.items():
        right = sum(bool(t["extra"]["wrist_right"]) for t in inside)
        rows.append(
            {
                "bin": name,
                "trials": len(inside),
                "lifted": sum(bool(t["success"]) and not t["sim_invalid"] for t in inside),
                "right": right,
                "wrong": len(inside) - right,
                "right at grip": right_at_grip(inside),
            }
        )
    return rows


def fell_back(chosen: list[dict]) -> str:
    """How many of the trials whose hand closed had its set-point pass the closing threshold
    and fall back before the final closure, and how long before it (a policy that reopens a
    creeping hand does this)."""
    closed = [t["extra"] for t in chosen if t["extra"]["final_close_s"] is not None]
    gaps = [e["final_close_s"] - e["close_started_s"] for e in closed]
    gaps = [gap for gap in gaps if gap > 0]
    median = f", a median {np.median(gaps):.2f} s before it" if gaps else ""
    return f"{len(gaps)} of {len(closed)} closed trials fell back before the final closure{median}"


def table(groups: dict[str, list[dict]], scenario: str) -> str:
    lines = [
        f"The {scenario}'s trials by when the hand's final closure started against the user's "
        "arrival, with the wrist right or wrong then (palm within 20° of the plan's approach). "
        "Invalid trials count as failures.",
        "",
        "| group | onset − arrival | trials | lifted | wrist right | wrist wrong "
        "| right at the first grip (of those gripped) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, chosen in groups.items():
        rows = binned(chosen)
        for row in rows:
            if row["trials"]:
                lines.append(
                    f"| {name} | {row['bin']} | {row['trials']} | {row['lifted']} | "
                    f"{row['right']} | {row['wrong']} | {row['right at grip']} |"
                )
        right = sum(r["right"] for r in rows)
        share = right / len(chosen)
        lines.append(
            f"| {name} | all | {len(chosen)} | | **{right}** ({share:.1%}) | | "
            f"{right_at_grip(chosen)} |"
        )
    lines += ["", "The set-point past the closing threshold and back to below it:", ""]
    lines += [f"- {name}: {fell_back(chosen)}." for name, chosen in groups.items()]
    return "\n".join(lines) + "\n"


def figure(groups: dict[str, list[dict]], out, title: str) -> None:
    fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups), 3.2), sharey=True)
    for ax, (name, chosen) in zip(np.atleast_1d(axes), groups.items(), strict=True):
        rows = binned(chosen)
        x = np.arange(len(rows))
        right = np.array([r["right"] for r in rows])
        wrong = np.array([r["wrong"] for r in rows])
        ax.bar(x, right, 0.7, color="tab:green", label="wrist right")
        ax.bar(x, wrong, 0.7, bottom=right, color="tab:red", label="wrist wrong")
        for i, r in enumerate(rows):
            if r["trials"]:
                ax.annotate(f"{r['wrong']}", (i, r["trials"]), ha="center", va="bottom", fontsize=7)
        share = sum(right) / max(len(chosen), 1)
        heading = f"{name}: wrist right {sum(right)}/{len(chosen)} ({share:.0%})"
        at_grip = right_at_grip(chosen)
        if at_grip != "–":
            heading += f"\nat the first grip {at_grip} of those gripped"
        ax.set_title(heading, fontsize=8)
        ax.set_xticks(x, [r["bin"] for r in rows], rotation=40, ha="right", fontsize=7)
    first = np.atleast_1d(axes)[0]
    first.set_ylim(0, 1.15 * first.get_ylim()[1])  # shared: room for the counts
    first.set_ylabel("trials (wrist-wrong count on top)")
    first.set_xlabel("final closure onset − user's arrival")
    first.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = report_parser(
        __doc__,
        "groups",
        "NAME=EVAL_FOLDER[,EVAL_FOLDER...] (a results.json in each, pooled)",
        "The wrist when closing, by when the closure started",
    )
    parser.add_argument("--scenario", default="handover", help="the scenario whose trials count")
    args = parser.parse_args()
    groups = {
        name: [t for t in trials(folders) if t["scenario"] == args.scenario]
        for name, folders in named(args.groups).items()
    }
    figure(groups, args.out, args.title)
    write_report(table(groups, args.scenario), args.table)


if __name__ == "__main__":
    main()
