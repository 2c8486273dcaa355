"""Noise injected into a demonstration, so the data shows how to recover from a policy's errors.

A policy learnt from clean demonstrations never sees a wrist that has turned the wrong way, nor
a hand still open at the object: in closed loop its first error takes it to views no
demonstration had, where it does not know what to do (the object drifts out of the palm camera;
the hand waits at the object and never closes). Following DART (Laskey et al., "DART: Noise
Injection for Robust Imitation Learning", CoRL 2017), a perturbed demonstration *executes* a
disturbed command for a moment while it *records* the expert's own command, which the expert
keeps computing from the true state: the store then pairs the off-course states with the
command that brings the hand back on course.

- `WristPerturbation`: P/S driven at full speed one way and F/E pushed off its set-point for a
  short window during the approach.
- `LateWristTurn`: P/S alone driven off its plan just before the user's arrival, so the store
  shows a wrist still off its plan at the object and an expert that finishes the turn before
  it closes (the state a policy whose turn is slow reaches).
- `TurnStall`: P/S held still for a moment just after the expert starts its turn, so the store
  shows a wrist stopped short of its plan with the expert's command to go on turning (the state
  a policy reaches when it stops its turn half-way).

  All three are a `WristWindow`, each with its own `draw` of when the window comes.
- `HandDelay`: the hand kept open for a while after the expert starts closing, so the store
  shows a closing command where the hand's encoder still reads open (the expert's command does
  not follow the encoder, and the policy should not either).
- `HandCreep`: the other way round, the hand pushed a few units closed for a moment of the
  approach, well before the expert closes, so the store shows an open command where the
  encoder reads partly closed (a policy whose hand steps from its encoder creeps closed by
  small errors that add up; these demonstrations show it opening back).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from ..data.ps_turn import DISTURBANCE_LABEL, LATE_DISTURBANCE_LABEL, STALL_LABEL, in_disturbance
from ..device import WRIST_FE, WRIST_PS, WRIST_PS_DEG_PER_S_PER_UNIT, WRIST_PS_RANGE_DEG
from .expert import CLOSES_BEFORE_ARRIVAL_S

WINDOW_S = (0.15, 0.5)  # how long the disturbance lasts: a 13-45° wrong turn of P/S at full speed
FE_OFFSET_UNITS = 15.0  # F/E is pushed up to this far off the expert's set-point
LATEST_END_BEFORE_ARRIVAL_S = 1.0  # the expert has a second left to correct before contact
HAND_DELAY_S = (0.2, 1.0)  # how long the hand stays open once the expert closes
LATE_DURATION_S = (0.3, 0.6)  # a late disturbance turns P/S 27-54° off at full speed ...
LATE_END_BEFORE_ARRIVAL_S = (0.1, 0.5)  # ... and ends this long before the user's arrival
CREEP_UNITS = (5.0, 15.0)  # the hand is pushed this far closed (a closure onset passes 5) ...
CREEP_DURATION_S = (0.3, 0.8)  # ... for this long ...
CREEP_END_BEFORE_ARRIVAL_S = (0.6, 1.6)  # ... ending this long before the user's arrival
STALL_AFTER_TURN_S = (0.05, 0.4)  # a stall starts this long after the expert may turn P/S ...
STALL_DURATION_S = (0.2, 0.6)  # ... and holds P/S still for this long


def _ways_with_room(ps_plan_deg: float, duration_s: float) -> list[float]:
    """The P/S velocities that can turn at full speed for `duration_s` from the planned angle
    without meeting an end stop (a turn into the end stop would disturb nothing); towards the
    farther end if neither can."""
    turn_deg = WRIST_PS.high * WRIST_PS_DEG_PER_S_PER_UNIT * duration_s
    low, high = WRIST_PS_RANGE_DEG
    room = {
        WRIST_PS.low: ps_plan_deg - turn_deg >= low,
        WRIST_PS.high: ps_plan_deg + turn_deg <= high,
    }
    ways = [velocity for velocity, fits in room.items() if fits]
    return ways or [WRIST_PS.low if ps_plan_deg - low > high - ps_plan_deg else WRIST_PS.high]


@dataclass(frozen=True)
class WristWindow:
    """One window of disturbed wrist commands: P/S driven at `ps` (units) and F/E offset by
    `fe_offset` units from `start_s` for `duration_s`. The subclasses say when it comes."""

    LABEL: ClassVar[str]  # its key in the demonstration's label

    start_s: float
    duration_s: float
    ps: float
    fe_offset: float

    def active(self, time_s: float) -> bool:
        return bool(in_disturbance(time_s, self.start_s, self.duration_s))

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


@dataclass(frozen=True)
class WristPerturbation(WristWindow):
    """A wrist disturbance of P/S and F/E during the approach, with time left to correct."""

    LABEL: ClassVar[str] = DISTURBANCE_LABEL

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
        return cls(
            start_s=float(rng.uniform(earliest_s, latest)),
            duration_s=duration,
            ps=float(rng.choice(_ways_with_room(ps_plan_deg, duration))),
            fe_offset=float(rng.uniform(-FE_OFFSET_UNITS, FE_OFFSET_UNITS)),
        )


@dataclass(frozen=True)
class LateWristTurn(WristWindow):
    """A wrist disturbance of P/S alone that ends just before the user's arrival."""

    LABEL: ClassVar[str] = LATE_DISTURBANCE_LABEL

    @classmethod
    def draw(cls, rng: np.random.Generator, arrival_s: float, ps_plan_deg: float) -> LateWristTurn:
        """A full-speed P/S turn of 0.3-0.6 s ending 0.1-0.5 s before the user's arrival, the
        way the joint has room for from the planned angle."""
        duration = float(rng.uniform(*LATE_DURATION_S))
        end_s = arrival_s - float(rng.uniform(*LATE_END_BEFORE_ARRIVAL_S))
        return cls(
            start_s=max(0.0, float(end_s - duration)),
            duration_s=duration,
            ps=float(rng.choice(_ways_with_room(ps_plan_deg, duration))),
            fe_offset=0.0,
        )


@dataclass(frozen=True)
class TurnStall(WristWindow):
    """P/S held still for a moment of the expert's own turn, F/E left alone."""

    LABEL: ClassVar[str] = STALL_LABEL

    @classmethod
    def draw(cls, rng: np.random.Generator, turn_from_s: float) -> TurnStall:
        """A stall of 0.2-0.6 s starting 0.05-0.4 s after `turn_from_s`, when the expert lets
        itself turn P/S: 4-36° into a turn at full speed, or after a short turn has ended (a
        wrist at rest, the expert's command 0)."""
        return cls(
            start_s=turn_from_s + float(rng.uniform(*STALL_AFTER_TURN_S)),
            duration_s=float(rng.uniform(*STALL_DURATION_S)),
            ps=0.0,
            fe_offset=0.0,
        )


@dataclass(frozen=True)
class HandDelay:
    """The hand held open until `release_s`: the expert starts closing `delay_s` earlier."""

    LABEL: ClassVar[str] = "hand_delay"

    release_s: float
    delay_s: float

    @classmethod
    def draw(cls, rng: np.random.Generator, arrival_s: float) -> HandDelay:
        delay = float(rng.uniform(*HAND_DELAY_S))
        return cls(release_s=arrival_s - CLOSES_BEFORE_ARRIVAL_S + delay, delay_s=delay)

    def executed(self, time_s: float, command: np.ndarray) -> np.ndarray:
        """`command` with the hand open before the release, unchanged after it."""
        if time_s >= self.release_s:
            return command
        return np.array([0.0, *command[1:]])

    def label(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class HandCreep:
    """The hand pushed to at least `units` closed from `start_s` for `duration_s`, while the
    expert keeps it open."""

    LABEL: ClassVar[str] = "hand_creep"

    start_s: float
    duration_s: float
    units: float

    @classmethod
    def draw(cls, rng: np.random.Generator, earliest_s: float, arrival_s: float) -> HandCreep:
        """A push of 5-15 units for 0.3-0.8 s, ending 0.6-1.6 s before the user's arrival (the
        hand reopens at its motor's speed well before the expert closes), not before
        `earliest_s` (the expert's reaction)."""
        duration = float(rng.uniform(*CREEP_DURATION_S))
        end_s = arrival_s - float(rng.uniform(*CREEP_END_BEFORE_ARRIVAL_S))
        start_s = max(earliest_s, end_s - duration)
        return cls(
            start_s=start_s,
            duration_s=max(0.0, end_s - start_s),
            units=float(rng.uniform(*CREEP_UNITS)),
        )

    def executed(self, time_s: float, command: np.ndarray) -> np.ndarray:
        """`command` with the hand at least `units` closed inside the window."""
        if not in_disturbance(time_s, self.start_s, self.duration_s):
            return command
        return np.array([max(float(command[0]), self.units), *command[1:]])

    def label(self) -> dict:
        return asdict(self)


#: every disturbance a demonstration can carry
Disturbance = WristWindow | HandDelay | HandCreep


def executed(
    perturbations: Sequence[Disturbance], time_s: float, command: np.ndarray
) -> np.ndarray:
    """The command the hand receives at `time_s` under all of a demonstration's disturbances."""
    for perturbation in perturbations:
        command = perturbation.executed(time_s, command)
    return command
