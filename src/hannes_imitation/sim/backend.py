"""A simulated grasp trial behind the control runtime's protocols: prosthesis, camera, clock.

The clock is the simulation's: waiting until a time steps the physics there with the command
last sent, so the controller runs deterministic and as fast as the machine allows. The simulated
user also gives what a person gives the real hand: the grasp trigger (the paper's EMG event, when
the forearm is at grasp distance) and, for policies that drive only the wrist, the closing of
the hand once the forearm has arrived.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..control.controller import HAND_INDEX, UserInput
from ..control.interfaces import ActionChunk, Frame, PolicyObservation, Prosthesis, ProsthesisState
from ..control.safety import PS_INDEX
from ..device import DOFS, HAND
from .env import GraspSim
from .expert import CLOSE_DISTANCE_M, STEP_UNITS, ScriptedExpert
from .grasp import opposite_preset

TRIGGER_DISTANCE_M = 0.08  # the user signals "grasp" this far from the grasp pose


class SimWorld:
    """One `GraspSim` trial and the command latched into it between ticks."""

    def __init__(self, sim: GraspSim):
        self.connected = False
        self.load(sim)

    def load(self, sim: GraspSim) -> None:
        """Start a new trial (a new scene) behind the same prosthesis, camera and clock."""
        self.sim = sim
        self.observation = sim.observe()
        self.command = np.array([sim.hand_setpoint, sim.fe_setpoint, 0.0])

    def advance(self) -> None:
        self.observation = self.sim.step(self.command)


class SimProsthesis(Prosthesis):
    def __init__(self, world: SimWorld):
        self.world = world

    def connect(self) -> None:
        self.world.connected = True

    def read(self) -> ProsthesisState:
        obs = self.world.observation
        return ProsthesisState(obs.time, obs.encoders.copy())

    def send(self, command: np.ndarray) -> None:
        self.world.command = np.asarray(command, dtype=float).copy()

    def stop(self) -> None:
        self.world.command[PS_INDEX] = 0.0  # positions held where they were sent

    def disconnect(self) -> None:
        self.world.connected = False


class SimCamera:
    def __init__(self, world: SimWorld):
        self.world = world

    def read(self) -> Frame:
        obs = self.world.observation
        if obs.image is None:
            raise RuntimeError("the simulation was built without its camera")
        return Frame(obs.time, obs.image, obs.raw_frame)


class SimClock:
    def __init__(self, world: SimWorld):
        self.world = world

    def now(self) -> float:
        return self.world.sim.time

    def sleep_until(self, t: float) -> None:
        while self.world.sim.time < t - 1e-9:
            self.world.advance()


class SimulatedUserInput(UserInput):
    """The simulated user's trigger, and the hand closing for wrist-only policies."""

    def __init__(self, world: SimWorld, closes_hand: bool):
        self.world = world
        self.closes_hand = closes_hand
        self.closing = False

    @property
    def sim(self) -> GraspSim:
        return self.world.sim

    def _distance(self) -> float:
        return float(np.linalg.norm(self.sim.palm_centre - self.sim.plan.palm_target))

    def trigger(self, now: float) -> bool:
        return self._distance() < TRIGGER_DISTANCE_M

    def overrides(self, now: float, last_command: np.ndarray) -> dict[int, float]:
        if not self.closes_hand:
            return {}
        arrived = now >= self.sim.user.arrival_time - 0.1
        self.closing = self.closing or arrived or self._distance() < CLOSE_DISTANCE_M
        hand = last_command[HAND_INDEX] + (STEP_UNITS if self.closing else 0.0)
        return {HAND_INDEX: float(min(hand, HAND.high))}


class ExpertPolicy:
    """The scripted expert behind the policy protocol: privileged (it reads the simulation's
    true state), so closed-loop runs of it show what the controller and filter cost.
    `wrong_wrist` turns it into the wrong-wrist baseline: the same person, the opposite preset."""

    obs_steps = 1
    action_steps = 1
    controls_hand = True

    def __init__(self, sim: GraspSim, seed: int, *, wrong_wrist: bool = False):
        self.sim, self.seed = sim, seed
        self.plan = opposite_preset(sim.plan, sim.scene) if wrong_wrist else sim.plan
        self.reset()

    def reset(self) -> None:
        self.expert = ScriptedExpert(self.sim, np.random.default_rng(self.seed + 1), self.plan)

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        return ActionChunk.held(self.expert.act(self.sim), observation.time)


def sim_device(
    scenario: str,
    objects: list[str],
    seed: int,
    keys: str,
    *,
    raw_frames: bool = False,
    closes_hand: bool = False,
    end_after_success_s: float | None = None,
):
    """A session `Device` in the simulation: trial k is a new scene of objects[k % n]; keys are
    "expert" (the scripted expert at the keyboard), "enter" (Enter once per trial) or a JSON
    file of [time, key, pressed] events replayed in every trial (times from the trial start)."""
    import json

    from ..control.session import Device, EnterEachTrial, ExpertKeys
    from ..control.teleop import ScriptedKeys
    from ..errors import HannesError
    from ..tasks import STORED_SCENARIO
    from .collect import episode_seed

    def build(k: int) -> GraspSim:
        name = objects[k % len(objects)]
        return GraspSim(
            scenario, name, episode_seed(seed, scenario, name, k), raw_frames=raw_frames
        )

    world = SimWorld(build(0))
    if keys == "expert":
        source = ExpertKeys(world)
    elif keys == "enter":
        source = EnterEachTrial()
    else:
        try:
            events = [tuple(e) for e in json.loads(Path(keys).read_text())]
            source = ScriptedKeys(events)
        except (OSError, ValueError, TypeError) as exc:
            raise HannesError(
                f"--keys {keys}: not a JSON list of [time, key, pressed] events ({exc})"
            ) from exc

    def next_trial(k: int) -> dict:
        if k:
            world.sim.close()
            world.load(build(k))
        source.new_trial()
        sim = world.sim
        return {
            "scenario": STORED_SCENARIO[scenario],
            "object": sim.object_name,
            "seed": sim.seed,
            "index": k,
            "source": "sim",
        }

    success_at: list[float] = []

    def should_end() -> str | None:
        sim = world.sim
        if sim.status.sim_invalid:
            return "sim_invalid"
        if end_after_success_s is None:
            return None
        if not sim.status.success:
            success_at.clear()
        elif not success_at:
            success_at.append(sim.time)
        elif sim.time - success_at[0] >= end_after_success_s:
            return "success"
        return None

    return Device(
        prosthesis=SimProsthesis(world),
        camera=SimCamera(world),
        clock=SimClock(world),
        keys=source,
        next_trial=next_trial,
        user=lambda: SimulatedUserInput(world, closes_hand=closes_hand),
        should_end=should_end,
        close=lambda: world.sim.close(),
        simulated=True,
    )


class NaivePolicy:
    """The naive baseline: no wrist motion, the hand closed by the user at grasp distance (the
    simulated user's closing rule). How much the wrist control matters shows against it."""

    obs_steps = 1
    action_steps = 1
    controls_hand = False

    def reset(self) -> None:
        self.wrist: np.ndarray | None = None

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        if self.wrist is None:
            self.wrist = observation.encoders[-1].copy()
        return ActionChunk.held(np.array([self.wrist[0], self.wrist[1], 0.0]), observation.time)


class RandomPolicy:
    """Uniformly random commands within the device bounds, a new one every tick: the baseline
    that knows nothing, and the stress test of the physics (every command it sends has been
    through the safety filter, so the simulation must hold for all of them)."""

    obs_steps = 1
    action_steps = 1
    controls_hand = True

    def __init__(self, seed: int):
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed + 2)

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        action = [self.rng.uniform(d.low, d.high) for d in DOFS]
        return ActionChunk.held(np.array(action), observation.time)
