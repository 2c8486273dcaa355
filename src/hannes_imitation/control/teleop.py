"""Keyboard teleoperation with the authors' key map (`device.TELEOP_KEYS`).

`Teleop` turns key events into per-DoF commands: step keys move a position set-point by their
value per press (OS auto-repeat gives repeated presses), hold keys set a velocity while held and
0 on release. During a policy's trial the same commands are a take-over: a DoF the user touched
belongs to the user for `takeover_s` after the last key event, and the user's command wins.
Enter (`device.TRIAL_START_KEY`) starts and stops trials. Events come from a `KeySource`: the
real keyboard (pynput, on the device) or a script (simulation and tests).
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..device import DOFS, TELEOP_KEYS, TRIAL_START_KEY, KeyAction
from ..errors import HannesError

TAKEOVER_S = 1.0


@dataclass(frozen=True)
class KeyEvent:
    time: float
    key: str
    pressed: bool  # False: released


class KeySource(Protocol):
    def poll(self, now: float) -> list[KeyEvent]:
        """Events up to time `now`, oldest first, each returned once."""
        ...


class ScriptedKeys:
    """Key events from a list (time, key, pressed), handed out when the clock passes them."""

    def __init__(self, events: Iterable[KeyEvent | tuple]):
        self._events = sorted(
            (e if isinstance(e, KeyEvent) else KeyEvent(*e) for e in events),
            key=lambda e: e.time,
        )
        self._next = 0

    def poll(self, now: float) -> list[KeyEvent]:
        due = []
        while self._next < len(self._events) and self._events[self._next].time <= now + 1e-9:
            due.append(self._events[self._next])
            self._next += 1
        return due

    def new_trial(self) -> None:
        """Replay the script from its start (times are from the start of each trial)."""
        self._next = 0

    @property
    def exhausted(self) -> bool:
        return self._next >= len(self._events)


class PynputKeys:
    """The real keyboard, as the authors read it (pynput); needs a display or input device."""

    def __init__(self, clock):
        try:
            from pynput import keyboard
        except Exception as exc:  # ImportError, or no X display for its backend
            raise HannesError(
                f"keyboard input needs pynput and a keyboard/display ({exc}); pip install pynput"
            ) from exc
        self._clock = clock
        self._lock = threading.Lock()
        self._pending: list[KeyEvent] = []
        self._listener = keyboard.Listener(
            on_press=lambda k: self._add(k, True), on_release=lambda k: self._add(k, False)
        )
        self._listener.start()

    def _add(self, key, pressed: bool) -> None:
        name = getattr(key, "char", None) or getattr(key, "name", None)
        if name:
            with self._lock:
                self._pending.append(KeyEvent(self._clock.now(), str(name).lower(), pressed))

    def poll(self, now: float) -> list[KeyEvent]:
        with self._lock:
            due, self._pending = self._pending, []
        return due

    def close(self) -> None:
        self._listener.stop()


class Teleop:
    """Key state -> user commands by DoF index; counts Enter presses."""

    def __init__(self, takeover_s: float = TAKEOVER_S):
        self.takeover_s = takeover_s
        self._velocity: dict[int, float] = {}  # held velocity keys' values by DoF
        self._held: dict[str, int] = {}  # held velocity key -> DoF index
        self._steps: dict[int, float] = {}  # step presses not yet applied, by DoF
        self._last_touch: dict[int, float] = {}
        self.enter_presses = 0

    def feed(self, events: Iterable[KeyEvent]) -> None:
        for event in events:
            if event.key == TRIAL_START_KEY:
                self.enter_presses += event.pressed
                continue
            binding = TELEOP_KEYS.get(event.key)
            if binding is None:
                continue
            dof = DOFS.index(binding.dof)
            self._last_touch[dof] = event.time
            if binding.action is KeyAction.STEP:
                if event.pressed:
                    self._steps[dof] = self._steps.get(dof, 0.0) + binding.value
            elif event.pressed:
                self._held[event.key] = dof
                self._velocity[dof] = binding.value
            elif self._held.pop(event.key, None) is not None:
                # released: 0 unless the opposite key is still held
                self._velocity[dof] = next(
                    (TELEOP_KEYS[k].value for k, d in self._held.items() if d == dof), 0.0
                )

    def take_enter(self) -> bool:
        """True once per Enter press."""
        if self.enter_presses:
            self.enter_presses -= 1
            return True
        return False

    def overrides(self, now: float, last_command: np.ndarray) -> dict[int, float]:
        """The user's commands for the DoFs the user is driving now (relative to what was last
        sent, so a step key moves the set-point the hand actually has)."""
        commands = {}
        for dof, delta in self._steps.items():
            commands[dof] = float(last_command[dof] + delta)
        self._steps = {}
        for dof, value in self._velocity.items():
            if value or now - self._last_touch.get(dof, -np.inf) < self.takeover_s:
                commands[dof] = value
        for dof, touched in self._last_touch.items():
            if dof not in commands and now - touched < self.takeover_s:
                commands[dof] = float(last_command[dof])  # user holds it where it is
        return commands
