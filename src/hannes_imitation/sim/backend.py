"""A simulated grasp trial behind the control runtime's protocols: prosthesis, camera, clock.

The clock is the simulation's: waiting until a time steps the physics there with the command
last sent, so the controller runs deterministic and as fast as the machine allows. The simulated
user also gives what a person gives the real hand: the grasp trigger (the paper's EMG event, when
the forearm is at grasp distance) and, for policies that drive only the wrist, the closing of
the hand once the forearm has arrived.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..control.controller import HAND_INDEX, UserInput
from ..control.interfaces import ActionChunk, Frame, PolicyObservation, Prosthesis, ProsthesisState
from ..control.safety import PS_INDEX
from ..control.session import Device, EnterEachTrial
from ..control.teleop import KeyEvent, ScriptedKeys
from ..device import CAMERA, DOFS, HAND, TELEOP_KEYS, TRIAL_START_KEY, KeyAction
from ..errors import HannesError
from ..tasks import STORED_SCENARIO
from .collect import episode_seed
from .env import TAIL_AFTER_SUCCESS_S, GraspSim, SuccessTail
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
    """The palm camera. A simulation built without its camera gives black frames, as a covered
    lens would: for trials of policies that never look (the expert, naive), rendering would be
    most of the trial's time for nothing, and their outcomes do not depend on it."""

    def __init__(self, world: SimWorld):
        self.world = world
        self._covered = np.zeros(CAMERA.policy_shape, np.uint8)

    def read(self) -> Frame:
        obs = self.world.observation
        return Frame(obs.time, self._covered if obs.image is None else obs.image, obs.raw_frame)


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


def trial_scene(scenario: str, object_name: str, base_seed: int, index: int, **options) -> GraspSim:
    """The scene of trial `index` of an object in a scenario, drawn from the trial's seed;
    `options` go to `GraspSim` (raw_frames, objects)."""
    seed = episode_seed(base_seed, scenario, object_name, index)
    return GraspSim(scenario, object_name, seed, **options)


class SimTrial:
    """What the controller runs a simulated trial on: the world and the prosthesis, camera and
    clock on it, the simulated user, and when the trial ends beyond the time limit (the physics
    went wrong; `end_after_success_s` after the success; `lift_observed_s` into a lift that
    lifted nothing). `hannes eval` makes one a trial; the simulated device makes one a session
    and loads each trial's scene into it."""

    def __init__(
        self,
        sim: GraspSim,
        *,
        end_after_success_s: float | None = None,
        lift_observed_s: float | None = None,
    ):
        self.world = SimWorld(sim)
        self.prosthesis = SimProsthesis(self.world)
        self.camera = SimCamera(self.world)
        self.clock = SimClock(self.world)
        self.end_after_success_s, self.lift_observed_s = end_after_success_s, lift_observed_s
        self.success = self._success_tail()

    def _success_tail(self) -> SuccessTail | None:
        if self.end_after_success_s is None:
            return None
        return SuccessTail(self.end_after_success_s)

    @property
    def sim(self) -> GraspSim:
        return self.world.sim

    def load(self, sim: GraspSim) -> None:
        """The next trial: its scene replaces (and closes) the current one."""
        self.world.sim.close()
        self.world.load(sim)
        self.success = self._success_tail()

    def user(self, closes_hand: bool) -> SimulatedUserInput:
        """The simulated user of one trial (it closes the hand for wrist-only policies)."""
        return SimulatedUserInput(self.world, closes_hand=closes_hand)

    def should_end(self) -> str | None:
        sim = self.sim
        if sim.status.sim_invalid:
            return "sim_invalid"
        if self.success is not None and self.success.over(sim):
            return "success"
        if (
            self.lift_observed_s is not None
            and sim.user.lifting
            and sim.time - sim.user.lift_started > self.lift_observed_s
        ):
            return "lifted without the object"
        return None


class ExpertKeys:
    """The scripted expert playing the keyboard: its commands turned into the key presses and
    releases that produce them (Enter starts each trial and stops it after success)."""

    def __init__(self, world: SimWorld, tail_s: float = TAIL_AFTER_SUCCESS_S):
        self.world, self.tail_s = world, tail_s
        self._started = False
        self._expert = None
        self._held: str | None = None
        self._success: SuccessTail | None = None
        self._stop_sent = False

    def new_trial(self) -> None:
        sim = self.world.sim
        self._expert = ScriptedExpert.for_trial(sim, sim.seed)
        self._started, self._held = False, None
        self._success, self._stop_sent = SuccessTail(self.tail_s), False
        self._last = np.array([sim.hand_setpoint, sim.fe_setpoint, 0.0])

    def poll(self, now: float) -> list[KeyEvent]:
        if not self._started:
            self._started = True
            return [KeyEvent(now, TRIAL_START_KEY, True)]
        sim = self.world.sim
        if not self._stop_sent and self._success.over(sim, now):
            self._stop_sent = True  # press once
            return [KeyEvent(now, TRIAL_START_KEY, True)]
        command = self._expert.act(sim)
        events = []
        for i, dof in enumerate(DOFS):
            for key, binding in TELEOP_KEYS.items():
                if binding.dof is not dof:
                    continue
                if binding.action is KeyAction.STEP:
                    presses = round((command[i] - self._last[i]) / binding.value)
                    events += [KeyEvent(now, key, True)] * max(presses, 0)
        wanted = next(
            (
                k
                for k, b in TELEOP_KEYS.items()
                if b.action is KeyAction.HOLD_VELOCITY and b.value == command[PS_INDEX]
            ),
            None,
        )
        if wanted != self._held:
            if self._held:
                events.append(KeyEvent(now, self._held, False))
            if wanted:
                events.append(KeyEvent(now, wanted, True))
            self._held = wanted
        self._last = command
        return events


class ExpertPolicy:
    """The scripted expert behind the policy protocol: privileged (it reads the simulation's
    true state), so closed-loop runs of it show what the controller and filter cost.
    `wrong_wrist` turns it into the wrong-wrist baseline: the same person, the opposite preset."""

    obs_steps = 1
    obs_stride = 1
    action_steps = 1
    controls_hand = True

    def __init__(self, sim: GraspSim, seed: int, *, wrong_wrist: bool = False):
        self.sim, self.seed = sim, seed
        self.plan = opposite_preset(sim.plan, sim.scene) if wrong_wrist else sim.plan
        self.reset()

    def reset(self) -> None:
        self.expert = ScriptedExpert.for_trial(self.sim, self.seed, self.plan)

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

    def scene(k: int) -> GraspSim:
        return trial_scene(scenario, objects[k % len(objects)], seed, k, raw_frames=raw_frames)

    trial = SimTrial(scene(0), end_after_success_s=end_after_success_s)
    if keys == "expert":
        source = ExpertKeys(trial.world)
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
            trial.load(scene(k))
        source.new_trial()
        sim = trial.sim
        return {
            "scenario": STORED_SCENARIO[scenario],
            "object": sim.object_name,
            "seed": sim.seed,
            "index": k,
            "source": "sim",
        }

    return Device(
        prosthesis=trial.prosthesis,
        camera=trial.camera,
        clock=trial.clock,
        keys=source,
        next_trial=next_trial,
        user=lambda: trial.user(closes_hand),
        should_end=trial.should_end,
        close=lambda: trial.sim.close(),
        simulated=True,
    )


class NaivePolicy:
    """The naive baseline: no wrist motion, the hand closed by the user at grasp distance (the
    simulated user's closing rule). How much the wrist control matters shows against it."""

    obs_steps = 1
    obs_stride = 1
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
    obs_stride = 1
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
