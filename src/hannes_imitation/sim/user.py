"""The simulated user: moves the forearm towards the object, waits for the hand, then lifts.

Like the paper's trials: the hand starts 30-50 cm from the object with the palm camera aimed at
it (a person points the hand at what they want to take, whatever the wrist is doing; see
`start_in_view`), approaches along a noisy path at a varied speed, slows down for the last
centimetres along the palm's approach direction, stops at the grasp pose and, once the hand
holds the object (or after a timeout), lifts it about 15 cm. The user only moves the forearm;
wrist and fingers belong to the policy.

"Holds" is what a person sees: the object gripped from opposing sides (thumb against fingers,
or palm against fingers) and the hand no longer closing. A hand that closed into a fist in free
air, or stopped half-open next to the object, holds nothing, and the user waits; only the
timeout (4 s after arriving) makes them lift regardless, as they give up on the grasp.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..device import CONTROL_PERIOD_S
from .grasp import GraspPlan

FINAL_APPROACH = 0.07  # m travelled along the approach direction at the end, slowly
LIFT_HEIGHT = 0.15
LIFT_SPEED = 0.15  # m/s
WAIT_TIMEOUT_S = 4.0  # the user lifts anyway when the hand holds nothing by then
SETTLED_S = 0.3  # the hand encoder has moved less than SETTLED_UNITS over this long...
SETTLED_UNITS = 1.0  # ...so the fingers have stopped closing


def pre_grasp(plan: GraspPlan) -> np.ndarray:
    """Where the slow final approach along the palm's direction begins."""
    return plan.wrist_target - plan.approach * FINAL_APPROACH


def start_in_view(
    aim: np.ndarray,
    camera_offset: np.ndarray,
    camera_direction: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """A wrist start 30-45 cm from `aim` along the palm camera's line of sight, so that the
    camera sees the object from the first frame: a person points the hand at the object, and
    the wrist's wrong angle shows in where the scene lies in the view, not in an empty frame.
    `camera_offset` is the camera's position relative to the wrist, `camera_direction` its
    viewing direction, both for the wrist's start angles; the aim point wanders by 1.5 cm."""
    seen_at = aim + rng.normal(0, 0.015, 3)
    camera = seen_at - camera_direction * rng.uniform(0.30, 0.45)
    return camera - camera_offset


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


class SimulatedUser:
    """Forearm targets (wrist position, yaw, pitch) over time for one grasp."""

    def __init__(self, plan: GraspPlan, start: np.ndarray, rng: np.random.Generator):
        """`start`: where the wrist starts (from `start_in_view`)."""
        self.plan = plan
        self.target = plan.wrist_target
        self.pre = pre_grasp(plan)
        self.start = np.asarray(start, dtype=float)
        self.speed = rng.uniform(0.12, 0.25)
        self.final_speed = rng.uniform(0.04, 0.07)
        self.wobble = rng.normal(0, 0.02, 3)  # the path's sideways bow
        self.t_travel = np.linalg.norm(self.pre - self.start) / self.speed
        self.t_final = FINAL_APPROACH / self.final_speed
        self.reaction_s = rng.uniform(0.15, 0.35)
        self.lift_started: float | None = None
        self._held_since: float | None = None
        self._hand_history: deque[float] = deque(maxlen=round(SETTLED_S / CONTROL_PERIOD_S))

    @property
    def arrival_time(self) -> float:
        return self.t_travel + self.t_final

    @property
    def saw_hold(self) -> bool:
        """The user has seen the hand holding the object (and lifts after a reaction time)."""
        return self._held_since is not None

    @property
    def lifting(self) -> bool:
        return self.lift_started is not None

    def _holds(self, hand_units: float, gripped: bool) -> bool:
        """Gripped from opposing sides and the fingers settled: what a person sees as held."""
        self._hand_history.append(hand_units)
        full = len(self._hand_history) == self._hand_history.maxlen
        settled = full and abs(hand_units - self._hand_history[0]) < SETTLED_UNITS
        return gripped and settled

    def update(self, t: float, hand_units: float, gripped: bool) -> np.ndarray:
        """The wrist position the user aims for at time `t`, given the hand encoder and whether
        the hand grips the object from opposing sides."""
        if not self.lifting and t >= self.arrival_time:
            if self._held_since is None and self._holds(hand_units, gripped):
                self._held_since = t
            held = self._held_since is not None and t - self._held_since >= self.reaction_s
            if held or t - self.arrival_time >= WAIT_TIMEOUT_S:
                self.lift_started = t
        if self.lifting:
            s = _min_jerk((t - self.lift_started) * LIFT_SPEED / LIFT_HEIGHT)
            return self.target + np.array([0, 0, LIFT_HEIGHT * s])
        return self.approach_position(t)

    def approach_position(self, t: float) -> np.ndarray:
        """Where the approach puts the wrist at time `t` (the path alone, no lift)."""
        if t < self.t_travel:
            s = _min_jerk(t / self.t_travel)
            return self.start + (self.pre - self.start) * s + self.wobble * np.sin(np.pi * s)
        s = _min_jerk((t - self.t_travel) / self.t_final)
        return self.pre + (self.target - self.pre) * s
