"""Simulation benchmark: expert success per scenario x object, physics and rendering speed.

Runs the scripted expert on N seeds per scenario x object (camera off: the expert is
privileged), then times physics steps, palm-camera frames and whole recorded episodes on one
core. Prints the figures and writes them as markdown (default benchmarks/results/sim.md).

    .venv/bin/python benchmarks/bench_sim.py [--seeds 10] [--objects seen] [--workers 2]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hannes_imitation.evaluate import evaluate
from hannes_imitation.frames import to_policy_frame
from hannes_imitation.sim.collect import episode_seed, run_demo
from hannes_imitation.sim.env import PHYSICS_STEPS_PER_TICK, GraspSim
from hannes_imitation.sim.expert import ScriptedExpert
from hannes_imitation.tasks import SCENARIOS, parse_objects


def expert_trial(job: tuple[str, str, int]) -> tuple[str, str, int, bool, str | None]:
    scenario, object_name, index = job
    sim = GraspSim(
        scenario, object_name, episode_seed(0, scenario, object_name, index), camera=False
    )
    expert = ScriptedExpert.for_trial(sim, sim.seed)
    while not sim.done and not sim.status.success:
        sim.step(expert.act(sim))
    return scenario, object_name, index, sim.status.success, sim.status.sim_invalid


def _frame_times(sim: GraspSim) -> list[float]:
    """Seconds per policy frame as the simulation produces it (render, camera, pipeline)."""
    for _ in range(20):
        sim.step(np.array([0.0, sim.fe_setpoint, 0.0]))
    times = []
    for _ in range(40):
        t0 = time.perf_counter()
        sim.observe()
        times.append(time.perf_counter() - t0)
    sim.close()
    return times


def _timed_naive_eval(record: bool, workers: int, trials_per_cell: int) -> tuple[float, float]:
    """Wall minutes of one `hannes eval` of naive on 2 objects x 3 scenarios, and the seconds
    its trials simulated."""
    with tempfile.TemporaryDirectory() as folder:
        t0 = time.perf_counter()
        report = evaluate(
            "naive",
            SCENARIOS,
            ("004_sugar_box", "035_power_drill"),
            trials_per_cell,
            folder,
            workers=workers,
            videos=0,
            record=record,
            progress=False,
        )
        minutes = (time.perf_counter() - t0) / 60
    return minutes, sum(t["timing"]["duration_s"] for t in report["trials"])


def _eval_speed(record: bool, workers: int = 2) -> dict[str, float]:
    """`hannes eval` as a user runs it (controller, safety filter): naive on trials that it
    fails, so that they run to the user's lift or the 10 s end. Not recording, naive's trials
    render no palm frames (it never looks); recording (the default of `hannes eval`) renders
    and stores them, as every trial of a policy that looks renders them.

    An evaluation pays once for its pool (workers importing, their first GL context), so a
    short one understates the trial rate of the hundreds of trials that `hannes reproduce`
    runs. Two evaluations, of 12 and 36 trials, give both: the rate of the 24 trials between
    them (ten-second trials per minute, the start cancelled out) and the start's cost."""
    short_min, short_s = _timed_naive_eval(record, workers, 2)
    long_min, long_s = _timed_naive_eval(record, workers, 6)
    rate = (long_s - short_s) / 10 / (long_min - short_min)
    short_rate = short_s / 10 / short_min
    frames = "palm frames rendered and stored" if record else "no palm frames"
    return {
        f"ten-second eval trials/min ({workers} workers, {frames})": rate,
        f"ten-second eval trials/min, 12 trials with the pool's start ({frames})": short_rate,
        f"eval start s ({workers} workers, {frames})": 60 * (short_min - short_s / 10 / rate),
    }


def _timings() -> dict[str, float]:
    sim = GraspSim("handover", "035_power_drill", 0, camera=False)
    expert = ScriptedExpert(sim, np.random.default_rng(1))
    t0 = time.perf_counter()
    ticks = 0
    while not sim.done:
        sim.step(expert.act(sim))
        ticks += 1
    physics_rate = ticks * PHYSICS_STEPS_PER_TICK / (time.perf_counter() - t0)
    raw_frames = []
    for _ in range(40):
        t0 = time.perf_counter()
        to_policy_frame(np.ascontiguousarray(sim.render()[::-1, ::-1, ::-1]))
        raw_frames.append(time.perf_counter() - t0)
    sim.close()
    frames = _frame_times(GraspSim("handover", "035_power_drill", 0))
    t0 = time.perf_counter()
    n = 3
    for k in range(n):
        run_demo("table", "013_apple", k)
    episode_s = (time.perf_counter() - t0) / n
    return {
        "physics steps/s": physics_rate,
        "policy palm frame ms (sim.observe)": 1000 * float(np.median(frames[5:])),
        "palm frame ms (640x480 render + pipeline)": 1000 * float(np.median(raw_frames[5:])),
        "recorded episode s": episode_s,
        "episodes/min/core": 60 / episode_s,
        **_eval_speed(record=False),
        **_eval_speed(record=True),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--objects", default="seen")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/results/sim.md")
    parser.add_argument("--timings-only", action="store_true", help="print the speed table only")
    args = parser.parse_args()
    if args.timings_only:
        for key, value in _timings().items():
            print(f"| {key} | {value:,.1f} |")
        return
    objects = parse_objects(args.objects)
    jobs = [(s, o, k) for s in SCENARIOS for o in objects for k in range(args.seeds)]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(
            tqdm(
                pool.map(expert_trial, jobs, chunksize=4),
                total=len(jobs),
                desc="expert",
                unit="trial",
            )
        )
    table = defaultdict(list)
    invalid = []
    for scenario, obj, index, success, sim_invalid in results:
        if sim_invalid:
            invalid.append(f"{scenario}/{obj}/{index}: {sim_invalid}")
        table[(scenario, obj)].append(success and not sim_invalid)
    lines = [
        f"# Simulation benchmark ({platform.processor() or platform.machine()}, "
        f"{time.strftime('%Y-%m-%d')})",
        "",
        f"Scripted expert, {args.seeds} seeds per scenario x object; trials flagged "
        "`sim_invalid` count as failures.",
        "",
        "| object | " + " | ".join(SCENARIOS) + " |",
        "|---|" + "---|" * len(SCENARIOS),
    ]
    for obj in objects:
        cells = [f"{sum(table[(s, obj)])}/{len(table[(s, obj)])}" for s in SCENARIOS]
        lines.append(f"| {obj} | " + " | ".join(cells) + " |")
    rates = []
    for s in SCENARIOS:
        ok = [x for o in objects for x in table[(s, o)]]
        rates.append(f"**{100 * np.mean(ok):.1f} %** ({sum(ok)}/{len(ok)})")
    lines.append("| all | " + " | ".join(rates) + " |")
    lines += ["", f"sim_invalid: {len(invalid)} of {len(jobs)} trials"]
    lines += [f"- {line}" for line in invalid]
    timings = _timings()
    lines += ["", "| speed (one core) | value |", "|---|---|"]
    lines += [f"| {k} | {v:,.1f} |" for k, v in timings.items()]
    text = "\n".join(lines) + "\n"
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
