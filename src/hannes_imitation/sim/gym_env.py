"""The simulated grasp as a gymnasium environment (`HannesGrasp-v0`).

Observations are what the device gives (the 128x96 palm image and the two encoders) and the P/S
turn since the episode began, dead-reckoned from the P/S commands sent as the controller does
(`ps_turn_deg`, a policy's input with `ps_turn_input`: P/S has no encoder); actions are device
commands ([hand, F/E, P/S velocity] in device units), one step is one 20 Hz control tick.
The reward is 1 on the tick the grasp counts as a success, which also ends the episode; the 10 s
limit truncates it. Scenario and object are chosen per episode through `reset(options=...)` or
fixed at construction. The simulation (and its renderer) is built in `reset`, never in
`__init__`, so vectorized environments can start their workers safely.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np

from ..control.controller import WristTurnSum
from ..device import CAMERA, CONTROL_PERIOD_S, CONTROL_RATE_HZ, DOFS, ENCODED_DOFS
from ..tasks import SCENARIOS, SEEN_OBJECTS
from .env import EPISODE_SECONDS, GraspSim, Observation


class HannesGraspEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": CONTROL_RATE_HZ}

    def __init__(
        self,
        scenario: str | None = None,
        object_name: str | None = None,
        render_mode: str | None = None,
    ):
        self.scenario, self.object_name, self.render_mode = scenario, object_name, render_mode
        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, CAMERA.policy_shape, dtype=np.uint8),
                "encoders": gym.spaces.Box(
                    np.array([d.low for d in ENCODED_DOFS], np.float32) - 5,
                    np.array([d.high for d in ENCODED_DOFS], np.float32) + 5,
                    dtype=np.float32,
                ),
                "ps_turn_deg": gym.spaces.Box(-np.inf, np.inf, (1,), dtype=np.float32),
            }
        )
        self.action_space = gym.spaces.Box(
            np.array([d.low for d in DOFS], np.float32),
            np.array([d.high for d in DOFS], np.float32),
            dtype=np.float32,
        )
        self.max_episode_steps = round(EPISODE_SECONDS / CONTROL_PERIOD_S)
        self.sim: GraspSim | None = None
        self.wrist_turn = WristTurnSum()

    def _obs(self, observation: Observation) -> dict:
        encoders = np.clip(
            observation.encoders,
            self.observation_space["encoders"].low,
            self.observation_space["encoders"].high,
        ).astype(np.float32)
        turn = np.array([self.wrist_turn.at(self.sim.time)], np.float32)
        return {"image": observation.image, "encoders": encoders, "ps_turn_deg": turn}

    def _info(self) -> dict:
        status = self.sim.status
        return {
            "scenario": self.sim.scenario,
            "object": self.sim.object_name,
            "success": status.success,
            "sim_invalid": status.sim_invalid,
            "time": self.sim.time,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        scenario = options.get("scenario", self.scenario) or self.np_random.choice(SCENARIOS)
        obj = options.get("object", self.object_name) or self.np_random.choice(SEEN_OBJECTS)
        if self.sim is not None:
            self.sim.close()
        self.sim = GraspSim(str(scenario), str(obj), int(self.np_random.integers(2**31)))
        self.wrist_turn = WristTurnSum()
        return self._obs(self.sim.observe()), self._info()

    def step(self, action):
        was_success = self.sim.status.success
        # the controller's sum, of the command as the simulation clamps it to the bounds
        received = np.clip(action, self.action_space.low, self.action_space.high)
        self.wrist_turn.sent(self.sim.time, received)
        observation = self.sim.step(np.asarray(action, dtype=np.float64))
        success = self.sim.status.success and not was_success
        return (self._obs(observation), float(success), success, self.sim.done, self._info())

    def render(self):
        return self.sim.render("external", 640, 480) if self.sim else None

    def close(self):
        if self.sim is not None:
            self.sim.close()
            self.sim = None
