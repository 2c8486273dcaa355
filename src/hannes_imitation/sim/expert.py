"""The scripted demonstrator: drives the wrist and hand the way a person on the keyboard does.

It knows the grasp plan and the true P/S angle (privileged: the device has no P/S encoder) and
uses only the authors' teleop actions: P/S velocity -30 / 0 / +30, F/E and hand in steps of 3
units per key repeat. It turns the wrist after a reaction time, then closes the hand once the
palm is in place, with person-like variability (reaction, tolerance, missed key repeats).

A person sees the object with their own eyes and turns P/S at once; the palm camera, from a
steep start, often cannot yet tell a tall object from a short one (docs/ablations.md, findings
45-49). With `turn_lead_s` > 0 the expert looks before turning: P/S waits until about that long
before the user's arrival, when the object fills the view, so the demonstrations turn where the
frames show which way.
"""

from __future__ import annotations

import numpy as np

from ..device import (
    CONTROL_PERIOD_S,
    HAND,
    TELEOP_KEYS,
    WRIST_PS_DEG_PER_S_PER_UNIT,
    wrist_fe_units,
)
from .env import GraspSim
from .grasp import GraspPlan

STEP_UNITS = TELEOP_KEYS["q"].value  # 3 units per key repeat
PS_SPEED = TELEOP_KEYS["z"].value  # 30
CLOSE_DISTANCE_M = 0.006  # the palm is "in place" this close to its planned position
CLOSES_BEFORE_ARRIVAL_S = 0.1  # at the latest, closing starts this long before the arrival
TURN_LEAD_JITTER = 0.15  # a looking expert's lead varies by this share either way, per trial
WRIST_WAIT_S = 1.5  # an expert who waits for the wrist closes at the latest this long after arrival


class ScriptedExpert:
    """One expert per trial; `act(sim)` gives the next command in device units."""

    def __init__(
        self,
        sim: GraspSim,
        rng: np.random.Generator,
        plan: GraspPlan | None = None,
        turn_lead_s: float = 0.0,
        waits_for_wrist: bool = False,
    ):
        """`plan` replaces the trial's own grasp plan (the wrong-wrist baseline turns the wrist
        to the opposite preset, and closes where the expert closes: the palm target is the
        same). `turn_lead_s` > 0: P/S starts turning only about that long before the user's
        arrival (0: after the reaction time). `waits_for_wrist`: the hand starts closing only
        once P/S is on its plan (or `WRIST_WAIT_S` after the arrival, while the user waits)."""
        self.plan = plan or sim.plan
        self.reaction_s = rng.uniform(0.15, 0.5)
        self.miss_rate = rng.uniform(0.0, 0.15)  # key repeats that do not register
        # a person lets go of the key within about one tick's travel of the goal
        self.ps_tolerance = np.radians(PS_SPEED * WRIST_PS_DEG_PER_S_PER_UNIT * CONTROL_PERIOD_S)
        self.ps_tolerance *= rng.uniform(1.0, 1.5)
        self.fe_goal = wrist_fe_units(np.degrees(self.plan.fe_rad))
        self.turn_from_s = self.reaction_s
        if turn_lead_s > 0:  # drawn after the rest, so an expert who does not wait stays the same
            lead = turn_lead_s * rng.uniform(1 - TURN_LEAD_JITTER, 1 + TURN_LEAD_JITTER)
            self.turn_from_s = max(self.reaction_s, sim.user.arrival_time - lead)
        self.rng = rng
        self.fe_ref = sim.fe_setpoint
        self.hand_ref = 0.0
        self.closing = False
        self.waits_for_wrist = waits_for_wrist

    @classmethod
    def for_trial(
        cls,
        sim: GraspSim,
        seed: int,
        plan: GraspPlan | None = None,
        turn_lead_s: float = 0.0,
        waits_for_wrist: bool = False,
    ) -> ScriptedExpert:
        """The expert of the trial whose scene was drawn from `seed`: the person (reaction,
        tolerance, missed key repeats) is drawn from seed + 1, the same in every command that
        runs that trial (demos, `hannes eval`, the keyboard of a simulated session)."""
        return cls(sim, np.random.default_rng(seed + 1), plan, turn_lead_s, waits_for_wrist)

    def _key(self) -> bool:
        return self.rng.random() >= self.miss_rate

    def act(self, sim: GraspSim) -> np.ndarray:
        if sim.time < self.reaction_s:
            return np.array([self.hand_ref, self.fe_ref, 0.0])
        ps_error = self.plan.ps_rad - sim.ps_angle
        ps = 0.0
        looked = sim.time >= self.turn_from_s
        if looked and abs(ps_error) > self.ps_tolerance and self._key():
            ps = float(np.sign(ps_error) * PS_SPEED)
        fe_error = self.fe_goal - self.fe_ref
        if abs(fe_error) >= STEP_UNITS / 2 and self._key():
            self.fe_ref += float(np.sign(fe_error) * min(STEP_UNITS, abs(fe_error)))
        arrived = sim.time >= sim.user.arrival_time - CLOSES_BEFORE_ARRIVAL_S
        near = np.linalg.norm(sim.palm_centre - self.plan.palm_target) < CLOSE_DISTANCE_M
        wrist_ready = (
            not self.waits_for_wrist
            or abs(ps_error) <= self.ps_tolerance
            or sim.time >= sim.user.arrival_time + WRIST_WAIT_S
        )
        if not self.closing and (arrived or near) and wrist_ready:
            self.closing = True
        if self.closing and self._key():
            self.hand_ref = min(self.hand_ref + STEP_UNITS, HAND.high)
        return np.array([self.hand_ref, self.fe_ref, ps])
