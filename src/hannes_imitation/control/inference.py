"""Running a policy beside the control loop, and which action of a chunk belongs to now.

`ThreadedInference` (the device) predicts in a worker thread, so commands keep flowing at 20 Hz
while the policy thinks; it also encodes each new frame there (`observe`) between requests.
`InlineInference` (the simulation) predicts at once, and can make the chunk available only after
the inference time has passed on the simulation's clock, so the world keeps moving while the
policy thinks and the effect of latency shows, deterministically when the latency is given.
Both report a policy's exception at the next `poll`.

A policy with an `observe(frame)` method (the Diffusion Policy on a `FastPolicy` path) is shown
every new frame after the tick's request, so a request encodes only its newest frame; that
encoding is not part of the measured inference time of a later request.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..device import CONTROL_PERIOD_S
from .interfaces import ActionChunk, Frame, Policy, PolicyObservation

PENDING_FRAMES = 4  # frames waiting to be observed by the worker; older ones are dropped


class PolicyFailed(Exception):
    """The policy raised; the controller stops the hand and ends the trial."""


@dataclass
class Plan:
    """A chunk being executed: which of its actions applies at a time, and how many ran."""

    chunk: ActionChunk
    observation_time: float
    ready_time: float
    executed: int = 0

    def index_at(self, now: float) -> int:
        return round((now - self.chunk.start_time) / CONTROL_PERIOD_S)

    def action_at(self, now: float) -> np.ndarray | None:
        """The action scheduled for `now`; None once the chunk has run out. Actions whose time
        has passed (a late chunk) are skipped, never executed late."""
        k = max(self.index_at(now), 0)
        if k >= len(self.chunk.actions):
            return None
        self.executed += 1
        return self.chunk.actions[k]


@dataclass
class Result:
    chunk: ActionChunk
    observation_time: float
    requested_time: float  # clock time of the request
    ready_time: float  # clock time the chunk became available
    latency_s: float  # measured inference time (wall)

    @property
    def delay_s(self) -> float:
        """How long the controller waited for this chunk on its own clock."""
        return self.ready_time - self.requested_time


class InlineInference:
    """Predicts when asked; `latency` None: the chunk is ready at once; "measured": after the
    measured inference time (on the controller's clock); a number: after that many seconds."""

    def __init__(self, policy: Policy, latency: float | str | None = None):
        self.policy = policy
        self.latency = latency
        self._result: Result | None = None
        self._error: BaseException | None = None
        self.started: float | None = None  # clock time of the request in flight
        self._observe = getattr(policy, "observe", None)

    def observe(self, frame: Frame) -> None:
        """Show the policy a new frame now (not charged as inference latency)."""
        if self._observe is None:
            return
        try:
            self._observe(frame)
        except Exception as exc:
            self._error = exc

    def submit(self, observation: PolicyObservation, now: float) -> None:
        begin = time.perf_counter()
        try:
            chunk = self.policy.predict(observation)
        except Exception as exc:
            self._error = exc
            self.started = now
            return
        measured = time.perf_counter() - begin
        charged = {None: 0.0, "measured": measured}.get(self.latency, self.latency)
        self._result = Result(chunk, observation.time, now, now + float(charged), measured)
        self.started = now

    def poll(self, now: float) -> Result | None:
        if self._error is not None:
            error, self._error, self.started = self._error, None, None
            raise PolicyFailed(f"{type(error).__name__}: {error}") from error
        if self._result is not None and now >= self._result.ready_time - 1e-9:
            result, self._result, self.started = self._result, None, None
            return result
        return None

    def close(self) -> None:
        pass


class ThreadedInference:
    """Predicts in a worker thread; one request in flight at a time."""

    def __init__(self, policy: Policy, clock):
        self.policy = policy
        self.clock = clock
        self._lock = threading.Lock()
        self._request = threading.Condition(self._lock)
        self._pending: tuple[PolicyObservation, float] | None = None
        self._result: Result | None = None
        self._error: BaseException | None = None
        self._closed = False
        self._observe = getattr(policy, "observe", None)
        self._frames: deque[Frame] = deque(maxlen=PENDING_FRAMES)
        self.started: float | None = None
        self._worker = threading.Thread(target=self._run, name="policy-inference", daemon=True)
        self._worker.start()

    def submit(self, observation: PolicyObservation, now: float) -> None:
        with self._lock:
            self._pending = (observation, now)
            self.started = now
            self._request.notify()

    def observe(self, frame: Frame) -> None:
        """Queue a new frame for the worker, which encodes it when no request is waiting."""
        if self._observe is None:
            return
        with self._lock:
            self._frames.append(frame)
            self._request.notify()

    def _run(self) -> None:
        while True:
            with self._lock:
                while self._pending is None and not self._frames and not self._closed:
                    self._request.wait()
                if self._closed:
                    return
                if self._pending is None:
                    frame = self._frames.popleft()
                    observation = None
                else:
                    observation, requested = self._pending
                    self._pending = None
            if observation is None:
                self._observe_frame(frame)
                continue
            begin = time.perf_counter()
            try:
                chunk = self.policy.predict(observation)
            except Exception as exc:
                with self._lock:
                    self._error = exc
                continue
            measured = time.perf_counter() - begin
            with self._lock:
                self._result = Result(
                    chunk, observation.time, requested, self.clock.now(), measured
                )

    def _observe_frame(self, frame: Frame) -> None:
        try:
            self._observe(frame)
        except Exception as exc:
            with self._lock:
                self._error = exc

    def poll(self, now: float) -> Result | None:
        with self._lock:
            if self._error is not None:
                error, self._error, self.started = self._error, None, None
                raise PolicyFailed(f"{type(error).__name__}: {error}") from error
            result, self._result = self._result, None
            if result is not None:
                self.started = None
            return result

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._request.notify()
        self._worker.join(timeout=5.0)


def lead_ticks(latency_s: float) -> int:
    """How many ticks before a chunk runs out the next request must go, to arrive in time."""
    return math.ceil(max(latency_s, 0.0) / CONTROL_PERIOD_S - 1e-9)
