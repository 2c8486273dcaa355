"""docs/results.md from the outputs of `hannes reproduce`, side by side with the paper's numbers.

Nothing in the page is typed by hand: every number comes from the stage outputs (dataset,
training history, offline validation, closed-loop evaluations, timings) or from the paper's
tables, transcribed once below.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from .evaluate import format_rate, rate_entry
from .pipeline import load_report
from .provenance import caption_figure, machine_label, policy_label
from .tasks import SCENARIO_TITLE, SCENARIOS
from .train import optimisation_seconds
from .validate import GRAVITY_READERS

# The paper's Tables II and III (successes out of 10 on the physical hand) and Table IV (%).
PAPER_TABLE_II = {
    "004_sugar_box": (8, 5, 10),
    "008_pudding_box": (10, 6, 9),
    "009_gelatin_box": (10, 7, 10),
    "013_apple": (10, 6, 10),
    "016_pear": (6, 10, 10),
    "017_orange": (10, 8, 9),
    "019_pitcher_base": (7, 9, 8),
    "021_bleach_cleanser": (8, 4, 10),
    "024_bowl": (8, 10, 8),
    "035_power_drill": (10, 6, 7),
    "044_flat_screwdriver": (1, 7, 7),
    "056_tennis_ball": (10, 9, 10),
    "061_foam_brick": (9, 10, 10),
    "065-b_cups": (4, 3, 9),
    "065-g_cups": (10, 2, 7),
}
PAPER_TABLE_III = {
    "006_mustard_bottle": (6, 6, 10),
    "010_potted_meat_can": (4, 8, 4),
    "011_banana": (8, 8, 10),
    "025_mug": (6, 6, 9),
    "055_baseball": (10, 9, 10),
}
PAPER_TABLE_IV = {"policy": (68, 74, 86), "visual_servo": (92, 80, 16)}
TARGETS = {"policy_seen": 0.85, "policy_unseen": 0.80}


def _pct(entry: dict | None) -> str:
    return format_rate(entry, "range")


def _paper_rate(table: dict, column: int) -> str:
    values = [v[column] for v in table.values()]
    return f"{100 * sum(values) / (10 * len(values)):.1f} %"


def _object_table(out: Path, name: str, paper: dict, title: str, images: Path) -> list[str]:
    report = load_report(out, name)
    if report is None:
        return [f"### {title}", "", "(not run)", ""]
    cells = report["table"]["cells"]
    head = " | ".join(f"{s} (sim / paper)" if paper else s for s in SCENARIOS)
    lines = [f"### {title}", "", f"| object | {head} |", "|---" * (1 + len(SCENARIOS)) + "|"]
    for obj in report["objects"]:
        row = []
        for j, s in enumerate(SCENARIOS):
            c = cells.get(f"{obj}/{s}")
            sim = f"{c['successes']}/{c['trials']}" if c and c["trials"] else "–"
            row.append(f"{sim} / {paper[obj][j]}/10" if obj in paper else sim)
        lines.append(f"| {obj} | " + " | ".join(row) + " |")
    rates = [
        _pct(report["table"]["scenarios"].get(s))
        + (f" / {_paper_rate(paper, j)}" if paper else "")  # objects the paper never tried
        for j, s in enumerate(SCENARIOS)
    ]
    lines.append("| **rate** | " + " | ".join(rates) + " |")
    wrist = report["table"].get("wrist")
    if wrist:
        lines.append(
            "| wrist right when closing | "
            + " | ".join(_pct(wrist.get(s)) for s in SCENARIOS)
            + " |"
        )
    overall = report["table"]["overall"]
    lines += [
        "",
        f"Overall in simulation: {_pct(overall)} ({overall['successes']}/{overall['trials']}); "
        f"sim_invalid trials, counted as failures: {report['table']['sim_invalid']}.",
        "",
    ]
    heatmap = out / name / "success_heatmap.png"
    if heatmap.exists():
        shutil.copy(heatmap, images / f"results_{name}.png")
        lines += [f"![{name}](images/results_{name}.png)", ""]
    return lines


def _user_objects(out: Path, plan: dict, images: Path) -> list[str]:
    """Beside Table III: the policy on user objects from `--objects-file`, where the run had
    some (nothing otherwise); the expert's and naive's rows are in the table of every policy."""
    if not plan.get("objects_file") or load_report(out, "policy_user") is None:
        return []
    title = f"User objects nobody trained on (`--objects-file {plan['objects_file']}`)"
    return _object_table(out, "policy_user", {}, title, images)


def _validation(out: Path, docs_images: Path) -> list[str]:
    path = out / "validate" / "errors.json"
    if not path.exists():
        return ["(offline validation not run)", ""]
    report = json.loads(path.read_text())
    figure = out / "validate" / "error_distributions.png"
    lines = []
    if figure.exists():
        shutil.copy(figure, docs_images / "results_offline_validation.png")
        lines += ["![offline validation](images/results_offline_validation.png)", ""]
    lines += [
        "| scenario | DoF | mean | median | p90 | max | constant-action baseline (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in report["rows"]:
        if r["horizon"] == "all" and r["group"] in (*SCENARIOS, "all"):
            lines.append(
                f"| {r['group']} | {r['dof']} | {r['mean']:.3f} | {r['median']:.3f} | "
                f"{r['p90']:.3f} | {r['max']:.3f} | {r['baseline_mean']:.3f} |"
            )
    lines += [
        "",
        f"{len(report['episodes'])} held-out episodes; errors are |predicted - recorded| over the "
        "DoF's range (100, 100, 60), executed horizons h = 0..3 pooled. The paper shows these "
        "distributions as a figure without numbers (its Fig. 3).",
        "",
    ]
    return lines + _gravity_lines(report, out, docs_images)


def _gravity_lines(report: dict, out: Path, docs_images: Path) -> list[str]:
    """How well the policy reads the camera's gravity, where it has a head or estimator for it."""
    table = report.get("gravity_error_deg")
    if not table:
        return []
    scenarios = ", ".join(
        f"{SCENARIO_TITLE[s]} {table[f'scenario/{s}']['mean']:.1f}"
        for s in SCENARIOS
        if f"scenario/{s}" in table
    )
    reader = report.get("gravity_reader", GRAVITY_READERS[False])
    lines = [
        f"{reader[0].upper()}{reader[1:]} reads gravity's direction in the camera "
        f"frame from single frames of these episodes with a mean error of "
        f"{table['all']['mean']:.1f} degrees (90th percentile {table['all']['p90']:.1f}; one "
        f"constant direction, the training episodes' mean, scores "
        f"{table['all']['constant_mean']:.1f}); per scenario, {scenarios}.",
        "",
    ]
    figure = out / "validate" / "camera_gravity.png"
    if figure.exists():
        shutil.copy(figure, docs_images / "results_camera_gravity.png")
        lines += ["![camera roll](images/results_camera_gravity.png)", ""]
    return lines


def plot_comparison(out: Path, path: Path) -> Path | None:
    """Table IV as bars: success per scenario, simulation (with 95 % intervals) beside the
    paper's numbers, for the Diffusion Policy and the visual servo on the unseen objects."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    series = []
    for name, label, paper, colour in (
        ("policy_unseen", "Diffusion Policy", PAPER_TABLE_IV["policy"], "tab:red"),
        ("visual_servo_unseen", "visual servo", PAPER_TABLE_IV["visual_servo"], "tab:blue"),
    ):
        report = load_report(out, name)
        if report is not None:
            series.append((label, report["table"]["scenarios"], paper, colour))
    if not series:
        return None
    x = np.arange(len(SCENARIOS))
    width = 0.8 / (2 * len(series))
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for k, (label, rates, paper, colour) in enumerate(series):
        empty = {"rate": 0.0, "ci95": [0.0, 0.0]}
        rates = {s: rates.get(s) or empty for s in SCENARIOS}  # a scenario the plan left out
        sim = np.array([rates[s]["rate"] or 0.0 for s in SCENARIOS])
        # (rounding can put a Wilson bound a hair inside a 0 % or 100 % rate)
        lo = np.clip(sim - np.array([rates[s]["ci95"][0] for s in SCENARIOS]), 0, None)
        hi = np.clip(np.array([rates[s]["ci95"][1] for s in SCENARIOS]) - sim, 0, None)
        offset = (2 * k - len(series) + 0.5) * width
        ax.bar(
            x + offset,
            sim,
            width,
            yerr=[lo, hi],
            color=colour,
            capsize=3,
            label=f"{label} (simulation)",
        )
        ax.bar(
            x + offset + width,
            np.array(paper) / 100,
            width,
            color=colour,
            alpha=0.35,
            hatch="//",
            label=f"{label} (paper, real hand)",
        )
    ax.set_xticks(x, SCENARIOS)
    ax.set_ylim(0, 1.3)  # headroom above the bars for the legend
    ax.set_yticks(np.linspace(0, 1, 6))
    ax.set_ylabel("success rate")
    ax.set_title("Unseen objects: Diffusion Policy vs visual servo (Table IV)", fontsize=9)
    ax.legend(fontsize=7, ncol=2, loc="upper center")
    fig.tight_layout()
    policy = load_report(out, "policy_unseen")
    if policy is not None:
        where = policy.get("machine") or machine_label()  # older reports do not say
        caption_figure(fig, f"{policy_label(policy['policy'])}; {where}")
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path


def _comparison(out: Path, images: Path) -> list[str]:
    policy, servo = load_report(out, "policy_unseen"), load_report(out, "visual_servo_unseen")
    figure = plot_comparison(out, images / "results_table_iv.png")
    lines = [f"![Table IV](images/{figure.name})", ""] if figure else []
    lines += [
        "| method | " + " | ".join(SCENARIOS) + " |",
        "|---" * (1 + len(SCENARIOS)) + "|",
    ]
    for name, report, paper in (
        ("Diffusion Policy (sim)", policy, None),
        ("Diffusion Policy (paper)", None, PAPER_TABLE_IV["policy"]),
        ("Visual servo (sim: completed lift)", servo, None),
        ("Visual servo (paper)", None, PAPER_TABLE_IV["visual_servo"]),
    ):
        if paper is not None:
            lines.append(f"| {name} | " + " | ".join(f"{p} %" for p in paper) + " |")
        elif report is not None:
            cells = [_pct(report["table"]["scenarios"].get(s)) for s in SCENARIOS]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if servo is not None:
        criterion = servo["table"].get("criterion")
        if criterion:
            lines.append(
                "| Visual servo (sim: tracking + final wrist, the paper's criterion) | "
                + " | ".join(_pct(criterion.get(s)) for s in SCENARIOS)
                + " |"
            )
    return [*lines, ""]


EVALUATIONS = (
    ("policy_seen", "Diffusion Policy", "seen"),
    ("policy_unseen", "Diffusion Policy", "unseen"),
    ("visual_servo_unseen", "visual servo", "unseen"),
    ("expert_seen", "expert", "seen"),
    ("expert_unseen", "expert", "unseen"),
    ("naive_seen", "naive (no wrist motion)", "seen"),
    ("naive_unseen", "naive (no wrist motion)", "unseen"),
    ("wrong_wrist_seen", "wrong-wrist (opposite preset)", "seen"),
    ("wrong_wrist_unseen", "wrong-wrist (opposite preset)", "unseen"),
    ("policy_user", "Diffusion Policy", "user objects"),
    ("expert_user", "expert", "user objects"),
    ("naive_user", "naive (no wrist motion)", "user objects"),
)


def _all_policies(out: Path) -> list[str]:
    """Lift success and wrist correctness for every evaluation: the lift alone does not show
    how much the wrist control matters when the hand can close on an object anyway."""
    lines = [
        "| policy | objects | "
        + " | ".join(f"{s}: lifted / wrist right" for s in SCENARIOS)
        + " | overall lifted |",
        "|---" * (3 + len(SCENARIOS)) + "|",
    ]
    for name, who, objects in EVALUATIONS:
        report = load_report(out, name)
        if report is None:
            continue
        table = report["table"]
        wrist = table.get("wrist") or {}
        cells = [f"{_pct(table['scenarios'].get(s))} / {_pct(wrist.get(s))}" for s in SCENARIOS]
        lines.append(
            f"| {who} | {objects} | " + " | ".join(cells) + f" | {_pct(table['overall'])} |"
        )
    return [*lines, ""]


def seed_reports(out: Path, name: str) -> dict[int, dict]:
    """The evaluation `name` and its reruns at other evaluation seeds (`hannes eval --seed S
    --out OUT/NAME_seedS`), by seed: a target is judged on all of them pooled, since one seed's
    75 trials leave a 10-point interval."""
    folders = [out / name, *sorted(out.glob(f"{name}_seed*"))]
    reports = [load_report(out, folder.name) for folder in folders]
    return {report["seed"]: report for report in reports if report is not None}


def _pooled(reports: list[dict], scenario: str | None = None) -> dict:
    """One rate over several reports' trials (all of them, or one scenario's), as `_cells`."""
    entries = [
        report["table"]["scenarios"].get(scenario) if scenario else report["table"]["overall"]
        for report in reports
    ]
    return rate_entry(
        sum(entry["successes"] for entry in entries if entry),
        sum(entry["trials"] for entry in entries if entry),
    )


def _over_seeds(entry: dict, seeds) -> str:
    """'79 % [74–84], 238/300, evaluation seeds 1000, 2000'."""
    listed = ", ".join(map(str, sorted(seeds)))
    return (
        f"{format_rate(entry, 'range')}, {entry['successes']}/{entry['trials']}, "
        f"evaluation seed{'s' if len(seeds) > 1 else ''} {listed}"
    )


def target_lines(out: Path) -> list[str]:
    """The Targets section: each target judged on its evaluations at every seed, pooled."""
    lines = []
    for name, target in TARGETS.items():
        by_seed = seed_reports(out, name)
        if not by_seed:
            continue
        pooled = _pooled(list(by_seed.values()))
        rate = pooled["rate"] or 0.0
        verdict = "met" if rate >= target else f"missed by {100 * (target - rate):.1f} points"
        lines.append(
            f"- {name}: {_over_seeds(pooled, by_seed)}, against a target of "
            f"{100 * target:.0f} %: {verdict}."
        )
    policy, servo = seed_reports(out, "policy_unseen"), seed_reports(out, "visual_servo_unseen")
    common = sorted(set(policy) & set(servo))  # the same scenes for both
    if common:
        p, v = (_pooled([reports[s] for s in common], "handover") for reports in (policy, servo))
        if p["trials"] and v["trials"]:
            ahead = "ahead of" if p["rate"] > v["rate"] else "not ahead of"
            lines.append(
                f"- handover, unseen objects, on the same scenes: the policy "
                f"({_over_seeds(p, common)}) is {ahead} the visual servo "
                f"({format_rate(v, 'range')}, {v['successes']}/{v['trials']})."
            )
    return [*lines, ""]


def _policy_paragraph(out: Path, plan: dict) -> list[str]:
    """Which policy the page shows, or that this run trained none."""
    if not plan.get("policy", True):
        return [
            "**Policy: not trained in this run** (`--baselines-only`): the page shows the "
            "expert and the baselines on the current simulation; the Diffusion Policy's rows "
            "come with the next full run."
        ]
    config = json.loads((out / "run" / "config.json").read_text())
    epochs = len((out / "run" / "history.jsonl").read_text().splitlines())
    return [
        f"**Policy: the `{plan['preset']}` preset"
        + (f" with {', '.join(plan['overrides'])}" if plan["overrides"] else "")
        + f"** ({config.get('image_shape')} images, "
        f"{config.get('vision_backbone', 'resnet18')}, "
        f"{config.get('noisings_per_sample', 1)} noisings per sample, "
        f"{config.get('obs_steps')} frames {config.get('obs_stride', 1)} control period(s) "
        f"apart, batch {config.get('batch_size')}, {epochs} epochs), trained on this "
        "machine's CPU. "
        "These are not the paper preset's results: training the paper preset needs a GPU "
        "(about 80 hours on this 2-core CPU), and no GPU was available to this run."
    ]


def _optimisation_time(out: Path) -> list[str]:
    """Training's optimisation from the history, which keeps every epoch of a resumed run;
    `timings.json` times only the process that finished the stage."""
    spent = optimisation_seconds(out / "run")
    if spent is None:
        return []
    epochs, seconds = spent
    return [
        f"Training's optimisation, summed over its {epochs} epoch{'s' * (epochs != 1)} (from "
        f"the run's `history.jsonl`, so resumed sessions included): **{seconds / 60:.0f} min**. "
        "The train row above times only the process that finished the stage.",
        "",
    ]


def _listed(items: list[str]) -> str:
    """'a', 'a and b', 'a, b and c'."""
    return " and ".join(filter(None, [", ".join(items[:-1]), items[-1]]))


def _tall_share(share: float | None) -> str:
    return "" if share is None else f" ({round(100 * share)} % of them taken from the side)"


def _design(plan: dict) -> str:
    """The dataset and the trials behind every figure of the page."""
    if plan.get("policy", True):
        learned = (
            f"{plan.get('seen_trials', plan['trials'])} for the policy on the seen objects, "
            f"{plan['trials']} for the policy and the visual servo on the unseen ones, "
        )
    else:
        learned = f"{plan['trials']} for the visual servo on the unseen objects, "
    shares = [
        f"{round(100 * plan[key])} % {what}"
        for key, what in (
            ("perturb_wrist", "with the wrist disturbed once"),
            ("perturb_hand", "with the hand kept open after the expert closed it"),
            ("late_turn", "with P/S driven off its plan just before the arrival"),
            ("hand_creep", "with the hand pushed partly closed during the approach"),
            ("turn_stall", "with P/S held still just after the expert started its turn"),
        )
        if plan.get(key)
    ]
    recovery = f"; recovery demonstrations: {', '.join(shares)}" if shares else ""
    if plan.get("object_hue_jitter"):
        recovery += (
            f"; each demonstration's object colours turned by up to "
            f"{plan['object_hue_jitter']:g} of the hue circle (training only: the trials below "
            "show every object in its own colours)"
        )
    if plan.get("height_swap"):
        recovery += (
            f"; {round(100 * plan['height_swap'])} % of the flat-bottomed objects' demonstrations "
            "with the object stretched or squashed across the side-grasp height (training only)"
        )
    if plan.get("turn_lead_s"):
        recovery += (
            f"; the expert turned P/S only about {plan['turn_lead_s']:g} s before the user's "
            "arrival (training only)"
        )
    joined = []
    drawn = []
    if plan.get("random_shapes"):
        drawn.append(
            f"{plan['random_shapes']} random {'printed ' if plan.get('printed_shapes') else ''}"
            f"shapes{_tall_share(plan.get('tall_share'))}"
        )
    if plan.get("open_containers"):
        drawn.append(f"{plan['open_containers']} open containers of many sizes")
    if plan.get("random_bottles"):
        drawn.append(f"{plan['random_bottles']} bottles")
    if drawn:
        plain = plan.get("plain_share")
        left_plain = f", {round(100 * plain)} % of the printed ones left plain," if plain else ""
        joined.append(
            f"{_listed(drawn)}{left_plain} x {plan.get('shape_demos', 1)} per scenario "
            f"(`sim/random_objects.py`, seed {plan.get('seed', 0)})"
        )
    if plan.get("training_objects_file"):
        joined.append(
            f"the objects of `{Path(plan['training_objects_file']).name}` x "
            f"{plan['training_object_demos']} per scenario"
        )
    if joined:
        recovery += (
            f"; joined for training only: {' and '.join(joined)}, so the policy rows are not "
            "the paper's design"
        )
    return (
        f"Dataset: simulated expert demonstrations, {len(plan['scenarios'])} scenarios x "
        f"{len(plan['objects'])} objects x {plan['demos_per_object']} (failed or sim_invalid "
        f"expert trials left out{recovery}). Closed loop, trials per object and scenario: "
        f"{learned}{plan['baseline_trials']} for the expert and the naive and wrong-wrist "
        "baselines; on scenes not used for training; success = object lifted 5 cm and held "
        "0.5 s within 10 s, sim_invalid trials counted as failures. Intervals are 95 % Wilson "
        "intervals. The paper's numbers are from the physical hand."
    )


def write_results(out: str | Path, docs: str | Path, machine: str) -> Path:
    """Write the results page for the reproduce folder `out`."""
    out, docs = Path(out), Path(docs)
    images = docs.parent / "images"
    images.mkdir(parents=True, exist_ok=True)
    plan = json.loads((out / "plan.json").read_text())
    timings = (
        json.loads((out / "timings.json").read_text()) if (out / "timings.json").exists() else {}
    )
    lines = [
        "# Results: the paper's experiments in simulation",
        "",
        f"Generated by `hannes reproduce --out {out}` on {time.strftime('%Y-%m-%d')} ({machine}); "
        "do not edit by hand.",
        "",
        *_policy_paragraph(out, plan),
        "",
        _design(plan),
        "",
        "## Offline validation (the paper's Fig. 3)",
        "",
        *_validation(out, images),
        "## Closed loop",
        "",
        *_object_table(out, "policy_seen", PAPER_TABLE_II, "Seen objects (Table II)", images),
        *_object_table(out, "policy_unseen", PAPER_TABLE_III, "Unseen objects (Table III)", images),
        *_user_objects(out, plan, images),
        "### Diffusion Policy vs visual servo, unseen objects (Table IV)",
        "",
        *_comparison(out, images),
        "### Every policy: lifted, and wrist right when the hand started closing",
        "",
        "The naive baseline moves no wrist joint; the simulated user closes the hand at grasp "
        "distance. *Wrist right*: the palm's normal within 20° of the grasp plan's approach when "
        "the hand starts the closure it ends the trial in (its set-point past 5 units from then "
        "on; a hand that wavers past 5 units and opens again is judged at its later closure).",
        "",
        *_all_policies(out),
        "### Targets",
        "",
        *target_lines(out),
        "## Time per step",
        "",
        "| step | seconds |",
        "|---|---|",
        *(f"| {k} | {v:.0f} |" for k, v in timings.items()),
        "",
        *_optimisation_time(out),
    ]
    docs.parent.mkdir(parents=True, exist_ok=True)
    docs.write_text("\n".join(lines))
    return docs
