"""How the learned policy fails, per object: when the hand closed against the user's arrival,
and how the wrist's P/S turned, from `hannes eval` results (no trial store needed).

Each trial is sorted by what ended it: lifted; the hand closed more than 0.5 s before the user's
approach reached the grasp pose (early); it closed around or after arrival and still failed
(split by whether P/S had turned as planned); or it never closed: its set-point never passed
5 units, or (in results that record the set-point's peak) never reached half-closed, the hand
only wavering near open (split by P/S too: a palm turned the wrong way takes the object out of
the camera's view). The figure places every trial's first closing time relative to the
arrival, per object, green where it lifted.

    .venv/bin/python benchmarks/failure_modes.py --out docs/images/failure_modes.png \\
        seen=runs/reproduce-v4/policy_seen unseen=runs/reproduce-v4/policy_unseen \\
        user=runs/reproduce-v4/policy_user [--table docs/failure_modes.md]
"""

from __future__ import annotations

import argparse
import json
import textwrap
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

EARLY_S = 0.5  # closed this long before the arrival: the grasp cannot have been planned
NEVER_X = 6.0  # where the figure puts trials whose hand never closed (s after arrival)
HALF_CLOSED_UNITS = 50.0  # a set-point that never got here was a waver, not a closure


def closed(trial: dict) -> bool:
    """Whether the hand closed at all (results before `hand_peak_units`: passed 5 units)."""
    extra = trial["extra"]
    if extra["close_started_s"] is None:
        return False
    return extra.get("hand_peak_units", HALF_CLOSED_UNITS) >= HALF_CLOSED_UNITS


def outcome(trial: dict) -> str:
    extra = trial["extra"]
    if trial["success"]:
        return "lifted"
    if trial["sim_invalid"]:
        return "sim_invalid"
    wrist = "P/S on plan" if ps_on_plan(trial) else "P/S off plan"
    if closed(trial):
        if extra["close_started_s"] < extra["arrival_s"] - EARLY_S:
            return "closed early"
        return f"on time, {wrist}"
    return f"never closed, {wrist}"


def ps_on_plan(trial: dict) -> bool:
    """Whether P/S turned as planned: a palm turned away also takes the object out of the
    camera's view, so a hand that never closed is split by it too."""
    return trial["extra"]["ps_turn"] == "on plan"


def closing_offset(trial: dict) -> float:
    extra = trial["extra"]
    if not closed(trial):
        return NEVER_X
    return extra["close_started_s"] - extra["arrival_s"]


def load(groups: list[str]) -> list[tuple[str, str, list[dict]]]:
    """(group, object, trials) in the order the evaluations list their objects."""
    rows = []
    for spec in groups:
        group, _, folder = spec.partition("=")
        trials = json.loads((Path(folder) / "results.json").read_text())["trials"]
        names = list(dict.fromkeys(t["object_name"] for t in trials))
        rows += [(group, n, [t for t in trials if t["object_name"] == n]) for n in names]
    return rows


KINDS = ("lifted", "closed early", "never closed, P/S on plan", "never closed, P/S off plan")
KINDS += ("on time, P/S on plan", "on time, P/S off plan", "sim_invalid")


def table(rows, source: str) -> str:
    lines = [
        f"Trials of {source} by what ended them; *early*: the hand started closing more than "
        f"{EARLY_S} s before the user's approach reached the grasp pose.",
        "",
        "| group | object | trials | " + " | ".join(KINDS) + " | median closing - arrival (s) |",
        "|---" * (len(KINDS) + 4) + "|",
    ]
    for group, name, trials in rows:
        counts = Counter(outcome(t) for t in trials)
        offsets = [closing_offset(t) for t in trials if closed(t)]
        median = f"{np.median(offsets):+.1f}" if offsets else "-"
        cells = " | ".join(str(counts.get(k, 0)) for k in KINDS)
        lines.append(f"| {group} | {name} | {len(trials)} | {cells} | {median} |")
    return "\n".join(lines) + "\n"


def figure(rows, out: Path, title: str) -> None:
    fig, ax = plt.subplots(figsize=(8, 0.28 * len(rows) + 1.4))
    rng = np.random.default_rng(0)
    labels = []
    for y, (group, name, trials) in enumerate(rows):
        labels.append(f"{name} ({group})")
        for t in trials:
            x = closing_offset(t)
            colour = "tab:green" if t["success"] else "tab:red"
            marker = "o" if ps_on_plan(t) else "x"
            ax.scatter(
                x, y + rng.uniform(-0.25, 0.25), s=12, color=colour, marker=marker, alpha=0.7
            )
    ax.axvline(0, color="black", lw=0.8)
    ax.axvline(-EARLY_S, color="grey", lw=0.8, ls="--")
    ax.set_yticks(range(len(rows)), labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(-4, NEVER_X + 0.5)
    ax.set_xticks([*range(-4, 6), NEVER_X], [*map(str, range(-4, 6)), "never"])
    ax.set_xlabel(
        "hand started closing, s from the user's arrival at the grasp pose (x: P/S off plan)"
    )
    ax.set_title("\n".join(textwrap.fill(line, 90) for line in title.splitlines()), fontsize=9)
    save_figure(fig, out)


def save_figure(fig, out: Path) -> None:
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def report_parser(doc: str, inputs: str, inputs_help: str, title: str):
    """The command line of a figure-and-table report over evaluation folders."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument(inputs, nargs="+", help=inputs_help)
    parser.add_argument("--out", type=Path, required=True, help="the figure (PNG)")
    parser.add_argument("--table", type=Path, help="also write the table here (Markdown)")
    parser.add_argument("--title", default=title)
    return parser


def named(specs: list[str]) -> dict[str, str]:
    """`NAME=VALUE` command-line inputs, by name, in their order."""
    return {name: value for name, _, value in (spec.partition("=") for spec in specs)}


def write_report(text: str, path: Path | None) -> None:
    """Print a report's Markdown table, and write it to `--table` where one was given."""
    if path:
        path.write_text(text)
    print(text)


def main() -> None:
    parser = report_parser(
        __doc__,
        "groups",
        "GROUP=EVAL_FOLDER (a results.json inside)",
        "Diffusion Policy: when the hand started closing",
    )
    args = parser.parse_args()
    rows = load(args.groups)
    figure(rows, args.out, args.title + "\n(green: lifted, red: failed; dashed: 0.5 s early)")
    write_report(table(rows, ", ".join(g.partition("=")[2] for g in args.groups)), args.table)


if __name__ == "__main__":
    main()
