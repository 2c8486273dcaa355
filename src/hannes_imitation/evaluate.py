"""`hannes eval`: closed-loop success of a policy in the simulation, as in the paper's Tables II-IV.

Each trial is one simulated grasp (a scene drawn from the trial's seed) run by the same
controller and safety filter that drive the real hand, for at most 10 s; success is the
simulation's (the object lifted 5 cm and held for 0.5 s). Trials whose physics went wrong
(`sim_invalid`) count as failures in every rate and are listed with their cause. Results: per
object x scenario successes with per-scenario and overall rates and 95 % Wilson intervals
(markdown, CSV, JSON), a heat map,
a few videos, and the controller's timing (inference latency, control rate, interventions).
A checkpoint runs on the inference path `--inference` names (`control.policies`); by default
fast where its accuracy check on the checkpoint passes, otherwise exact, chosen once here.
Evaluation seeds differ from the demonstrations' (collection uses base seed 0, eval 1000 by
default), so a policy is scored on scenes it was not trained on.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import textwrap
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .control.controller import Controller, ControllerOptions
from .control.policies import (
    DiffusionPolicyRunner,
    ReplayPolicy,
    check_action_steps,
    check_inference,
    inference_model,
    resolve_inference,
)
from .control.trial_store import TrialStore
from .errors import HannesError
from .provenance import machine_label, policy_label

DEFAULT_SEED = 1000
# the policies by name; none of them looks at the palm camera
BUILT_IN_POLICIES = ("expert", "replay", "naive", "wrong-wrist", "random")
GROUND_TRUTH = "ground-truth"  # visual-servo:ground-truth servos on the simulation's true masks
LIFT_OBSERVED_S = 2.0  # a trial ends this long into the user's lift when nothing was lifted
Z95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (sensible at 0/n and n/n, unlike Wald)."""
    if trials == 0:
        return (0.0, 1.0)
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z / (1 + z * z / trials) * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials**2))
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class TrialJob:
    policy: str  # a checkpoint path, one of BUILT_IN_POLICIES or "visual-servo:SEGMENTER"
    scenario: str
    object_name: str
    index: int
    seed: int  # base seed of the evaluation
    latency: float | str | None = None
    trial_store: str | None = None
    video: str | None = None
    threads: int = 1
    objects_file: str | None = None  # user objects, by name, beside the catalogue's
    inference: str = "exact"  # a checkpoint's inference path (control.policies.INFERENCE_MODES)
    action_steps: int | None = None  # a checkpoint's executed steps per chunk (None: its Ta)


@dataclass
class TrialOutcome:
    scenario: str
    object_name: str
    index: int
    seed: int
    success: bool
    sim_invalid: str | None
    success_time_s: float | None
    end: str
    timing: dict
    extra: dict


@functools.cache
def _checkpoint_policy(path: str):
    from .policy.checkpoint import load_policy

    return load_policy(path)


@functools.cache
def _inference_model(path: str, mode: str):
    """One model per worker process and path: FastPolicy's prepacking is done once, not per
    trial (each trial's runner re-seeds and clears its frame cache)."""
    return inference_model(_checkpoint_policy(path), mode)


def make_policy(job: TrialJob, sim, trial_seed: int):
    """The policy a job names, for one trial of `sim`."""
    from .sim.backend import ExpertPolicy, NaivePolicy, RandomPolicy

    if job.policy in ("expert", "wrong-wrist"):
        return ExpertPolicy(sim, trial_seed, wrong_wrist=job.policy == "wrong-wrist")
    if job.policy == "naive":
        return NaivePolicy()
    if job.policy == "random":
        return RandomPolicy(trial_seed)
    if job.policy == "replay":
        from .sim.collect import run_demo

        demo = run_demo(
            job.scenario, job.object_name, job.index, job.seed, objects_file=job.objects_file
        )
        return ReplayPolicy(demo.actions)
    if job.policy.startswith("visual-servo"):
        from .baselines.visual_servo import (
            GroundTruthSegmenter,
            TrialScorer,
            VisualServoPolicy,
            load_visual_servo,
        )

        _, _, segmenter = job.policy.partition(":")
        if segmenter == GROUND_TRUTH:
            return VisualServoPolicy(GroundTruthSegmenter(sim), None, TrialScorer(sim))
        return load_visual_servo(segmenter or None, sim=sim)

    return DiffusionPolicyRunner(
        _inference_model(job.policy, job.inference),
        seed=trial_seed,
        action_steps=job.action_steps,
    )


def resolve_checkpoint_inference(policy: str, inference: str | None) -> dict | None:
    """For a checkpoint: the inference path its trials run on (`--inference`, or chosen by the
    fast path's accuracy check on it) and the check's deviation; None for other policies."""
    check_inference(inference)
    if policy in BUILT_IN_POLICIES or policy.startswith("visual-servo"):
        return None
    mode, deviation = resolve_inference(_checkpoint_policy(policy), inference)
    return {"mode": mode, "fast_deviation_range_pct": deviation}


def check_policy_spec(policy: str) -> None:
    """Fail early, in the main process, on a policy that cannot load."""
    if policy in BUILT_IN_POLICIES:
        return
    if policy.startswith("visual-servo"):
        from .baselines.visual_servo import load_visual_servo

        _, _, segmenter = policy.partition(":")
        if segmenter != GROUND_TRUTH:
            load_visual_servo(segmenter or None)
        return
    from .policy.checkpoint import read_metadata

    read_metadata(policy)


class ClosingOnsets:
    """When the hand's set-point first reached `threshold` (units), and when the closure it
    stayed in to the end began, with the wrist's state then. The wrist is judged at the final
    closure: a hand that wavers past the threshold early and opens again has not started its
    grasp. The set-point's peak tells such a waver (a few units) from a closure (a fist is
    about 90)."""

    def __init__(self, threshold: float):
        self.threshold = threshold
        self.first_s: float | None = None
        self.final_s: float | None = None
        self.final_wrist = None
        self.peak = 0.0

    def update(self, time: float, hand_setpoint: float, wrist) -> None:
        """One tick; `wrist()` gives the wrist's state to keep (called at onsets only)."""
        self.peak = max(self.peak, hand_setpoint)
        if hand_setpoint < self.threshold:
            self.final_s = self.final_wrist = None
        elif self.final_s is None:
            self.final_s, self.final_wrist = time, wrist()
            if self.first_s is None:
                self.first_s = time


class FirstGrip:
    """When the hand first gripped the object (`GraspSim.grips_object`), and the palm's
    approach error then: the wrist the fingers closed on the object with. A hand pre-shaped a
    few units early passes the closing threshold while the wrist is still turning, so this is
    read beside the closure onset's judgement, not instead of it."""

    def __init__(self):
        self.time_s: float | None = None
        self.wrist_error_deg: float | None = None

    def update(self, time: float, grips, approach_error) -> None:
        """One tick; `grips()` and `approach_error()` are called until the first grip."""
        if self.time_s is None and grips():
            self.time_s, self.wrist_error_deg = time, approach_error()


#: How far P/S turned from its start, against the turn the plan needed (`ps_turn`).
PS_TURNS = ("on plan", "not turned", "wrong way", "short", "past")


def ps_turn(start_deg: float, plan_deg: float, reached_deg: float) -> str:
    """Where the P/S rotation ended up, the way a failed trial is read: within
    WRIST_TOLERANCE_DEG of the plan, hardly turned, turned away from the plan, stopped short
    of it, or turned past it. P/S has no encoder, so the policy has to see the turn."""
    from .sim.env import WRIST_TOLERANCE_DEG

    needed, turned = plan_deg - start_deg, reached_deg - start_deg
    if abs(reached_deg - plan_deg) <= WRIST_TOLERANCE_DEG:
        return "on plan"
    if abs(turned) < WRIST_TOLERANCE_DEG:
        return "not turned"
    if turned * needed < 0:
        return "wrong way"
    return "short" if abs(turned) < abs(needed) else "past"


def run_trial(job: TrialJob) -> TrialOutcome:
    """One closed-loop trial in the simulation."""
    import torch

    from .sim.backend import SimTrial, trial_scene
    from .sim.collect import file_objects
    from .sim.env import (
        CLOSING_UNITS,
        EPISODE_SECONDS,
        TAIL_AFTER_SUCCESS_S,
        WRIST_TOLERANCE_DEG,
    )
    from .sim.render import trial_panel, write_panels

    torch.set_num_threads(job.threads)
    # the built-in policies never look at the palm camera: unless its frames are kept (a video,
    # a trial store), their trials render none (outcomes unchanged, ~3x faster)
    camera = job.policy not in BUILT_IN_POLICIES or bool(job.video or job.trial_store)
    scene = trial_scene(
        job.scenario,
        job.object_name,
        job.seed,
        job.index,
        objects=file_objects(job.objects_file),
        camera=camera,
    )
    trial = SimTrial(
        scene, end_after_success_s=TAIL_AFTER_SUCCESS_S, lift_observed_s=LIFT_OBSERVED_S
    )
    sim, trial_seed = trial.sim, scene.seed
    policy = make_policy(job, sim, trial_seed)
    label = {
        "scenario": job.scenario,
        "object": job.object_name,
        "index": job.index,
        "seed": trial_seed,
        "policy": job.policy,
    }
    writer = None
    if job.trial_store:
        name = f"{job.scenario}_{job.object_name}_{job.index:03d}"
        writer = TrialStore(job.trial_store).begin(label, name=name)
    panels: list[np.ndarray] = []
    closing = ClosingOnsets(CLOSING_UNITS)
    grip = FirstGrip()
    ps_start_deg = float(np.degrees(sim.ps_angle))

    def wrist_state() -> tuple[float, float]:
        return sim.approach_error_deg(), float(np.degrees(sim.ps_angle))

    def on_tick(tick) -> None:
        closing.update(sim.time, sim.hand_setpoint, wrist_state)
        grip.update(sim.time, sim.grips_object, sim.approach_error_deg)
        if writer is not None:
            writer.add_tick(tick)
        if job.video:
            panels.append(trial_panel(sim, tick.frame.image))

    controller = Controller(
        policy,
        trial.prosthesis,
        trial.camera,
        trial.clock,
        ControllerOptions(episode_s=EPISODE_SECONDS, latency=job.latency),
        user=trial.user(closes_hand=not policy.controls_hand),
        on_tick=on_tick,
        on_chunk=writer.add_chunk if writer is not None else None,
        should_end=trial.should_end,
    )
    try:
        with trial.prosthesis:
            result = controller.run_trial()
    finally:
        sim.close()
    summary = result.summary()
    extra = policy.trial_report(sim) if hasattr(policy, "trial_report") else {}
    # how right the wrist was when the hand started the closure it ended the trial in (at the
    # end where it never closed), and how far P/S had turned from its start against the plan
    error, ps_deg = closing.final_wrist or wrist_state()
    ps_plan_deg = float(np.degrees(sim.plan.ps_rad))
    extra.update(
        wrist_error_deg=error,
        wrist_right=error <= WRIST_TOLERANCE_DEG,
        ps_start_deg=ps_start_deg,
        ps_plan_deg=ps_plan_deg,
        ps_judged_deg=ps_deg,
        ps_turn=ps_turn(ps_start_deg, ps_plan_deg, ps_deg),
    )
    # when the hand first started closing, and started its final closure, against when the
    # user's approach reached the grasp pose
    extra.update(
        close_started_s=closing.first_s,
        final_close_s=closing.final_s,
        hand_peak_units=closing.peak,
        arrival_s=sim.user.arrival_time,
        grip_s=grip.time_s,
        wrist_error_at_grip_deg=grip.wrist_error_deg,
        wrist_right_at_grip=(
            None if grip.time_s is None else grip.wrist_error_deg <= WRIST_TOLERANCE_DEG
        ),
    )
    if writer is not None:
        writer.close({**summary, "success": sim.status.success, **extra}, result.intervention_log)
    if job.video and panels:
        write_panels(panels, Path(job.video))
    return TrialOutcome(
        job.scenario,
        job.object_name,
        job.index,
        trial_seed,
        bool(sim.status.success),
        sim.status.sim_invalid,
        trial.success.seen_at,
        result.end,
        summary,
        extra,
    )


def rate_entry(successes: int, trials: int) -> dict:
    """A success rate as the report's table holds it: the counts, the rate (None where nothing
    was tried) and its 95 % Wilson interval."""
    low, high = wilson_interval(successes, trials)
    rate = successes / trials if trials else None
    return {"successes": successes, "trials": trials, "rate": rate, "ci95": [low, high]}


def _cells(outcomes: Sequence[TrialOutcome], scenarios, objects) -> dict:
    """Successes over all trials per (object, scenario), per scenario and overall. A trial whose
    physics went wrong (`sim_invalid`) is a failure in every rate, never left out: a simulation
    that breaks for a policy must not flatter it."""

    def count(members, key=None):
        k = sum(not o.sim_invalid and (bool(o.extra[key]) if key else o.success) for o in members)
        return rate_entry(k, len(members))

    return {
        "cells": {
            f"{o}/{s}": count([t for t in outcomes if t.object_name == o and t.scenario == s])
            for o in objects
            for s in scenarios
        },
        "scenarios": {s: count([t for t in outcomes if t.scenario == s]) for s in scenarios},
        "overall": count(outcomes),
        "sim_invalid": sum(bool(o.sim_invalid) for o in outcomes),
        # palm within WRIST_TOLERANCE_DEG of the plan's approach when the hand starts closing
        "wrist": {
            s: count([t for t in outcomes if t.scenario == s], "wrist_right") for s in scenarios
        },
        # the paper's criterion for the visual servo (tracking + final wrist), where scored
        "criterion": {
            s: count([t for t in scored if t.scenario == s], "success") for s in scenarios
        }
        if (scored := [t for t in outcomes if "tracking_ok" in t.extra])
        else None,
    }


#: How a success rate is written: with its 95 % Wilson interval (`hannes eval`'s results.md,
#: and "range" in docs/results.md) or with its counts (`hannes demo`'s summary).
RATE_STYLES = {
    "interval": "{rate:.0f} % [{low:.0f}, {high:.0f}]",
    "range": "{rate:.0f} % [{low:.0f}–{high:.0f}]",
    "count": "{rate:.0f} % ({successes}/{trials})",
}


def format_rate(entry: dict | None, style: str = "interval") -> str:
    """A success rate of the report's table (see `_cells`) in percent, "–" where none was tried."""
    if not entry or not entry["trials"]:
        return "–"
    low, high = entry["ci95"]
    return RATE_STYLES[style].format(
        rate=100 * entry["rate"],
        low=100 * low,
        high=100 * high,
        successes=entry["successes"],
        trials=entry["trials"],
    )


def _timing(outcomes: Sequence[TrialOutcome]) -> dict:
    timings = [o.timing for o in outcomes]
    interventions: dict[str, int] = {}
    for t in timings:
        for reason, n in t["interventions"].items():
            interventions[reason] = interventions.get(reason, 0) + n
    return {
        "inference_ms_median": float(np.median([t["inference_ms_median"] for t in timings])),
        "inference_ms_p99": float(np.max([t["inference_ms_p99"] for t in timings])),
        "control_rate_hz": float(np.mean([t["control_rate_hz"] for t in timings])),
        "interventions": interventions,
        "ends": {e: sum(o.end == e for o in outcomes) for e in sorted({o.end for o in outcomes})},
    }


def write_markdown(report: dict, path: Path) -> None:
    from .sim.env import WRIST_TOLERANCE_DEG

    scenarios, objects = report["scenarios"], report["objects"]
    table = report["table"]
    lines = [
        f"# Closed-loop evaluation: `{report['policy']}`",
        "",
        f"{report['trials_per_cell']} trials per object and scenario, seed {report['seed']}, "
        f"inference latency charged to the simulation: {report['latency']}. Cells: successes / "
        "trials, `sim_invalid` trials counted as failures; rates with 95 % Wilson intervals.",
        "",
        "| Object | " + " | ".join(scenarios) + " |",
        "|---|" + "---|" * len(scenarios),
    ]
    for o in objects:
        cells = [table["cells"][f"{o}/{s}"] for s in scenarios]
        lines.append(
            f"| {o} | " + " | ".join(f"{c['successes']}/{c['trials']}" for c in cells) + " |"
        )
    lines.append(
        "| **rate** | " + " | ".join(format_rate(table["scenarios"][s]) for s in scenarios) + " |"
    )
    lines += [
        f"| wrist right when closing (palm within {WRIST_TOLERANCE_DEG:.0f}° of the plan) | "
        + " | ".join(format_rate(table["wrist"][s]) for s in scenarios)
        + " |"
    ]
    if table.get("criterion"):
        lines += [
            "| paper's criterion (tracking + final wrist) | "
            + " | ".join(format_rate(table["criterion"][s]) for s in scenarios)
            + " |"
        ]
    timing = report["timing"]
    path_note = ""
    if report.get("inference"):
        chosen = report["inference"]
        path_note = f" on the {chosen['mode']} path"
        if chosen["fast_deviation_range_pct"] is not None:
            path_note += (
                f" (chosen: fast's accuracy check {chosen['fast_deviation_range_pct']:.2f} % of "
                "range, fast at 1 % or less)"
            )
    if report.get("action_steps"):
        path_note += f", executing {report['action_steps']} actions per chunk"
    lines += [
        "",
        f"Overall: {format_rate(table['overall'])} ({table['overall']['successes']}/"
        f"{table['overall']['trials']}); sim_invalid trials (failures above): "
        f"{table['sim_invalid']}.",
        *(
            f"- sim_invalid: {t['scenario']} {t['object_name']} #{t['index']}: {t['sim_invalid']}"
            for t in report["trials"]
            if t["sim_invalid"]
        ),
        "",
        f"Controller: inference{path_note} {timing['inference_ms_median']:.1f} ms median "
        f"(worst trial p99 {timing['inference_ms_p99']:.1f} ms), control rate "
        f"{timing['control_rate_hz']:.1f} Hz, trial ends {timing['ends']}, filter interventions "
        f"{timing['interventions'] or 'none'}.",
        "",
    ]
    path.write_text("\n".join(lines))


def write_csv(report: dict, path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["object", "scenario", "successes", "trials", "rate", "ci95_low", "ci95_high"]
        )
        for key, c in report["table"]["cells"].items():
            obj, scenario = key.split("/")
            writer.writerow([obj, scenario, c["successes"], c["trials"], c["rate"], *c["ci95"]])


def plot_heatmap(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios, objects = report["scenarios"], report["objects"]
    cells = report["table"]["cells"]
    rates = np.array(
        [
            [
                cells[f"{o}/{s}"]["rate"] if cells[f"{o}/{s}"]["trials"] else np.nan
                for s in scenarios
            ]
            for o in objects
        ]
    )
    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(scenarios), 0.8 + 0.38 * len(objects)))
    image = ax.imshow(rates, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    for i, o in enumerate(objects):
        for j, s in enumerate(scenarios):
            c = cells[f"{o}/{s}"]
            ax.text(j, i, f"{c['successes']}/{c['trials']}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(scenarios)), scenarios)
    ax.set_yticks(range(len(objects)), objects, fontsize=8)
    label = textwrap.fill(f"success: {policy_label(report['policy'])}", 60)  # fits the figure
    ax.set_title(f"{label}\n{report.get('machine', '')}", fontsize=8)
    fig.colorbar(image, ax=ax, fraction=0.05, label="success rate")
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def filmed_trials(trials: int, videos: int) -> list[int]:
    """The indices, in the report's trial order, of the trials `video_0`, `video_1`, ... film:
    spread evenly over the design."""
    return [int(i) for i in np.linspace(0, trials - 1, min(videos, trials)).astype(int)]


def evaluate(
    policy: str,
    scenarios: Sequence[str],
    objects: Sequence[str],
    trials: int,
    out: str | Path,
    *,
    workers: int = 1,
    seed: int = DEFAULT_SEED,
    latency: float | str | None = None,
    videos: int = 2,
    record: bool = True,
    progress: bool = True,
    objects_file: str | Path | None = None,
    inference: str | None = None,
    action_steps: int | None = None,
) -> dict:
    """Run the design (scenarios x objects x trials); write and return the report. `inference`:
    a checkpoint's path (fast, exact, eager; None: fast where its accuracy check passes);
    `action_steps`: a checkpoint's executed steps per chunk (None: its config's Ta)."""
    if trials < 1:
        raise HannesError("--trials must be at least 1")
    if workers < 1:
        raise HannesError("--workers must be at least 1")
    check_policy_spec(policy)
    chosen = resolve_checkpoint_inference(policy, inference)
    if action_steps is not None:
        if chosen is None:
            raise HannesError("--action-steps applies to a checkpoint's policy only")
        check_action_steps(_checkpoint_policy(policy).config, action_steps)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = out / "trials.zarr"
    if record and store.exists():
        raise HannesError(f"{store} exists: evaluate into a new --out folder")
    if record:
        TrialStore(store)  # created once here; workers add their trials
    jobs = [
        TrialJob(
            policy,
            s,
            o,
            k,
            seed,
            latency,
            str(store) if record else None,
            None,
            threads=1 if workers > 1 else 2,
            objects_file=str(objects_file) if objects_file else None,
            inference=chosen["mode"] if chosen else "exact",
            action_steps=action_steps,
        )
        for s in scenarios
        for o in objects
        for k in range(trials)
    ]
    for n, i in enumerate(filmed_trials(len(jobs), videos)):
        j = jobs[i]
        jobs[i] = TrialJob(
            **{**asdict(j), "video": str(out / f"video_{n}_{j.scenario}_{j.object_name}.mp4")}
        )
    from .sim.collect import ordered_map

    outcomes = []
    bar = tqdm(
        ordered_map(run_trial, jobs, workers),
        total=len(jobs),
        desc="eval",
        unit="trial",
        disable=not progress,
    )
    for outcome in bar:
        outcomes.append(outcome)
        bar.set_postfix(success=f"{sum(o.success for o in outcomes)}/{len(outcomes)}")
    report = {
        "policy": policy,
        "scenarios": list(scenarios),
        "objects": list(objects),
        "trials_per_cell": trials,
        "machine": machine_label(),
        "seed": seed,
        "latency": latency,
        "inference": chosen,
        "action_steps": action_steps,
        "table": _cells(outcomes, scenarios, objects),
        "timing": _timing(outcomes),
        "trials": [asdict(o) for o in outcomes],
    }
    (out / "results.json").write_text(json.dumps(report, indent=2, default=str))
    write_markdown(report, out / "results.md")
    write_csv(report, out / "results.csv")
    plot_heatmap(report, out / "success_heatmap.png")
    return report
