"""Noise injected into the wrist during a demonstration, so the data shows how to recover.

A policy learnt from clean demonstrations never sees a wrist that has turned the wrong way:
in closed loop its first error takes it to views no demonstration had, where it does not know
what to do (the object drifts out of the palm camera and the hand never closes). Following
DART (Laskey et al., "DART: Noise Injection for Robust Imitation Learning", CoRL 2017), a
perturbed demonstration *executes* a disturbed wrist command for a short window while it
*records* the expert's own command, which the expert keeps computing from the true state: the
store then pairs off-course views with the correction that brings the wrist back.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..device import WRIST_FE, WRIST_PS, WRIST_PS_DEG_PER_S_PER_UNIT, WRIST_PS_RANGE_DEG

WINDOW_S = (0.15, 0.5)  # how long the disturbance lasts: a 13-45° wrong turn of P/S at full speed
FE_OFFSET_UNITS = 15.0  # F/E is pushed up to this far off the expert's set-point
LATEST_END_BEFORE_ARRIVAL_S = 1.0  # the expert has a second left to correct before contact


@dataclass(frozen=True)
class WristPerturbation:
    """One window of disturbed wrist commands: P/S driven at `ps` (units) and F/E offset by
    `fe_offset` units from `start_s` for `duration_s`."""

    start_s: float
    duration_s: float
    ps: float
    fe_offset: float

    @classmethod
    def draw(
        cls, rng: np.random.Generator, earliest_s: float, arrival_s: float, ps_plan_deg: float
    ) -> WristPerturbation:
        """A window that starts between `earliest_s` (the expert's reaction) and a second
        before the user's arrival, with a random F/E offset and P/S at full speed either way,
        as long as the joint has room that way from the planned angle (a turn into the end
        stop would disturb nothing)."""
        latest = max(earliest_s, arrival_s - LATEST_END_BEFORE_ARRIVAL_S - WINDOW_S[1])
        duration = float(rng.uniform(*WINDOW_S))
        turn_deg = WRIST_PS.high * WRIST_PS_DEG_PER_S_PER_UNIT * duration
        low, high = WRIST_PS_RANGE_DEG
        room = {
            WRIST_PS.low: ps_plan_deg - turn_deg >= low,
            WRIST_PS.high: ps_plan_deg + turn_deg <= high,
        }
        ways = [velocity for velocity, fits in room.items() if fits]
        if not ways:  # both ends are nearer than the turn: towards the farther one
            ways = [WRIST_PS.low if ps_plan_deg - low > high - ps_plan_deg else WRIST_PS.high]
        return cls(
            start_s=float(rng.uniform(earliest_s, latest)),
            duration_s=duration,
            ps=float(rng.choice(ways)),
            fe_offset=float(rng.uniform(-FE_OFFSET_UNITS, FE_OFFSET_UNITS)),
        )

    def active(self, time_s: float) -> bool:
        return self.start_s <= time_s < self.start_s + self.duration_s

    def executed(self, time_s: float, command: np.ndarray) -> np.ndarray:
        """The command the hand receives at `time_s` when the expert sends `command`
        (hand, F/E, P/S): the disturbed wrist inside the window, `command` outside it."""
        if not self.active(time_s):
            return command
        hand, fe, _ = command
        fe = float(np.clip(fe + self.fe_offset, WRIST_FE.low, WRIST_FE.high))
        return np.array([hand, fe, self.ps])

    def label(self) -> dict:
        """What the demonstration's label records of the disturbance."""
        return asdict(self)
