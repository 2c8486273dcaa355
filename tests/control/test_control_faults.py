"""Fault injection: whatever the policy, sensors or link do, what reaches the hand is safe.

Each case runs over many seeds with the fault at a random moment. Asserted every time: every
command sent is finite and within the bounds; hand and F/E never jump more than the rate limit;
after a stall P/S is 0 within 2 ticks; `stop()` is called on every way out.
"""

from __future__ import annotations

import numpy as np
import pytest

from hannes_imitation.control.controller import Controller, ControllerOptions
from hannes_imitation.control.fakes import FakeCamera, FakeClock, FakeProsthesis, FaultyPolicy
from hannes_imitation.control.safety import PS_INDEX, SafetyLimits
from hannes_imitation.device import CONTROL_PERIOD_S, DOFS, wrist_ps_turn_deg

SEEDS = range(20)
LOW = np.array([d.low for d in DOFS])
HIGH = np.array([d.high for d in DOFS])
DT = CONTROL_PERIOD_S


def run(seed, *, policy=None, camera=None, prosthesis=None, clock=None, **options):
    clock = clock or FakeClock()
    camera = camera or FakeCamera(clock)
    prosthesis = prosthesis or FakeProsthesis(clock)
    policy = policy or FaultyPolicy(seed)
    controller = Controller(
        policy, prosthesis, camera, clock, ControllerOptions(episode_s=3.0, **options)
    )
    with prosthesis:
        result = controller.run_trial()
    return result, prosthesis


LIMITS = SafetyLimits()


def assert_safe(prosthesis: FakeProsthesis, limits: SafetyLimits = LIMITS):
    commands = np.array([c for _, c in prosthesis.sent])
    assert len(commands)
    assert np.all(np.isfinite(commands))
    assert np.all(commands >= LOW) and np.all(commands <= HIGH)
    steps = np.abs(np.diff(commands[:, :PS_INDEX], axis=0))
    assert steps.max() <= limits.max_position_step + 1e-9
    assert prosthesis.stops, "stop() was not called"


def ps_after(prosthesis: FakeProsthesis, t: float) -> np.ndarray:
    return np.array([c[PS_INDEX] for time, c in prosthesis.sent if time >= t - 1e-9])


def random_time(seed: int) -> float:
    return round(np.random.default_rng(seed).uniform(0.3, 2.5) / DT) * DT


@pytest.mark.parametrize("bad", ["nan", "inf", "range"])
def test_bad_actions_never_reach_the_hand(bad):
    for seed in SEEDS:
        result, prosthesis = run(seed, policy=FaultyPolicy(seed, bad=bad))
        assert_safe(prosthesis)
        assert result.end == "time limit"
        reason = {"nan": "non-finite", "inf": "non-finite", "range": "out of range"}[bad]
        assert any(r.startswith(reason) for r in result.interventions)


def test_integer_device_gets_rounded_commands_within_bounds():
    for seed in SEEDS:
        clock = FakeClock()
        prosthesis = FakeProsthesis(clock, integer_commands=True)
        run(seed, policy=FaultyPolicy(seed, bad="range"), prosthesis=prosthesis, clock=clock)
        commands = np.array([c for _, c in prosthesis.sent])
        assert np.array_equal(commands, np.round(commands))
        assert_safe(prosthesis)


def test_camera_stall_stops_rotation_within_two_ticks():
    for seed in SEEDS:
        clock = FakeClock()
        stall = random_time(seed)  # the last new frame is the one before this tick
        result, prosthesis = run(seed, camera=FakeCamera(clock, stall_at=stall), clock=clock)
        assert_safe(prosthesis)
        last_frame = stall - DT
        assert np.all(ps_after(prosthesis, last_frame + 2 * DT) == 0)
        assert result.interventions.get("stale camera frame", 0) > 0


def test_frames_out_of_order_are_not_used():
    for seed in SEEDS:
        clock = FakeClock()
        times = tuple(random_time(seed + k) for k in range(3))
        result, prosthesis = run(seed, camera=FakeCamera(clock, out_of_order_at=times), clock=clock)
        assert_safe(prosthesis)
        assert result.end == "time limit"


def test_encoder_dropout_stops_rotation_within_two_ticks():
    for seed in SEEDS:
        clock = FakeClock()
        start = random_time(seed)
        prosthesis = FakeProsthesis(clock, dropout=(start, start + 0.4))
        result, prosthesis = run(seed, prosthesis=prosthesis, clock=clock)
        assert_safe(prosthesis)
        during = [
            c[PS_INDEX] for t, c in prosthesis.sent if start + DT - 1e-9 <= t < start + 0.4 - DT / 2
        ]
        assert during and np.all(np.array(during) == 0)
        assert result.interventions["stale encoder reading"] > 0


def test_inference_slower_than_a_chunk_stops_rotation():
    for seed in SEEDS:
        latency = np.random.default_rng(seed).uniform(0.25, 0.6)
        result, prosthesis = run(seed, latency=latency)
        assert_safe(prosthesis)
        assert result.interventions.get("inference overrun", 0) > 0
        # whenever a request is older than the limit, P/S is 0
        limit = SafetyLimits().max_inference_s
        first_overrun = limit + DT  # the first request goes at t = DT (two frames needed)
        ps = ps_after(prosthesis, first_overrun + DT)
        assert ps[0] == 0


def test_link_lost_mid_trial_ends_the_trial_and_stop_is_attempted():
    for seed in SEEDS:
        clock = FakeClock()
        lost = random_time(seed)
        prosthesis = FakeProsthesis(clock, link_lost_at=lost)
        result, prosthesis = run(seed, prosthesis=prosthesis, clock=clock)
        assert result.end.startswith("link lost")
        assert_safe(prosthesis)
        assert all(t < lost for t, _ in prosthesis.sent)
        assert not prosthesis.connected


def test_policy_exception_stops_at_once():
    for seed in SEEDS:
        raise_at = 1 + seed % 5
        result, prosthesis = run(seed, policy=FaultyPolicy(seed, raise_at=raise_at))
        assert result.end.startswith("policy failed: RuntimeError")
        assert_safe(prosthesis)
        assert prosthesis.sent[-1][1][PS_INDEX] == 0
        assert prosthesis.stops[-1] <= prosthesis.sent[-2][0] + DT


def test_ctrl_c_stops_and_disconnects():
    for seed in SEEDS:
        clock = FakeClock(interrupt_at=random_time(seed))
        prosthesis = FakeProsthesis(clock)
        with pytest.raises(KeyboardInterrupt):
            run(seed, prosthesis=prosthesis, clock=clock)
        assert_safe(prosthesis)
        assert prosthesis.sent[-1][1][PS_INDEX] == 0
        assert not prosthesis.connected


def test_threaded_inference_overrun_stops_rotation():
    """The device path: a policy whose inference blocks well past a chunk."""
    import threading

    release = threading.Event()

    class BlockingPolicy(FaultyPolicy):
        def predict(self, observation):
            if self.calls >= 2:
                release.wait(timeout=5)
            return super().predict(observation)

    clock = FakeClock()
    prosthesis = FakeProsthesis(clock)
    controller = Controller(
        BlockingPolicy(0),
        prosthesis,
        FakeCamera(clock),
        clock,
        ControllerOptions(episode_s=2.0, threaded=True),
        on_tick=lambda tick: tick.time > 1.5 and release.set(),
    )
    with prosthesis:
        result = controller.run_trial()
    release.set()
    assert_safe(prosthesis)
    assert result.interventions.get("inference overrun", 0) > 0


@pytest.mark.parametrize("reading", [np.nan, 1e6, -50.0])
def test_a_hand_encoder_that_reads_wrong_under_relative_hand_actions_stays_safe(reading):
    """A policy whose hand actions are offsets from the hand's encoder (`relative_hand_action`)
    follows that reading: a broken encoder (NaN, far out of range, negative, still fresh) must
    still give finite commands within bounds and rate limits. A NaN reading makes the next
    chunk NaN (the encoder is an input too): from there on P/S is held at 0."""
    import torch

    from hannes_imitation.bench import random_policy
    from hannes_imitation.control.policies import DiffusionPolicyRunner
    from hannes_imitation.policy.config import PolicyConfig

    torch.manual_seed(0)
    config = PolicyConfig(image_shape=(32, 32), down_dims=(16, 32), relative_hand_action=True)
    model = random_policy(config)
    for seed in range(2):
        clock = FakeClock()
        start = random_time(seed)
        prosthesis = FakeProsthesis(clock, misread=(start, reading))
        policy = DiffusionPolicyRunner(model, seed=seed)
        result, prosthesis = run(seed, policy=policy, prosthesis=prosthesis, clock=clock)
        assert_safe(prosthesis)
        assert result.end == "time limit"
        if np.isnan(reading):
            caught = [t for t, why in result.intervention_log if why == "non-finite wrist_PS"]
            assert caught and caught[0] <= start + (config.action_steps + 1) * DT + 1e-9
            assert np.all(ps_after(prosthesis, caught[0]) == 0)


class RecordingPolicy(FaultyPolicy):
    """`FaultyPolicy`, keeping every observation it was given."""

    def reset(self) -> None:
        super().reset()
        self.observations = []

    def predict(self, observation):
        self.observations.append(observation)
        return super().predict(observation)


def test_the_dead_reckoned_ps_turn_sums_what_was_sent_through_a_dropout_and_per_trial():
    """The turn a policy observes is the sum of the P/S commands the hand was sent before each
    frame, zeros of a stall included (the wrist stopped, so does the sum), from 0 each trial."""
    for seed in SEEDS[:5]:
        clock = FakeClock()
        start = random_time(seed)
        prosthesis = FakeProsthesis(clock, dropout=(start, start + 0.4))
        policy = RecordingPolicy(seed, bad="range")
        options = ControllerOptions(episode_s=3.0)
        controller = Controller(policy, prosthesis, FakeCamera(clock), clock, options)
        with prosthesis:
            for _ in range(2):
                first = len(prosthesis.sent)
                controller.run_trial()
                sent = prosthesis.sent[first:]
                after = [o for o in policy.observations if o.time > start + 0.4]
                assert after, "no observation after the dropout"
                for observation in policy.observations:
                    for time, turn in zip(observation.times, observation.ps_turn_deg, strict=True):
                        summed = sum(
                            wrist_ps_turn_deg(c[PS_INDEX], DT) for t, c in sent if t < time - 1e-9
                        )
                        assert turn == pytest.approx(summed, abs=1e-6)
                start += 3.0  # the second trial's dropout, at the same moment of the trial
                prosthesis.dropout = (start, start + 0.4)
        assert_safe(prosthesis)
