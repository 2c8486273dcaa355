"""Does the wrist matter? Closed-loop success of the expert against the baselines that leave the
wrist alone (naive), turn it to the opposite preset (wrong-wrist) or send random commands, over
all 20 objects x 3 scenarios, through `hannes eval` (controller, safety filter, palm camera).

Each policy's evaluation is kept under OUT/POLICY/ and reused when present, so an interrupted
run continues where it stopped. `--reuse` takes a policy's trials from a `hannes reproduce`
folder instead, where its seen and unseen evaluations exist (the same trial seeds, so the same
trials). Writes benchmarks/results/wrist.md and a bar figure.

    .venv/bin/python benchmarks/bench_wrist.py [--trials 10] [--workers 2] [--out runs/wrist]
        [--reuse runs/reproduce]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from hannes_imitation.evaluate import evaluate
from hannes_imitation.tasks import OBJECT_SETS, ROUND_OBJECTS, SCENARIOS

POLICIES = ("expert", "naive", "wrong-wrist", "random")
TARGETS = {
    "expert": "≥ 95 %",
    "naive": "≤ 60 % overall, ≤ 40 % elongated",
    "wrong-wrist": "≤ 40 %",
    "random": "–",
}


def _rate(trials: list[dict]) -> str:
    won = sum(t["success"] and not t["sim_invalid"] for t in trials)
    return f"{100 * won / len(trials):.0f} % ({won}/{len(trials)})" if trials else "–"


def _from_reproduce(policy: str, folder: Path) -> dict | None:
    """`policy`'s seen and unseen evaluations of a reproduce folder as one report."""
    name = policy.replace("-", "_")
    parts = [folder / f"{name}_{s}" / "results.json" for s in ("seen", "unseen")]
    if not all(p.exists() for p in parts):
        return None
    seen, unseen = (json.loads(p.read_text()) for p in parts)
    timings = json.loads((folder / "timings.json").read_text())
    wall = [timings.get(f"eval {name}_{s}") for s in ("seen", "unseen")]
    return {
        "trials": seen["trials"] + unseen["trials"],
        "trials_per_cell": seen["trials_per_cell"],
        "wall_s": sum(wall) if all(wall) else None,
    }


def _run(policy: str, trials: int, workers: int, out: Path, reuse: Path | None) -> dict:
    if reuse is not None and (report := _from_reproduce(policy, reuse)) is not None:
        return report
    folder = out / policy
    if (folder / "results.json").exists():
        return json.loads((folder / "results.json").read_text())
    t0 = time.perf_counter()
    report = evaluate(
        policy,
        SCENARIOS,
        OBJECT_SETS["all"],
        trials,
        folder / "partial",
        workers=workers,
        videos=3,
        record=False,
    )
    report["wall_s"] = time.perf_counter() - t0
    (folder / "partial").rename(folder / "run")
    (folder / "results.json").write_text(json.dumps(report, default=str))
    return report


def _figure(reports: dict[str, dict], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.2))
    width = 0.8 / len(reports)
    groups = ("all", "elongated", "round", *SCENARIOS)
    for i, (policy, report) in enumerate(reports.items()):
        trials = report["trials"]
        values = []
        for group in groups:
            members = [
                t
                for t in trials
                if group == "all"
                or (group == "round" and t["object_name"] in ROUND_OBJECTS)
                or (group == "elongated" and t["object_name"] not in ROUND_OBJECTS)
                or t["scenario"] == group
            ]
            values.append(
                100
                * sum(t["success"] and not t["sim_invalid"] for t in members)
                / max(1, len(members))
            )
        ax.bar([g + i * width for g in range(len(groups))], values, width, label=policy)
    ax.set_xticks([g + 0.4 - width / 2 for g in range(len(groups))], groups)
    ax.set_ylabel("lifted (%)")
    ax.set_ylim(0, 100)
    ax.legend(ncol=4, fontsize=8, loc="upper right")
    ax.set_title("Simulation v2: success by policy (sim_invalid counted as failure)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10, help="per object and scenario")
    parser.add_argument(
        "--random-trials",
        type=int,
        default=None,
        help="for the random policy, which only has the invalid budget to meet (default: --trials)",
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--policies", default=",".join(POLICIES))
    parser.add_argument("--out", default="runs/wrist")
    parser.add_argument("--results", default="benchmarks/results/wrist.md")
    parser.add_argument("--reuse", type=Path, help="a `hannes reproduce` folder to reuse")
    args = parser.parse_args()
    out = Path(args.out)
    reports = {}
    for policy in args.policies.split(","):
        n = args.random_trials or args.trials if policy == "random" else args.trials
        reports[policy] = _run(policy, n, args.workers, out, args.reuse)
    lines = [
        f"# Does the wrist matter? ({platform.machine()}, {time.strftime('%Y-%m-%d')})",
        "",
        "`hannes eval` over the 20 objects x 3 scenarios, seed 1000; success = lifted 5 cm and "
        "held 0.5 s within 10 s; `sim_invalid` trials count as failures. Elongated = the 15 "
        f"objects other than {', '.join(ROUND_OBJECTS)}. Command: "
        f"`.venv/bin/python benchmarks/bench_wrist.py --trials {args.trials}"
        + (f" --random-trials {args.random_trials}" if args.random_trials else "")
        + (f" --reuse {args.reuse}" if args.reuse else "")
        + "`.",
        "",
        "| policy | trials/cell | overall | elongated | round | "
        + " | ".join(SCENARIOS)
        + " | sim_invalid | target | trials/min |",
        "|---|---|---|---|---|" + "---|" * len(SCENARIOS) + "---|---|---|",
    ]
    for policy, report in reports.items():
        trials = report["trials"]
        elongated = [t for t in trials if t["object_name"] not in ROUND_OBJECTS]
        round_ = [t for t in trials if t["object_name"] in ROUND_OBJECTS]
        per_scenario = [_rate([t for t in trials if t["scenario"] == s]) for s in SCENARIOS]
        invalid = sum(bool(t["sim_invalid"]) for t in trials)
        speed = len(trials) / report["wall_s"] * 60 if report.get("wall_s") else float("nan")
        lines.append(
            f"| {policy} | {report['trials_per_cell']} | {_rate(trials)} | {_rate(elongated)} | "
            f"{_rate(round_)} | "
            + " | ".join(per_scenario)
            + f" | {invalid} ({100 * invalid / len(trials):.1f} %) | {TARGETS.get(policy, '–')} "
            f"| {speed:.0f} |"
        )
    lines += ["", "## Per object (lifted / trials: " + ", ".join(reports) + ")", ""]
    lines += ["| object | " + " | ".join(SCENARIOS) + " |", "|---|" + "---|" * len(SCENARIOS)]
    for name in OBJECT_SETS["all"]:
        cells = []
        for s in SCENARIOS:
            parts = []
            for report in reports.values():
                cell = [
                    t for t in report["trials"] if t["object_name"] == name and t["scenario"] == s
                ]
                parts.append(
                    f"{sum(t['success'] and not t['sim_invalid'] for t in cell)}/{len(cell)}"
                )
            cells.append(" · ".join(parts))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "## How trials ended", ""]
    for policy, report in reports.items():
        ends = Counter(t["end"] for t in report["trials"])
        lines.append(f"- {policy}: " + ", ".join(f"{k} {v}" for k, v in ends.most_common()))
    lines += ["", "## sim_invalid trials (failures above), with their cause", ""]
    for policy, report in reports.items():
        for t in report["trials"]:
            if t["sim_invalid"]:
                lines.append(
                    f"- {policy}: {t['scenario']} {t['object_name']} #{t['index']}: "
                    f"{t['sim_invalid']}"
                )
    figure = Path(args.results).with_suffix(".png")
    _figure(reports, figure)
    lines += ["", f"![success by policy]({figure.name})", ""]
    text = "\n".join(lines)
    Path(args.results).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
