"""A simulated grasp trial behind the control runtime's protocols: prosthesis, camera, clock.

The clock is the simulation's: waiting until a time steps the physics there with the command
last sent, so the controller runs deterministic and as fast as the machine allows. The simulated
user also gives what a person gives the real hand: the grasp trigger (the paper's EMG event, when
the forearm is at grasp distance) and, for policies that drive only the wrist, the closing of
the hand once the forearm has arrived.
"""

from __future__ import annotations

import numpy as np

from ..control.controller import HAND_INDEX, UserInput
from ..control.interfaces import ActionChunk, Frame, PolicyObservation, Prosthesis, ProsthesisState
from ..control.safety import PS_INDEX
from ..device import HAND
from .env import GraspSim
from .expert import CLOSE_DISTANCE_M, STEP_UNITS, ScriptedExpert

TRIGGER_DISTANCE_M = 0.08  # the user signals "grasp" this far from the grasp pose


class SimWorld:
    """One `GraspSim` trial and the command latched into it between ticks."""

    def __init__(self, sim: GraspSim):
        self.sim = sim
        self.observation = sim.observe()
        self.command = np.array([sim.hand_setpoint, sim.fe_setpoint, 0.0])
        self.connected = False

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
        self.sim = world.sim
        self.closes_hand = closes_hand
        self.closing = False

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
    true state), so closed-loop runs of it show what the controller and filter cost."""

    obs_steps = 1
    action_steps = 1
    controls_hand = True

    def __init__(self, sim: GraspSim, seed: int):
        self.sim, self.seed = sim, seed
        self.reset()

    def reset(self) -> None:
        self.expert = ScriptedExpert(self.sim, np.random.default_rng(self.seed + 1))

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        return ActionChunk(self.expert.act(self.sim)[None], observation.time)
