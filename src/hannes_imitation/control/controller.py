"""The receding-horizon controller: one loop for the simulation and the real hand.

Every tick (20 Hz on the controller's clock) it reads the newest camera frame and encoder packet,
keeps the last To frames (`obs_stride` ticks apart) each paired with the encoder reading nearest
in time to it (not two consecutive encoder packets, the authors' mismatch) and with the P/S turn
dead-reckoned from the commands sent by then (`WristTurnSum`), asks the policy for a
chunk when the current one has run Ta actions (earlier by the expected inference time, so the
next chunk arrives when it is needed), takes the chunk's action scheduled for now (late actions
are skipped), lets the user's keys win, and sends the result through the safety filter. Stale
sensors, a late inference, a failing policy, a lost link or Ctrl-C stop wrist rotation;
`prosthesis.stop()` runs on every way out of a trial.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..data.align import nearest_indices
from ..device import CONTROL_PERIOD_S, DOFS, HAND, WRIST_PS, wrist_ps_turn_deg
from .inference import InlineInference, Plan, PolicyFailed, Result, ThreadedInference, lead_ticks
from .interfaces import Camera, Clock, Frame, LinkLost, Policy, PolicyObservation, Prosthesis
from .safety import SafetyFilter, SafetyLimits, sensor_faults

STATE_HISTORY = 64  # encoder packets kept for alignment (> To frames' worth at any packet rate)
HAND_INDEX = DOFS.index(HAND)
PS_INDEX = DOFS.index(WRIST_PS)


class WristTurnSum:
    """The P/S turn since the trial began, dead-reckoned from the commands sent (P/S has no
    encoder): each velocity runs from when it was sent until the next command. A stalled
    sensor or policy makes the safety filter send 0, so the sum stops with the wrist."""

    def __init__(self):
        self.turned_deg, self.velocity, self.since = 0.0, 0.0, None

    def at(self, time_s: float) -> float:
        """Degrees turned by `time_s` (not before the last command's time)."""
        if self.since is None:
            return self.turned_deg
        return self.turned_deg + wrist_ps_turn_deg(self.velocity, max(0.0, time_s - self.since))

    def sent(self, time_s: float, command: np.ndarray) -> None:
        self.turned_deg = self.at(time_s)
        self.velocity, self.since = float(command[PS_INDEX]), time_s


class ObservationHistory:
    """The frames of the last (To-1) x stride + 1 ticks, one per tick, of which an observation
    takes To, `obs_stride` apart and ending at the newest; and recent encoder packets to pair
    them with; each frame paired with the P/S turn summed by its time."""

    def __init__(self, obs_steps: int, obs_stride: int = 1):
        self.obs_steps, self.obs_stride = obs_steps, obs_stride
        self.frames: deque[Frame] = deque(maxlen=(obs_steps - 1) * obs_stride + 1)
        self.frame_turns: deque[float] = deque(maxlen=self.frames.maxlen)
        self.wrist_turn = WristTurnSum()
        self.state_times: deque[float] = deque(maxlen=STATE_HISTORY)
        self.state_values: deque[np.ndarray] = deque(maxlen=STATE_HISTORY)
        self.out_of_order = 0

    @property
    def frame_time(self) -> float | None:
        return self.frames[-1].time if self.frames else None

    @property
    def state_time(self) -> float | None:
        return self.state_times[-1] if self.state_times else None

    def add_frame(self, frame: Frame) -> bool:
        """Keep a newer frame; the same frame again is ignored, an older one counted."""
        if self.frames and frame.time <= self.frames[-1].time:
            self.out_of_order += frame.time < self.frames[-1].time
            return False
        self.frames.append(frame)
        self.frame_turns.append(self.wrist_turn.at(frame.time))
        return True

    def add_state(self, state_time: float, encoders: np.ndarray) -> bool:
        if self.state_times and state_time <= self.state_times[-1]:
            return False
        self.state_times.append(state_time)
        self.state_values.append(np.asarray(encoders, dtype=float))
        return True

    def observation(self, trigger: bool = False) -> PolicyObservation | None:
        if len(self.frames) < self.frames.maxlen or not self.state_times:
            return None
        frames = list(self.frames)[:: self.obs_stride]
        times = np.array([f.time for f in frames])
        nearest = nearest_indices(times, np.array(self.state_times))
        return PolicyObservation(
            images=np.stack([f.image for f in frames]),
            encoders=np.stack([self.state_values[i] for i in nearest]),
            times=times,
            trigger=trigger,
            ps_turn_deg=np.array(list(self.frame_turns)[:: self.obs_stride]),
        )


@dataclass
class Tick:
    """What happened at one tick: the recorders' and the tests' view of the loop."""

    time: float
    frame: Frame | None
    encoders: np.ndarray | None
    proposed: np.ndarray | None
    command: np.ndarray
    faults: list[str]
    user_dofs: list[int]
    ps_turn_deg: float  # the P/S turn since the trial began, dead-reckoned (no encoder)


@dataclass
class TrialResult:
    ticks: int = 0
    duration_s: float = 0.0
    wall_s: float = 0.0
    end: str = "time limit"
    latencies_s: list[float] = field(default_factory=list)
    interventions: dict[str, int] = field(default_factory=dict)
    intervention_log: list[tuple[float, str]] = field(default_factory=list)
    overruns: int = 0  # ticks the loop started late by more than a period (wall clock only)

    @property
    def control_rate_hz(self) -> float:
        return self.ticks / self.duration_s if self.duration_s else 0.0

    def summary(self) -> dict:
        lat = np.array(self.latencies_s) * 1000 if self.latencies_s else np.zeros(1)
        return {
            "ticks": self.ticks,
            "duration_s": round(self.duration_s, 3),
            "control_rate_hz": round(self.control_rate_hz, 2),
            "end": self.end,
            "inference_ms_median": round(float(np.median(lat)), 2),
            "inference_ms_p99": round(float(np.percentile(lat, 99)), 2),
            "interventions": dict(self.interventions),
            "overruns": self.overruns,
        }


class UserInput:
    """Where the user's commands come from during a trial (keyboard, or a simulated user)."""

    def overrides(self, now: float, last_command: np.ndarray) -> dict[int, float]:
        return {}

    def stop_requested(self) -> bool:
        return False

    def trigger(self, now: float) -> bool:
        return False


@dataclass
class ControllerOptions:
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    episode_s: float = 10.0
    threaded: bool = False  # inference beside execution (the device); inline otherwise
    latency: float | str | None = None  # inline only: None, "measured" or seconds
    expected_latency_s: float = 0.0  # starting estimate for the request lead


class Controller:
    """Runs trials of one policy (None: teleoperation only) on one prosthesis with one camera
    and clock."""

    def __init__(
        self,
        policy: Policy | None,
        prosthesis: Prosthesis,
        camera: Camera,
        clock: Clock,
        options: ControllerOptions | None = None,
        *,
        user: UserInput | None = None,
        on_tick: Callable[[Tick], None] | None = None,
        on_chunk: Callable[[Result], None] | None = None,
        should_end: Callable[[], str | None] | None = None,
    ):
        self.policy, self.prosthesis, self.camera, self.clock = policy, prosthesis, camera, clock
        self.options = options or ControllerOptions()
        self.user = user or UserInput()
        self.on_tick = on_tick or (lambda tick: None)
        self.on_chunk = on_chunk or (lambda result: None)
        self.should_end = should_end or (lambda: None)

    def _inference(self):
        if self.options.threaded:
            return ThreadedInference(self.policy, self.clock)
        return InlineInference(self.policy, self.options.latency)

    def run_trial(self) -> TrialResult:
        """One trial: until the time limit, the user's stop, `should_end`, or a fault that ends
        it (a failing policy, a lost link). Stops the prosthesis on every way out."""
        result = TrialResult()
        inference = None
        wall_start = time.perf_counter()
        try:
            first = self.prosthesis.read()
            safety = SafetyFilter(
                self.options.limits,
                first.encoders,
                integer_commands=self.prosthesis.integer_commands,
            )
            if self.policy is not None:
                self.policy.reset()
                inference = self._inference()
            result.end = self._loop(safety, inference, result)
            result.interventions = dict(safety.interventions.counts)
        except LinkLost as exc:
            result.end = f"link lost: {exc}"
        finally:
            if inference is not None:
                inference.close()
            result.wall_s = time.perf_counter() - wall_start
            with contextlib.suppress(LinkLost):  # nothing can be sent any more
                self.prosthesis.stop()
        return result

    def _adopt(
        self, ready: Result | None, plan: Plan | None, result: TrialResult, delays: list[float]
    ) -> Plan | None:
        """A finished inference replaces the plan being executed."""
        if ready is None:
            return plan
        self.on_chunk(ready)
        result.latencies_s.append(ready.latency_s)
        delays.append(ready.delay_s)
        return Plan(ready.chunk, ready.observation_time, ready.ready_time)

    def _replan(self, now, history, inference, plan, faults, result, delays) -> Plan | None:
        """Adopt a finished chunk; ask for the next one when the current one has run Ta actions
        (less the ticks the next inference is expected to take)."""
        plan = self._adopt(inference.poll(now), plan, result, delays)
        due = plan is None or plan.executed >= self.policy.action_steps - lead_ticks(
            max(delays[-5:])
        )
        if inference.started is None and due and not faults:
            observation = history.observation(self.user.trigger(now))
            if observation is not None:
                inference.submit(observation, now)
                # inline inference with no latency charged is ready at once
                plan = self._adopt(inference.poll(now), plan, result, delays)
        return plan

    def _loop(self, safety: SafetyFilter, inference, result: TrialResult) -> str:
        """The ticks of one trial; without a policy (teleoperation) the hand holds unless the
        user drives it."""
        history = (
            ObservationHistory(self.policy.obs_steps, self.policy.obs_stride)
            if self.policy
            else ObservationHistory(1)
        )
        wrist_only = self.policy is not None and not self.policy.controls_hand
        plan: Plan | None = None
        delays = [self.options.expected_latency_s]  # how long chunks took to arrive
        start = self.clock.now()
        tick_time = start
        try:
            while True:
                self.clock.sleep_until(tick_time)
                now = self.clock.now()
                if now - tick_time > CONTROL_PERIOD_S:  # the loop fell behind (wall clock)
                    result.overruns += 1
                    tick_time = now
                if now - start >= self.options.episode_s - 1e-9:
                    return "time limit"
                end = self.should_end()
                if end or self.user.stop_requested():
                    return end or "stopped by the user"
                frame = self.camera.read()
                state = self.prosthesis.read()
                new_frame = history.add_frame(frame)
                history.add_state(state.time, state.encoders)
                faults = sensor_faults(
                    now,
                    self.options.limits,
                    frame_time=history.frame_time,
                    state_time=history.state_time,
                    inference_started=inference.started if inference else None,
                )
                if inference is None:
                    proposed = safety.hold()
                else:
                    plan = self._replan(now, history, inference, plan, faults, result, delays)
                    proposed = plan.action_at(now) if plan is not None else None
                    if new_frame:  # after the request: a request encodes its newest frame
                        inference.observe(frame)
                overrides = self.user.overrides(now, safety.last)
                if wrist_only and HAND_INDEX not in overrides:
                    overrides[HAND_INDEX] = float(safety.last[HAND_INDEX])
                command = safety.apply(now, proposed, faults, overrides)
                self.prosthesis.send(command)
                history.wrist_turn.sent(now, command)
                result.ticks += 1
                result.duration_s = now - start + CONTROL_PERIOD_S
                self.on_tick(
                    Tick(
                        now,
                        frame,
                        state.encoders,
                        proposed,
                        command,
                        faults,
                        sorted(overrides),
                        history.wrist_turn.at(now),
                    )
                )
                tick_time += CONTROL_PERIOD_S
        except PolicyFailed as exc:
            return f"policy failed: {exc}"
        finally:
            result.interventions = dict(safety.interventions.counts)
            result.intervention_log = list(safety.interventions.log)
