"""`hannes sim collect`: expert demonstrations in the simulation, written as a dataset store.

Each demonstration is one expert trial: the store gets, per control tick, the palm image and
encoders the device would give and the command the expert sent on seeing them (the authors'
pairing: the reference at the same step as the newest observation). A demo ends half a second
after the grasp succeeded, or at the 10 s limit. Episode seeds depend only on (base seed,
scenario, object, index), so any selection of the design reproduces the same demos. Workers run
trials in parallel; the main process appends finished demos to the store in design order; the
store appears at its path only when the collection is complete. With `perturb_wrist` or
`perturb_hand` > 0 that share of the demos disturbs the wrist, or keeps the hand open, for a
moment while recording the expert's commands (`perturbation.py`). With `object_hue_jitter` > 0
every demo's object wears its colours turned by a random share of the hue circle (drawn per
demo, up to that many turns either way), so that its colour no longer tells the grasp. With
`height_swap` > 0 that share of the demos of flat-bottomed objects gets the object stretched or
squashed across the side-grasp height (`height_swap.py`), so that its height, not what it is,
tells the grasp. With `turn_lead_s` > 0 the expert turns P/S only about that long before the
user's arrival, where the palm camera shows which way (`expert.py`). With `late_turn` > 0 that
share of the demos has P/S driven off its plan just before the arrival, and the expert closes
only once the wrist is back on plan, so the store shows a late turn finished before closing.
With `hand_creep` > 0 that share of the demos has the hand pushed a few units closed for a moment
of the approach, so the store shows the expert's open hand where the encoder reads partly closed.
With `turn_stall` > 0 that share of the demos has P/S held still just after the expert starts its
turn, so the store shows a wrist stopped short of its plan and the expert turning on.
"""

from __future__ import annotations

import functools
import multiprocessing
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..data.raw import RawDemoWriter
from ..data.schema import GRAVITY_KEY
from ..data.store import building_store
from ..device import DOFS, ENCODED_DOFS
from ..errors import HannesError
from ..tasks import STORED_SCENARIO
from .env import CONTROL_PERIOD_S, GraspSim, SuccessTail
from .expert import ScriptedExpert
from .height_swap import draw_swap_height, stretched
from .objects import ObjectSpec, get_object, load_objects_file
from .perturbation import (
    Disturbance,
    HandCreep,
    HandDelay,
    LateWristTurn,
    TurnStall,
    WristPerturbation,
    executed,
)

HAND_PACKET_LAG_S = 0.004  # raw recordings: the hand packet arrives slightly before the frame
MAX_TURN_LEAD_S = 5.0  # a longer lead is the turn at the reaction time for every approach


def episode_seed(base_seed: int, scenario: str, object_name: str, index: int) -> int:
    return zlib.crc32(f"{base_seed}/{scenario}/{object_name}/{index}".encode())


@dataclass
class Demo:
    scenario: str
    object_name: str
    index: int
    seed: int
    success: bool
    sim_invalid: str | None
    images: np.ndarray  # (T, 96, 128, 3)
    encoders: np.ndarray  # (T, 2)
    actions: np.ndarray  # (T, 3)
    raw_frames: list[np.ndarray] | None = None
    distance_to_grasp_m: np.ndarray | None = None  # (T,) privileged, for offline analysis
    camera_gravity: np.ndarray | None = None  # (T, 3) privileged, an auxiliary training target
    perturbations: tuple[Disturbance, ...] = ()
    object_hue: float = 0.0  # turns of the hue circle the object's colours were given
    object_height_m: float | None = None  # the height a height swap gave the object
    ps_turn_from_s: float | None = None  # when a looking expert let itself turn P/S

    def label(self) -> dict:
        label = {
            "scenario": STORED_SCENARIO[self.scenario],
            "object": self.object_name,
            "seed": self.seed,
            "index": self.index,
            "success": self.success,
            "source": "sim",
        }
        for perturbation in self.perturbations:
            label[perturbation.LABEL] = perturbation.label()
        if self.object_hue:
            label["object_hue"] = round(self.object_hue, 6)
        if self.object_height_m is not None:
            label["object_height_m"] = round(self.object_height_m, 4)
        if self.ps_turn_from_s is not None:
            label["ps_turn_from_s"] = round(self.ps_turn_from_s, 3)
        return label

    def episode(self) -> dict[str, np.ndarray]:
        episode = {"image_in_hand": self.images}
        episode.update({d.action_key: self.actions[:, i] for i, d in enumerate(DOFS)})
        episode.update({d.encoder_key: self.encoders[:, i] for i, d in enumerate(ENCODED_DOFS)})
        if self.camera_gravity is not None:
            episode[GRAVITY_KEY] = self.camera_gravity
        return episode


@functools.cache
def file_objects(path: str | None) -> dict[str, ObjectSpec]:
    """User objects of an objects file, loaded once per process."""
    return load_objects_file(path) if path else {}


def run_demo(
    scenario: str,
    object_name: str,
    index: int,
    base_seed: int = 0,
    raw: bool = False,
    objects_file: str | None = None,
    perturb_wrist: float = 0.0,
    perturb_hand: float = 0.0,
    object_hue_jitter: float = 0.0,
    height_swap: float = 0.0,
    turn_lead_s: float = 0.0,
    late_turn: float = 0.0,
    hand_creep: float = 0.0,
    turn_stall: float = 0.0,
) -> Demo:
    """One expert demonstration, recorded at the control rate. With probability `perturb_wrist`
    the wrist is disturbed once, with probability `perturb_hand` the hand is kept open for a
    while after the expert closes it; the store keeps the expert's commands. The draws come
    from seed + 3, the wrist's first, so demos drawn unperturbed stay those of no perturbation
    and a wrist-only collection stays the same when the hand's share is added. The object's hue
    turn comes from seed + 5 and the height swap from seed + 6, so the scene, the expert and the
    perturbations are those of the demo with its own object (the plan follows its height).
    With probability `late_turn` P/S is also disturbed just before the arrival (from seed + 7),
    and with `late_turn` > 0 the expert closes only once its wrist is back on plan. With
    probability `hand_creep` the hand is pushed partly closed during the approach (from
    seed + 8), and with probability `turn_stall` P/S is held still just after the expert may
    start its turn (from seed + 9)."""
    seed = episode_seed(base_seed, scenario, object_name, index)
    hue = np.random.default_rng(seed + 5).uniform(-1, 1) * object_hue_jitter
    objects = file_objects(objects_file)
    obj = get_object(object_name, objects)
    height = draw_swap_height(obj, np.random.default_rng(seed + 6), height_swap)
    if height is not None:
        objects = {**objects, object_name: stretched(obj, height)}
    sim = GraspSim(
        scenario,
        object_name,
        seed,
        raw_frames=raw,
        objects=objects,
        object_hue=hue,
    )
    expert = ScriptedExpert.for_trial(
        sim, seed, turn_lead_s=turn_lead_s, waits_for_wrist=late_turn > 0
    )
    perturbations = []
    rng = np.random.default_rng(seed + 3)
    arrival_s = sim.user.arrival_time
    ps_plan_deg = np.degrees(expert.plan.ps_rad)
    if perturb_wrist > 0 and rng.random() < perturb_wrist:
        perturbations.append(WristPerturbation.draw(rng, expert.reaction_s, arrival_s, ps_plan_deg))
    if perturb_hand > 0 and rng.random() < perturb_hand:
        perturbations.append(HandDelay.draw(rng, arrival_s))
    late_rng = np.random.default_rng(seed + 7)
    if late_turn > 0 and late_rng.random() < late_turn:
        perturbations.append(LateWristTurn.draw(late_rng, arrival_s, ps_plan_deg))
    creep_rng = np.random.default_rng(seed + 8)
    if hand_creep > 0 and creep_rng.random() < hand_creep:
        perturbations.append(HandCreep.draw(creep_rng, expert.reaction_s, arrival_s))
    stall_rng = np.random.default_rng(seed + 9)
    if turn_stall > 0 and stall_rng.random() < turn_stall:
        perturbations.append(TurnStall.draw(stall_rng, expert.turn_from_s))
    images, encoders, actions, raw_frames, distances, gravity = [], [], [], [], [], []
    observation = sim.observe()
    tail = SuccessTail()
    try:
        while not sim.done:
            command = expert.act(sim)
            images.append(observation.image)
            encoders.append(observation.encoders)
            actions.append(command)
            distances.append(sim.distance_to_grasp_m())
            gravity.append(sim.camera_gravity())
            if raw:
                raw_frames.append(observation.raw_frame)
            observation = sim.step(executed(perturbations, sim.time, command))
            if tail.over(sim):
                break
    finally:
        sim.close()
    return Demo(
        scenario,
        object_name,
        index,
        seed,
        sim.status.success,
        sim.status.sim_invalid,
        np.stack(images),
        np.stack(encoders),
        np.stack(actions),
        raw_frames if raw else None,
        np.array(distances),
        np.stack(gravity),
        tuple(perturbations),
        hue,
        height,
        expert.turn_from_s if turn_lead_s > 0 else None,
    )


def _run_job(job: tuple) -> Demo:
    return run_demo(*job)


def write_raw_demo(demo: Demo, path: Path) -> None:
    """The demo in the authors' raw layout (frames upside down, BGR), as a recorder writes it."""
    times = np.arange(len(demo.actions)) * CONTROL_PERIOD_S
    with RawDemoWriter(path, demo.label()) as writer:
        writer.add_states(
            times - HAND_PACKET_LAG_S,
            {d.name: demo.actions[:, i] for i, d in enumerate(DOFS)},
            {d.name: demo.encoders[:, i] for i, d in enumerate(ENCODED_DOFS)},
        )
        for t, frame in zip(times, demo.raw_frames, strict=True):
            writer.add_frames(t, frame)


def ordered_map(function: Callable, jobs: Sequence, workers: int) -> Iterator:
    """`function` over jobs, in worker processes when `workers` > 1, results in job order."""
    if workers <= 1:
        yield from map(function, jobs)
        return
    # forkserver: the renderer's EGL context does not survive a fork
    context = multiprocessing.get_context("forkserver")
    with context.Pool(workers) as pool:
        yield from pool.imap(function, jobs)


def demos(jobs: Sequence[tuple], workers: int) -> Iterator[Demo]:
    """Run jobs, in parallel when `workers` > 1, yielding demos in job order."""
    yield from ordered_map(_run_job, jobs, workers)


def collect(
    scenarios: Sequence[str],
    objects: Sequence[str],
    episodes_per_object: int,
    out: str | Path,
    *,
    workers: int = 1,
    seed: int = 0,
    raw_dir: str | Path | None = None,
    keep_failures: bool = False,
    overwrite: bool = False,
    objects_file: str | Path | None = None,
    perturb_wrist: float = 0.0,
    perturb_hand: float = 0.0,
    object_hue_jitter: float = 0.0,
    height_swap: float = 0.0,
    turn_lead_s: float = 0.0,
    late_turn: float = 0.0,
    hand_creep: float = 0.0,
    turn_stall: float = 0.0,
    progress: bool = True,
) -> dict:
    """Collect the design scenarios x objects x episodes into a new store; returns a summary."""
    if episodes_per_object < 1:
        raise HannesError("--episodes-per-object must be at least 1")
    for option, share in (
        ("--perturb-wrist", perturb_wrist),
        ("--perturb-hand", perturb_hand),
        ("--height-swap", height_swap),
        ("--late-turn", late_turn),
        ("--hand-creep", hand_creep),
        ("--turn-stall", turn_stall),
    ):
        if not 0.0 <= share <= 1.0:
            raise HannesError(f"{option} is a share of the demos, 0..1, got {share}")
    if not 0.0 <= object_hue_jitter <= 0.5:
        raise HannesError(
            f"--object-hue-jitter is turns of the hue circle, 0..0.5, got {object_hue_jitter}"
        )
    if not 0.0 <= turn_lead_s <= MAX_TURN_LEAD_S:
        raise HannesError(
            f"--turn-lead is seconds before the user's arrival, 0..{MAX_TURN_LEAD_S:g}, "
            f"got {turn_lead_s}"
        )
    out = Path(out)
    raw_dir = Path(raw_dir) if raw_dir else None
    objects_file = str(objects_file) if objects_file else None
    jobs = [
        (
            s,
            o,
            k,
            seed,
            raw_dir is not None,
            objects_file,
            perturb_wrist,
            perturb_hand,
            object_hue_jitter,
            height_swap,
            turn_lead_s,
            late_turn,
            hand_creep,
            turn_stall,
        )
        for s in scenarios
        for o in objects
        for k in range(episodes_per_object)
    ]
    summary = {"trials": len(jobs), "kept": 0, "failed": [], "sim_invalid": []}
    with building_store(out, overwrite=overwrite) as writer:
        bar = tqdm(
            demos(jobs, workers), total=len(jobs), desc="collect", unit="demo", disable=not progress
        )
        for demo in bar:
            name = f"{demo.scenario}/{demo.object_name}/{demo.index}"
            if demo.sim_invalid:
                summary["sim_invalid"].append(f"{name}: {demo.sim_invalid}")
            elif not demo.success:
                summary["failed"].append(name)
            if (demo.success and not demo.sim_invalid) or keep_failures:
                writer.append(demo.episode(), demo.label())
                summary["kept"] += 1
                if raw_dir is not None:
                    raw_dir.mkdir(parents=True, exist_ok=True)
                    stem = f"{demo.scenario}_{demo.object_name}_{demo.index:03d}.zarr"
                    write_raw_demo(demo, raw_dir / stem)
            bar.set_postfix(kept=summary["kept"])
    return summary
