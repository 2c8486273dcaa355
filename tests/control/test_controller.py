"""The controller's scheduling: alignment, chunk timing, replanning, latency, take-over."""

from __future__ import annotations

import numpy as np
import pytest

from hannes_imitation.control.controller import (
    Controller,
    ControllerOptions,
    ObservationHistory,
    UserInput,
)
from hannes_imitation.control.fakes import FakeCamera, FakeClock, FakeProsthesis
from hannes_imitation.control.inference import Plan
from hannes_imitation.control.interfaces import ActionChunk, Frame
from hannes_imitation.control.safety import SafetyFilter, SafetyLimits, round_half_up
from hannes_imitation.control.teleop import ScriptedKeys, Teleop
from hannes_imitation.device import CAMERA, CONTROL_PERIOD_S, TELEOP_KEYS

DT = CONTROL_PERIOD_S


class CountingPolicy:
    """Chunk k holds the value 10 + k on every DoF's position, P/S 0; records its inputs."""

    obs_steps, obs_stride, action_steps, controls_hand = 2, 1, 4, True

    def __init__(self, horizon: int = 7):
        self.horizon = horizon
        self.observations = []

    def reset(self):
        self.observations.clear()

    def predict(self, observation):
        self.observations.append(observation)
        k = len(self.observations)
        actions = np.tile([10.0 + k, 20.0 + k, 0.0], (self.horizon, 1))
        actions[:, 0] += np.arange(self.horizon) * 0.01  # which index ran
        return ActionChunk(actions, observation.time)


def run(policy, seconds=1.0, **options):
    clock = FakeClock()
    prosthesis = FakeProsthesis(clock)
    limits = SafetyLimits(max_position_step=100.0)
    controller = Controller(
        policy,
        prosthesis,
        FakeCamera(clock),
        clock,
        ControllerOptions(episode_s=seconds, limits=limits, **options),
    )
    with prosthesis:
        result = controller.run_trial()
    return result, prosthesis


def test_frames_pair_with_the_nearest_encoder_reading_not_the_last_packets():
    history = ObservationHistory(2)
    image = np.zeros(CAMERA.policy_shape, np.uint8)
    for t in np.arange(0, 0.2, 0.01):  # encoders at 100 Hz, value = time
        history.add_state(t, np.array([t, t]))
    history.add_frame(Frame(0.05, image))
    history.add_frame(Frame(0.10, image))
    obs = history.observation()
    np.testing.assert_allclose(obs.encoders[:, 0], [0.05, 0.10])
    assert obs.time == pytest.approx(0.10)


def test_a_strided_history_observes_frames_stride_ticks_apart_ending_at_the_newest():
    history = ObservationHistory(3, obs_stride=2)
    history.add_state(0.0, np.zeros(2))
    for k in range(6):
        history.add_frame(Frame(0.05 * k, np.full(CAMERA.policy_shape, k, np.uint8)))
        # (To - 1) x stride + 1 = 5 ticks of frames before the first observation
        assert (history.observation() is None) == (k < 4)
    obs = history.observation()
    np.testing.assert_allclose(obs.times, [0.05, 0.15, 0.25])
    assert [int(image[0, 0, 0]) for image in obs.images] == [1, 3, 5]


def test_out_of_order_and_repeated_frames_are_not_kept():
    history = ObservationHistory(2)
    image = np.zeros(CAMERA.policy_shape, np.uint8)
    assert history.add_frame(Frame(0.1, image))
    assert not history.add_frame(Frame(0.1, image))
    assert not history.add_frame(Frame(0.05, image))
    assert history.out_of_order == 1 and len(history.frames) == 1


def test_replans_after_ta_actions_executed_from_index_to_minus_1():
    policy = CountingPolicy()
    result, prosthesis = run(policy, seconds=1.0)
    commands = np.array([c for _, c in prosthesis.sent[:-1]])
    # tick 0: one frame only, nothing to do; then chunk 1 runs 4 actions, chunk 2 runs 4, ...
    assert np.all(commands[1:5, 1] == 21) and np.all(commands[5:9, 1] == 22)
    np.testing.assert_allclose(commands[1:5, 0] % 1, [0.0, 0.01, 0.02, 0.03], atol=1e-9)
    assert len(policy.observations) == -(-(result.ticks - 1) // 4)  # ceil


def test_late_chunk_skips_its_stale_actions():
    plan = Plan(ActionChunk(np.arange(7.0)[:, None].repeat(3, 1), 0.0), 0.0, 0.1)
    assert plan.action_at(0.1)[0] == 2  # 2 ticks late: index 2, not 0
    assert plan.action_at(0.15)[0] == 3
    assert plan.action_at(0.35) is None  # past the chunk's end


def test_charged_latency_delays_the_chunk_and_world_keeps_moving():
    policy = CountingPolicy()
    _, prosthesis = run(policy, seconds=1.0, latency=0.1)  # two ticks
    commands = np.array([c for _, c in prosthesis.sent[:-1]])
    # requested at tick 1, ready at tick 3, its actions for ticks 1..2 dropped: index 2 first
    assert commands[3, 1] == 21
    np.testing.assert_allclose(commands[3, 0] % 1, 0.02, atol=1e-9)
    assert np.all(commands[1:3, 2] == 0)  # nothing to run while waiting: held


def test_threaded_inference_asks_early_so_commands_do_not_pause():
    """On wall time, with a fast policy, every tick after the first chunk has an action."""
    from hannes_imitation.control.hardware import WallClock

    clock = WallClock()
    prosthesis = FakeProsthesis(clock)
    controller = Controller(
        CountingPolicy(),
        prosthesis,
        FakeCamera(clock),
        clock,
        ControllerOptions(
            episode_s=1.5,
            threaded=True,
            expected_latency_s=0.01,
            limits=SafetyLimits(max_position_step=100.0),
        ),
    )
    with prosthesis:
        result = controller.run_trial()
    assert result.ticks >= 25
    assert result.interventions.get("no action available", 0) <= 3  # before the first chunk
    assert len(result.latencies_s) >= result.ticks // 4 - 1


def test_user_keys_win_over_the_policy():
    class Keys(UserInput):
        def __init__(self):
            self.teleop = Teleop()
            self.keys = ScriptedKeys([(0.3, "z", True), (0.6, "z", False), (0.4, "q", True)])

        def overrides(self, now, last):
            self.teleop.feed(self.keys.poll(now))
            return self.teleop.overrides(now, last)

    clock = FakeClock()
    prosthesis = FakeProsthesis(clock)
    controller = Controller(
        CountingPolicy(),
        prosthesis,
        FakeCamera(clock),
        clock,
        ControllerOptions(episode_s=2.0, limits=SafetyLimits(max_position_step=100.0)),
        user=Keys(),
    )
    with prosthesis:
        controller.run_trial()
    sent = {round(t, 3): c for t, c in prosthesis.sent[:-1]}
    assert sent[0.3][2] == TELEOP_KEYS["z"].value and sent[0.55][2] == TELEOP_KEYS["z"].value
    assert sent[0.6][2] == 0.0  # released
    assert sent[0.4][0] == pytest.approx(sent[0.35][0] + TELEOP_KEYS["q"].value)
    # the user keeps P/S for the take-over time after releasing, then the policy has it back
    assert all(sent[round(t, 3)][2] == 0 for t in np.arange(0.6, 1.55, DT))


def test_teleop_map_matches_the_authors_keys():
    teleop = Teleop(takeover_s=0.0)
    last = np.array([50.0, 50.0, 0.0])
    for key, expected in {"q": (0, 53), "w": (0, 47), "a": (1, 47), "s": (1, 53)}.items():
        teleop.feed([type("E", (), {"time": 0.0, "key": key, "pressed": True})()])
        assert teleop.overrides(0.0, last)[expected[0]] == expected[1]
    from hannes_imitation.control.teleop import KeyEvent

    teleop.feed([KeyEvent(0, "x", True)])
    assert teleop.overrides(0.0, last)[2] == -30
    teleop.feed([KeyEvent(0, "z", True), KeyEvent(0, "x", False)])
    assert teleop.overrides(0.0, last)[2] == 30
    teleop.feed([KeyEvent(0, "enter", True)])
    assert teleop.take_enter() and not teleop.take_enter()


def test_rounding_is_to_nearest_never_truncation():
    np.testing.assert_array_equal(
        round_half_up(np.array([2.5, 2.49, -2.5, -0.4, 29.6])), [3, 2, -3, -0.0, 30]
    )
    safety = SafetyFilter(SafetyLimits(), np.array([10.0, 20.0]), integer_commands=True)
    assert list(safety.apply(0.0, np.array([12.6, 19.5, -29.7]))) == [13, 20, -30]


def test_filter_limits_each_dof():
    safety = SafetyFilter(SafetyLimits(max_position_step=5), np.array([50.0, 50.0]))
    out = safety.apply(0.0, np.array([90.0, -20.0, 100.0]))
    assert list(out) == [55.0, 45.0, 30.0]
    assert {"rate limit hand", "rate limit wrist_FE", "out of range wrist_PS"} <= set(
        safety.interventions.counts
    )
    held = safety.apply(0.05, np.array([np.nan, 47.0, np.inf]))
    assert list(held) == [55.0, 47.0, 0.0]
    assert safety.apply(0.1, np.array([55.0, 47.0, 20.0]), faults=["stale camera frame"])[2] == 0
