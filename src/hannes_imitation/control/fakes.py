"""Fault-injecting stand-ins for the clock, camera, prosthesis and policy.

They let the safety-relevant paths run without a hand or a simulation: a camera that stalls or
delivers frames out of order, encoders that drop out or read wrong, a link that is lost, a policy
that returns
NaN, inf or out-of-range actions, raises, or is slower than a chunk, and Ctrl-C at any moment.
Everything sent and every stop is recorded for the assertions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..device import CAMERA, CONTROL_PERIOD_S, DOFS, ENCODED_DOFS
from .interfaces import ActionChunk, Frame, LinkLost, PolicyObservation, Prosthesis, ProsthesisState


class FakeClock:
    """Manual time; `interrupt_at` raises KeyboardInterrupt (Ctrl-C) from the wait at that time."""

    def __init__(self, start: float = 0.0, interrupt_at: float | None = None):
        self.t = start
        self.interrupt_at = interrupt_at

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)
        if self.interrupt_at is not None and self.t >= self.interrupt_at - 1e-9:
            raise KeyboardInterrupt


@dataclass
class FakeCamera:
    """Frames stamped with the clock's time; stalls (the same frame again) from `stall_at`, and
    delivers an older frame at the times in `out_of_order_at`."""

    clock: FakeClock
    stall_at: float | None = None
    out_of_order_at: tuple[float, ...] = ()
    _last: Frame | None = None

    def read(self) -> Frame:
        now = self.clock.now()
        if any(abs(now - t) < 1e-6 for t in self.out_of_order_at) and self._last is not None:
            return Frame(self._last.time - CONTROL_PERIOD_S, self._last.image)
        if self.stall_at is not None and now >= self.stall_at - 1e-9 and self._last is not None:
            return self._last
        value = int(now / CONTROL_PERIOD_S) % 256
        self._last = Frame(now, np.full(CAMERA.policy_shape, value, dtype=np.uint8))
        return self._last


@dataclass
class FakeProsthesis(Prosthesis):
    """Encoders follow the commanded positions; `dropout` (start, end) freezes the encoder
    stream; `misread` (start, value) makes the hand's encoder read `value` from `start`, its
    readings still fresh (a broken sensor, not a lost one); from `link_lost_at` every read and
    send raises `LinkLost`."""

    clock: FakeClock
    integer_commands: bool = False
    dropout: tuple[float, float] | None = None
    misread: tuple[float, float] | None = None
    link_lost_at: float | None = None
    sent: list[tuple[float, np.ndarray]] = field(default_factory=list)
    stops: list[float] = field(default_factory=list)
    connected: bool = False
    _state: ProsthesisState | None = None

    def connect(self) -> None:
        self.connected = True

    def _check_link(self) -> None:
        if self.link_lost_at is not None and self.clock.now() >= self.link_lost_at - 1e-9:
            raise LinkLost("no reply from the fake hand")

    def read(self) -> ProsthesisState:
        self._check_link()
        now = self.clock.now()
        frozen = self.dropout is not None and self.dropout[0] - 1e-9 <= now < self.dropout[1] - 1e-9
        if self._state is None or not frozen:
            positions = self.sent[-1][1][: len(ENCODED_DOFS)] if self.sent else np.zeros(2)
            positions = np.array(positions, dtype=float)
            if self.misread is not None and now >= self.misread[0] - 1e-9:
                positions[0] = self.misread[1]
            self._state = ProsthesisState(now, positions)
        return self._state

    def send(self, command: np.ndarray) -> None:
        self._check_link()
        self.sent.append((self.clock.now(), np.array(command, dtype=float)))

    def stop(self) -> None:
        self.stops.append(self.clock.now())
        self._check_link()
        if self.sent:
            hold = self.sent[-1][1].copy()
            hold[-1] = 0.0
            self.sent.append((self.clock.now(), hold))

    def disconnect(self) -> None:
        self.connected = False


class FaultyPolicy:
    """Random chunks in (and beyond) the bounds, with faults: `bad` values ("nan", "inf",
    "range": far out of range) in some actions, an exception from the `raise_at`-th call, and
    a fixed `latency_s` the inline runner can charge."""

    obs_steps = 2
    obs_stride = 1
    action_steps = 4
    controls_hand = True

    def __init__(self, seed: int, bad: str | None = None, raise_at: int | None = None):
        self.rng = np.random.default_rng(seed)
        self.bad, self.raise_at = bad, raise_at
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        self.calls += 1
        if self.raise_at is not None and self.calls >= self.raise_at:
            raise RuntimeError("injected policy failure")
        low = np.array([d.low for d in DOFS])
        high = np.array([d.high for d in DOFS])
        actions = self.rng.uniform(low, high, size=(7, len(DOFS)))
        if self.bad:
            hit = self.rng.random(actions.shape) < 0.3
            value = {"nan": np.nan, "inf": np.inf, "range": 1e6}[self.bad]
            sign = self.rng.choice([-1.0, 1.0], size=actions.shape)
            actions = np.where(hit, sign * value, actions)
        return ActionChunk(actions, observation.time)
