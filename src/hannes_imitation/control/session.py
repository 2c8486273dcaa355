"""Sessions of trials on one device: `hannes record` (keyboard teleoperation, written as raw
recordings) and `hannes deploy` (a policy, written to a trial store).

A session owns the device for its whole length, so the prosthesis is stopped and disconnected
however it ends. Trials start and stop on Enter, as in the authors' deployment; between trials
the user positions the hand with the keys. In the simulation every trial is a new scene, and the
keys can come from a script or from the scripted expert playing the keyboard.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data.raw import RawDemoWriter
from ..device import DOFS, ENCODED_DOFS, TRIAL_START_KEY
from ..errors import HannesError
from .controller import Controller, ControllerOptions, Tick, UserInput
from .interfaces import Camera, Clock, Prosthesis
from .teleop import KeyEvent, Teleop


class KeyboardUser(UserInput):
    """The user at the keyboard: take-over commands and Enter to stop the trial."""

    def __init__(self, keys, teleop: Teleop, inner: UserInput | None = None):
        self.keys, self.teleop, self.inner = keys, teleop, inner or UserInput()
        self._now = 0.0

    def overrides(self, now: float, last_command: np.ndarray) -> dict[int, float]:
        self._now = now
        self.teleop.feed(self.keys.poll(now))
        return {
            **self.inner.overrides(now, last_command),
            **self.teleop.overrides(now, last_command),
        }

    def stop_requested(self) -> bool:
        return self.teleop.take_enter()

    def trigger(self, now: float) -> bool:
        return self.inner.trigger(now)


@dataclass
class Device:
    """What a session runs on; `next_trial()` prepares the next trial (a new scene in the
    simulation) and returns its label."""

    prosthesis: Prosthesis
    camera: Camera
    clock: Clock
    keys: object
    next_trial: Callable[[int], dict]
    user: Callable[[], UserInput] = UserInput
    should_end: Callable[[], str | None] = lambda: None
    close: Callable[[], None] = lambda: None
    simulated: bool = False


class EnterEachTrial:
    """Keys that only press Enter, once per trial start (a simulated deploy session)."""

    def __init__(self):
        self.pending = False

    def new_trial(self) -> None:
        self.pending = True

    def poll(self, now: float) -> list[KeyEvent]:
        if self.pending:
            self.pending = False
            return [KeyEvent(now, TRIAL_START_KEY, True)]
        return []


def wait_for_enter(device: Device, teleop: Teleop, controller_options: ControllerOptions) -> None:
    """Between trials: the user positions the hand with the keys until Enter."""
    user = KeyboardUser(device.keys, teleop)
    hold = Controller(
        None,
        device.prosthesis,
        device.camera,
        device.clock,
        ControllerOptions(limits=controller_options.limits, episode_s=float("inf")),
        user=user,
    )
    # the hold loop ends when Enter is pressed (stop_requested consumes it)
    hold.run_trial()


@dataclass
class SessionReport:
    trials: list[dict] = field(default_factory=list)


def run_session(
    device: Device,
    policy,
    trials: int,
    options: ControllerOptions,
    on_trial_start: Callable[[int, dict], tuple[Callable[[Tick], None], Callable]],
    on_trial_end: Callable[[int, dict, object], None],
) -> SessionReport:
    """`trials` trials, each started and stopped by Enter; the device stopped however it ends."""
    report = SessionReport()
    teleop = Teleop()
    with device.prosthesis:
        try:
            for index in range(trials):
                label = device.next_trial(index)
                if not device.simulated:
                    print(f"trial {index + 1}/{trials}: position the hand, then press Enter")
                wait_for_enter(device, teleop, options)
                on_tick, on_chunk = on_trial_start(index, label)
                controller = Controller(
                    policy,
                    device.prosthesis,
                    device.camera,
                    device.clock,
                    options,
                    user=KeyboardUser(device.keys, teleop, device.user()),
                    on_tick=on_tick,
                    on_chunk=on_chunk,
                    should_end=device.should_end,
                )
                result = controller.run_trial()
                on_trial_end(index, label, result)
                report.trials.append({**label, **result.summary()})
                if result.end.startswith("link lost"):
                    raise HannesError(f"trial {index}: {result.end}")
        finally:
            device.close()
    return report


def raw_recorder(out_dir: Path):
    """Hooks that write each teleoperated trial as one raw recording (frames, hand stream)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    writers: dict[int, RawDemoWriter] = {}
    last_frame: dict[int, float] = {}

    def start(index: int, label: dict):
        path = out_dir / f"demo_{index:03d}_{label.get('object', 'object')}.zarr"
        if path.exists():
            raise HannesError(f"{path} exists: record into a new --out folder")
        writers[index] = RawDemoWriter(path, label)

        def on_tick(tick: Tick) -> None:
            writer = writers[index]
            writer.add_states(
                tick.time,
                {d.name: tick.command[i] for i, d in enumerate(DOFS)},
                {d.name: tick.encoders[i] for i, d in enumerate(ENCODED_DOFS)},
            )
            if tick.frame is not None and tick.frame.time > last_frame.get(index, -np.inf):
                if tick.frame.raw is None:
                    raise HannesError("raw recording needs raw camera frames")
                writer.add_frames(tick.frame.time, tick.frame.raw)
                last_frame[index] = tick.frame.time

        return on_tick, None

    def end(index: int, label: dict, result) -> None:
        writer = writers.pop(index)
        if result.ticks < 2 or result.end == "sim_invalid":
            writer.abort()
            print(f"trial {index} not kept ({result.ticks} ticks, {result.end})")
            return
        print(f"recorded {writer.close()} ({result.ticks} ticks, {result.end})")

    return start, end
