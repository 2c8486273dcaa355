"""How the wrist's P/S turn went in recorded `hannes eval` trials: the turn done against the turn
the plan needed, over time from the user's arrival, and whether a turn that came to rest short
of the plan was ever taken up again.

P/S has no encoder, so the turn is the controller's dead reckoning (the trial store's
`ps_turn_deg`, the sum of the P/S commands sent), and the turn needed is the plan's angle minus
the start's. A policy that stops its turn in a burst of a few chunks and never resumes closes
with the wrist short of its plan, however good its timing; the scripted expert's turn, once
started, runs to the plan. Trials whose plan needs under `TOLERANCE_DEG` of turn are left out:
they are right without one.

    .venv/bin/python benchmarks/ps_turn_traces.py --out docs/images/ps_turn_traces_v51.png \\
        expert=runs/reproduce-v46/traces_expert_seen_handover_seed1000 \\
        v46=runs/reproduce-v46/traces_seen_handover_seed1000 [--table FILE.md]
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr
from failure_modes import named, report_parser, save_figure, write_report
from matplotlib import pyplot as plt

TOLERANCE_DEG = 20.0  # the wrist judged right within this of the plan (`sim/env.py`)
STARTED_DEG = 5.0  # a turn has started once this far from the start
REST_S = 0.4  # P/S at rest: over this long (two chunks of four actions) ...
REST_DEG = 4.0  # ... it turned less than this (full speed turns 36°)
WINDOW_S = (-3.0, 1.5)  # the figure's span, from the arrival


@dataclass(frozen=True)
class Turn:
    """One trial's P/S turn."""

    time_s: np.ndarray  # from the user's arrival
    share: np.ndarray  # turn done / turn needed
    onset_s: float | None  # the final closure's onset, from the arrival
    wrist_right: bool
    rested_short: bool  # at rest for REST_S with over TOLERANCE_DEG left, before the onset
    resumed: bool  # ... and within TOLERANCE_DEG of the plan by the onset


def _rests(time_s: np.ndarray, turned: np.ndarray) -> np.ndarray:
    """(T,) whether P/S turned less than REST_DEG over the REST_S before each step."""
    earlier = np.interp(time_s - REST_S, time_s, turned)
    return (np.abs(turned - earlier) < REST_DEG) & (time_s - REST_S >= time_s[0])


def needed_deg(trial: dict) -> float:
    """The turn the trial's plan needs: its angle minus the start's."""
    return trial["extra"]["ps_plan_deg"] - trial["extra"]["ps_start_deg"]


def turn_of(folder: Path, trial: dict) -> Turn:
    extra = trial["extra"]
    name = f"{trial['scenario']}_{trial['object_name']}_{trial['index']:03d}"
    group = zarr.open_group(str(folder / "trials.zarr" / name), mode="r")
    time_s = group["time"][:] - extra["arrival_s"]
    turned = group["ps_turn_deg"][:]
    needed = needed_deg(trial)
    onset = None if extra["final_close_s"] is None else extra["final_close_s"] - extra["arrival_s"]
    before = time_s < (np.inf if onset is None else onset)
    left = np.abs(needed - turned)
    started = np.cumsum(np.abs(turned) >= STARTED_DEG) > 0
    rest = _rests(time_s, turned)
    short_rests = np.flatnonzero(rest & started & (left > TOLERANCE_DEG) & before)
    rested = len(short_rests) > 0
    after = np.arange(len(left)) >= (short_rests[0] if rested else len(left))
    resumed = bool(np.any((left <= TOLERANCE_DEG) & after & before))
    return Turn(time_s, turned / needed, onset, bool(extra["wrist_right"]), rested, resumed)


def turns(folder: str, scenario: str) -> list[Turn]:
    """The trials of one recorded evaluation folder whose plan needs a turn."""
    folder = Path(folder)
    results = json.loads((folder / "results.json").read_text())["trials"]
    chosen = [t for t in results if t["scenario"] == scenario]
    return [turn_of(folder, t) for t in chosen if abs(needed_deg(t)) >= TOLERANCE_DEG]


def _done_at_onset(turn: Turn) -> float | None:
    if turn.onset_s is None:
        return None
    return float(np.interp(turn.onset_s, turn.time_s, turn.share))


def table(groups: dict[str, list[Turn]], scenario: str) -> str:
    lines = [
        f"The {scenario}'s trials whose plan needs a P/S turn of {TOLERANCE_DEG:g}° or more: the "
        "turn done (the dead-reckoned sum of the commands sent) against the turn needed when the "
        f"final closure started, and the turns that came to rest for {REST_S:g} s with over "
        f"{TOLERANCE_DEG:g}° left before it.",
        "",
        "| group | trials | wrist right when closing | turn done at the onset, median (p10) "
        "| rested short before the onset | of those, taken up to the plan |",
        "|---|---|---|---|---|---|",
    ]
    for name, chosen in groups.items():
        done = [d for d in map(_done_at_onset, chosen) if d is not None]
        rested = [t for t in chosen if t.rested_short]
        lines.append(
            f"| {name} | {len(chosen)} | {sum(t.wrist_right for t in chosen)} | "
            f"{np.median(done):.0%} ({np.percentile(done, 10):.0%}) | {len(rested)} | "
            f"{sum(t.resumed for t in rested)} |"
        )
    return "\n".join(lines) + "\n"


def figure(groups: dict[str, list[Turn]], out: Path, title: str) -> None:
    fig, axes = plt.subplots(1, len(groups), figsize=(3.6 * len(groups), 3.4), sharey=True)
    for ax, (name, chosen) in zip(np.atleast_1d(axes), groups.items(), strict=True):
        for turn in chosen:
            colour = "tab:green" if turn.wrist_right else "tab:red"
            ax.plot(turn.time_s, turn.share, color=colour, lw=0.8, alpha=0.6)
            if (done := _done_at_onset(turn)) is not None:
                ax.plot(turn.onset_s, done, "o", color=colour, ms=3)
        ax.axhline(1.0, color="k", lw=0.6, ls="--")
        ax.axvline(0.0, color="grey", lw=0.6)
        rested = sum(t.rested_short for t in chosen)
        ax.set_title(
            f"{name}: wrist right {sum(t.wrist_right for t in chosen)}/{len(chosen)}\n"
            f"rested short {rested}, taken up {sum(t.resumed for t in chosen)}",
            fontsize=8,
        )
        ax.set_xlim(*WINDOW_S)
        ax.set_xlabel("time from the user's arrival (s)")
    first = np.atleast_1d(axes)[0]
    first.set_ylim(-0.6, 1.5)
    first.set_ylabel("P/S turn done / turn needed\n(dot: the final closure's onset)")
    fig.suptitle(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    parser = report_parser(
        __doc__,
        "groups",
        "NAME=EVAL_FOLDER (recorded: a results.json and a trials.zarr)",
        "The P/S turn against the plan's, by time from the arrival",
    )
    parser.add_argument("--scenario", default="handover", help="the scenario whose trials count")
    args = parser.parse_args()
    groups = {name: turns(folder, args.scenario) for name, folder in named(args.groups).items()}
    figure(groups, args.out, args.title)
    write_report(table(groups, args.scenario), args.table)


if __name__ == "__main__":
    main()
