"""The safety filter and watchdog that stand between every policy and every prosthesis.

Every command the controller sends goes through `SafetyFilter.apply`: non-finite values are never
sent, each DoF is clamped to its bounds, hand and F/E move at most `max_position_step` per tick,
|P/S| is capped, and the device gets integers by rounding when it wants integers. The watchdog
turns stale sensors and late inference into faults; under any fault the filter sends the hold
command (P/S velocity 0, positions where they were), so wrist rotation stops at the tick the
fault is seen. Every change the filter makes is an intervention, counted and logged by reason.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..device import CONTROL_PERIOD_S, DOFS, WRIST_PS, ControlType

log = logging.getLogger(__name__)

PS_INDEX = DOFS.index(WRIST_PS)
POSITION_INDICES = [i for i, d in enumerate(DOFS) if d.control is ControlType.POSITION]
#: interventions that shape normal commands rather than catch a fault: logged at debug level
ROUTINE_REASONS = ("rate limit", "no action available")
LOWS = np.array([d.low for d in DOFS])
HIGHS = np.array([d.high for d in DOFS])


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the filter and the watchdog (defaults suit the 20 Hz loop)."""

    #: most a position DoF (hand, F/E) may change per tick, device units; the motors themselves
    #: move about 5 units per tick and a teleop key press 3
    max_position_step: float = 10.0
    #: cap on |P/S velocity|
    max_ps_speed: float = WRIST_PS.high
    #: a frame or encoder reading older than this is stale: 1.5 periods, so a sensor that stops
    #: is caught at the second tick after its last sample
    max_frame_age_s: float = 1.5 * CONTROL_PERIOD_S
    max_state_age_s: float = 1.5 * CONTROL_PERIOD_S
    #: an inference still running after this long is an overrun (one executed chunk: Ta ticks)
    max_inference_s: float = 4 * CONTROL_PERIOD_S

    def __post_init__(self) -> None:
        for name in ("max_position_step", "max_ps_speed", "max_frame_age_s", "max_state_age_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"SafetyLimits.{name} must be positive and finite, got {value}")
        if self.max_ps_speed > WRIST_PS.high:
            raise ValueError(f"max_ps_speed above the device's bound {WRIST_PS.high}")


@dataclass
class Interventions:
    """Counts and a time-stamped log of everything the filter changed or stopped."""

    counts: Counter = field(default_factory=Counter)
    log: list[tuple[float, str]] = field(default_factory=list)
    _active: set[str] = field(default_factory=set)

    def record(self, time: float, reasons: Sequence[str]) -> None:
        """One tick's interventions; a reason is logged when it starts, counted every tick."""
        reasons = set(reasons)
        for reason in sorted(reasons):
            self.counts[reason] += 1
            self.log.append((time, reason))
            if reason not in self._active:
                routine = reason.startswith(ROUTINE_REASONS)
                log.log(
                    logging.DEBUG if routine else logging.WARNING,
                    "safety: %s at %.3f s",
                    reason,
                    time,
                )
        self._active = reasons

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def round_half_up(values: np.ndarray) -> np.ndarray:
    """Nearest integer, halves away from zero: never truncation (the authors' int() bug)."""
    return np.sign(values) * np.floor(np.abs(values) + 0.5)


class SafetyFilter:
    """Makes any proposed command safe to send, relative to the last command sent."""

    def __init__(
        self,
        limits: SafetyLimits,
        positions: np.ndarray,
        *,
        integer_commands: bool = False,
    ):
        """`positions`: where the hand and F/E are at the start (their encoders)."""
        self.limits = limits
        self.integer_commands = integer_commands
        self.interventions = Interventions()
        self.last = np.zeros(len(DOFS))
        start = np.asarray(positions, dtype=float)
        if start.shape != (len(POSITION_INDICES),) or not np.all(np.isfinite(start)):
            raise ValueError(f"need finite start positions for {POSITION_INDICES}, got {start}")
        self.last[POSITION_INDICES] = np.clip(
            start, LOWS[POSITION_INDICES], HIGHS[POSITION_INDICES]
        )
        self.last = self._finish(self.last)

    def hold(self) -> np.ndarray:
        """Wrist rotation stopped, positions where the last command put them."""
        command = self.last.copy()
        command[PS_INDEX] = 0.0
        return command

    def apply(
        self,
        time: float,
        proposed: np.ndarray | None,
        faults: Sequence[str] = (),
        overrides: dict[int, float] | None = None,
    ) -> np.ndarray:
        """The command to send this tick.

        `proposed` is the policy's action (None: it has none for now); `faults` are the
        watchdog's reasons to stop; `overrides` the user's commands by DoF index, which win over
        the policy and still pass the bounds and the rate limit."""
        reasons = list(faults)
        if proposed is None or reasons:
            command = self.hold()
            if proposed is None and not reasons:
                reasons.append("no action available")
        else:
            command = np.asarray(proposed, dtype=float).copy()
            if command.shape != (len(DOFS),):
                raise ValueError(f"a command is ({len(DOFS)},), got {command.shape}")
            for i in np.flatnonzero(~np.isfinite(command)):
                reasons.append(f"non-finite {DOFS[i].name}")
                command[i] = self.hold()[i]
        for i, value in (overrides or {}).items():
            command[i] = value if np.isfinite(value) else self.hold()[i]
        command = self._limit(command, reasons)
        self.interventions.record(time, reasons)
        self.last = command
        return command.copy()

    def _limit(self, command: np.ndarray, reasons: list[str]) -> np.ndarray:
        clamped = np.clip(command, LOWS, HIGHS)
        for i in np.flatnonzero(clamped != command):
            reasons.append(f"out of range {DOFS[i].name}")
        cap = self.limits.max_ps_speed
        if abs(clamped[PS_INDEX]) > cap:
            clamped[PS_INDEX] = np.sign(clamped[PS_INDEX]) * cap
            reasons.append("P/S speed cap")
        step = self.limits.max_position_step
        for i in POSITION_INDICES:
            delta = clamped[i] - self.last[i]
            if abs(delta) > step + 1e-9:
                clamped[i] = self.last[i] + np.sign(delta) * step
                reasons.append(f"rate limit {DOFS[i].name}")
        return self._finish(clamped)

    def _finish(self, command: np.ndarray) -> np.ndarray:
        """Integers for an integer device, still inside the bounds (they are integers)."""
        if self.integer_commands:
            command = np.clip(round_half_up(command), LOWS, HIGHS)
        return command


def sensor_faults(
    now: float,
    limits: SafetyLimits,
    *,
    frame_time: float | None,
    state_time: float | None,
    inference_started: float | None,
) -> list[str]:
    """The watchdog's reasons to stop at time `now` (empty: all fresh)."""
    faults = []
    if frame_time is None or now - frame_time > limits.max_frame_age_s + 1e-9:
        faults.append("stale camera frame")
    if state_time is None or now - state_time > limits.max_state_age_s + 1e-9:
        faults.append("stale encoder reading")
    if inference_started is not None and now - inference_started > limits.max_inference_s + 1e-9:
        faults.append("inference overrun")
    return faults
