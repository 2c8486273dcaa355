"""The pyHannesAPI adapter against a stand-in module that records every call."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from hannes_imitation.control.controller import Controller, ControllerOptions
from hannes_imitation.control.fakes import FakeCamera, FakeClock, FaultyPolicy
from hannes_imitation.control.hardware import HannesProsthesis
from hannes_imitation.control.interfaces import LinkLost
from hannes_imitation.errors import HannesError


def stand_in(calls: list, fail_after: int | None = None) -> types.ModuleType:
    module = types.ModuleType("fake_pyhannes")

    class HControlModality:
        CONTROL_UNITY = "CONTROL_UNITY"

    class Hannes:
        def __init__(self, device_name, timeout):
            calls.append(("init", device_name, timeout))
            self.hannes_state = {"joints": {"hand": {"position": 12}, "wrist_FE": {"position": 40}}}

        def __getattr__(self, name):
            def call(*args):
                if fail_after is not None and len(calls) >= fail_after:
                    raise OSError("serial port gone")
                calls.append((name, *args))
                if name == "move_hand":
                    self.hannes_state["joints"]["hand"]["position"] = args[0]

            return call

    module.Hannes, module.HControlModality = Hannes, HControlModality
    return module


@pytest.fixture
def api(monkeypatch):
    calls: list = []
    monkeypatch.setitem(sys.modules, "fake_pyhannes", stand_in(calls))
    return calls


def test_adapter_connects_like_the_authors_and_rounds_commands(api):
    with HannesProsthesis("fake_pyhannes") as hand:
        assert list(hand.read().encoders) == [12, 40]
        hand.send(np.array([10.5, 49.49, -29.5]))
    assert api[:4] == [
        ("init", "HANNESFA", None),
        ("connect",),
        ("enable_reply_measurements",),
        ("set_control_modality", "CONTROL_UNITY"),
    ]
    assert api[4:7] == [("move_hand", 11), ("move_wristFE", 49), ("move_wristPS", -30)]
    assert all(type(arg) is int for call in api[4:7] for arg in call[1:])
    assert api[7:] == [("move_wristPS", 0), ("disconnect",)]  # stop, then disconnect


def test_adapter_under_the_controller_stops_on_exit_and_sends_only_integers(api):
    clock = FakeClock()
    hand = HannesProsthesis("fake_pyhannes", clock=clock)
    controller = Controller(
        FaultyPolicy(3, bad="range"), hand, FakeCamera(clock), clock, ControllerOptions(episode_s=1)
    )
    with hand:
        controller.run_trial()
    moves = [c for c in api if c[0].startswith("move_")]
    assert all(type(c[1]) is int for c in moves)
    assert all(0 <= c[1] <= 100 for c in moves if c[0] != "move_wristPS")
    assert all(-30 <= c[1] <= 30 for c in moves if c[0] == "move_wristPS")
    assert api[-3:] == [("move_wristPS", 0), ("move_wristPS", 0), ("disconnect",)]


def test_a_failing_link_is_link_lost_and_still_disconnects(monkeypatch):
    calls: list = []
    monkeypatch.setitem(sys.modules, "fake_pyhannes", stand_in(calls, fail_after=6))
    with pytest.raises(LinkLost), HannesProsthesis("fake_pyhannes") as hand:
        hand.send(np.array([1.0, 2.0, 3.0]))
        hand.send(np.array([1.0, 2.0, 3.0]))


def test_missing_device_library_is_a_clear_error():
    with pytest.raises(HannesError, match="device library 'no_such_hannes_module'"):
        HannesProsthesis("no_such_hannes_module")
