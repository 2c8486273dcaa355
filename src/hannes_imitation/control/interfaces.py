"""The few types the control runtime agrees on: what a camera, a prosthesis, a clock and a policy
give and take. The simulation, the real Hannes and the test fakes implement them, so the
controller, the safety filter and the recorders never know which one runs.

Commands and action chunks are arrays in device units ordered as `device.DOFS`:
[hand position, wrist F/E position, wrist P/S velocity]. Times are seconds on the clock the
controller runs on (wall time on the device, simulation time in the simulation).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..device import DOFS
from ..errors import HannesError


class LinkLost(Exception):
    """The prosthesis stopped answering; raised by `read`/`send`. Not a `HannesError`: it is a
    runtime fault the controller handles (stop, record, end the trial), not bad input."""


@dataclass(frozen=True)
class Frame:
    """One palm-camera frame: the policy's image and, when recording raw data, the raw one."""

    time: float
    image: np.ndarray  # (96, 128, 3) uint8 RGB, upright: the dataset's camera pipeline applied
    raw: np.ndarray | None = None  # (480, 640, 3) uint8 BGR upside down, as the camera gives it


@dataclass(frozen=True)
class ProsthesisState:
    """One state packet: the encoders of the DoFs that have one (`device.ENCODED_DOFS`)."""

    time: float
    encoders: np.ndarray  # (2,) hand, wrist F/E in device units


@dataclass(frozen=True)
class PolicyObservation:
    """What a policy is given: the last To frames with the encoder readings aligned to them."""

    images: np.ndarray  # (To, 96, 128, 3) uint8 RGB, oldest first
    encoders: np.ndarray  # (To, 2) encoder readings nearest in time to each frame
    times: np.ndarray  # (To,) frame times
    trigger: bool = False  # the user's "grasp now" event (the paper's EMG trigger)
    #: (To,) degrees P/S had turned since the trial began when each frame came, dead-reckoned
    #: from the commands sent (`ObservationHistory`); None where nothing summed them
    ps_turn_deg: np.ndarray | None = None

    @property
    def time(self) -> float:
        """Time of the newest frame: actions are scheduled from here."""
        return float(self.times[-1])

    def lowdim(self, ps_turn: bool) -> np.ndarray:
        """(To, 2) float32 encoder readings, then with `ps_turn` the P/S turn: a policy's
        low-dimensional input, as `data.windows.observed_lowdim` gives it in training."""
        encoders = np.asarray(self.encoders, dtype=np.float32)
        if not ps_turn:
            return encoders
        if self.ps_turn_deg is None:
            raise HannesError("the policy observes the P/S turn, but no turn was summed")
        turn = np.asarray(self.ps_turn_deg, dtype=np.float32).reshape(-1, 1)
        return np.concatenate((encoders, turn), axis=1)


@dataclass(frozen=True)
class ActionChunk:
    """Actions to run one control period apart, the first at `start_time`."""

    actions: np.ndarray  # (n, 3) device units
    start_time: float

    @classmethod
    def held(cls, action: np.ndarray, start_time: float, ticks: int = 4) -> ActionChunk:
        """One action, still valid for a few ticks: a policy that replans every tick gives
        this, so its action is not dropped as stale when inference ends after the tick."""
        return cls(np.repeat(np.asarray(action, dtype=float)[None], ticks, axis=0), start_time)

    def __post_init__(self) -> None:
        if self.actions.ndim != 2 or self.actions.shape[1] != len(DOFS) or not len(self.actions):
            raise ValueError(f"an action chunk is (n, {len(DOFS)}), got {self.actions.shape}")


@runtime_checkable
class Policy(Protocol):
    """Anything that turns observations into action chunks: the Diffusion Policy, the visual
    servo, the scripted expert, a replay of recorded actions."""

    #: frames per observation (To)
    obs_steps: int
    #: control periods between observed frames (1: consecutive)
    obs_stride: int
    #: actions executed from each chunk before replanning (Ta)
    action_steps: int
    #: False when the policy drives only the wrist and the user closes the hand
    controls_hand: bool

    def reset(self) -> None: ...

    def predict(self, observation: PolicyObservation) -> ActionChunk: ...


@runtime_checkable
class Camera(Protocol):
    def read(self) -> Frame:
        """The newest frame (the same one again if no new frame has arrived)."""
        ...


@runtime_checkable
class Clock(Protocol):
    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class Prosthesis:
    """Base of every prosthesis: `connect`, `read`, `send`, `stop`, `disconnect`, and a context
    manager that always stops and disconnects, whatever ends the block."""

    #: the device takes integer commands (the real Hannes); the safety filter rounds for it
    integer_commands: bool = False

    def connect(self) -> None:
        pass

    def read(self) -> ProsthesisState:
        raise NotImplementedError

    def send(self, command: np.ndarray) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        """P/S velocity 0, positions held where they are now."""
        raise NotImplementedError

    def disconnect(self) -> None:
        pass

    def __enter__(self) -> Prosthesis:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        try:
            with contextlib.suppress(LinkLost):  # nothing more can be sent
                self.stop()
        finally:
            self.disconnect()
