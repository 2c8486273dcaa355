"""Perturbed demonstrations (DART): the windows, the executed commands, the recorded ones."""

import numpy as np
import pytest

from hannes_imitation.data.ps_turn import received_ps_commands, turn_before_each_step
from hannes_imitation.device import WRIST_FE, WRIST_PS, WRIST_PS_RANGE_DEG
from hannes_imitation.errors import HannesError
from hannes_imitation.sim.collect import CONTROL_PERIOD_S, collect, run_demo
from hannes_imitation.sim.perturbation import (
    CREEP_DURATION_S,
    CREEP_END_BEFORE_ARRIVAL_S,
    CREEP_UNITS,
    FE_OFFSET_UNITS,
    HAND_DELAY_S,
    LATEST_END_BEFORE_ARRIVAL_S,
    STALL_AFTER_TURN_S,
    STALL_DURATION_S,
    WINDOW_S,
    HandCreep,
    HandDelay,
    LateWristTurn,
    TurnStall,
    WristPerturbation,
)


def test_the_window_ends_a_second_before_arrival_and_turns_where_the_joint_has_room():
    rng = np.random.default_rng(0)
    for _ in range(200):
        p = WristPerturbation.draw(rng, earliest_s=0.3, arrival_s=4.0, ps_plan_deg=80.0)
        assert 0.3 <= p.start_s <= 4.0 - LATEST_END_BEFORE_ARRIVAL_S - WINDOW_S[1]
        assert WINDOW_S[0] <= p.duration_s <= WINDOW_S[1]
        assert abs(p.fe_offset) <= FE_OFFSET_UNITS
        assert p.ps == WRIST_PS.low  # 80° + a 13° turn would pass the +90° end stop
    ways = {WristPerturbation.draw(rng, 0.3, 4.0, ps_plan_deg=0.0).ps for _ in range(50)}
    assert ways == {WRIST_PS.low, WRIST_PS.high}
    # an arrival too soon for a window still gives one, at the earliest moment
    assert WristPerturbation.draw(rng, 0.3, 1.0, 0.0).start_s == 0.3
    assert WRIST_PS_RANGE_DEG == (-90.0, 90.0)


def test_the_executed_command_is_disturbed_inside_the_window_only():
    p = WristPerturbation(start_s=1.0, duration_s=0.3, ps=WRIST_PS.high, fe_offset=-12.0)
    command = np.array([40.0, 5.0, -30.0])
    assert p.executed(0.95, command) is command
    assert p.executed(1.3, command) is command
    hand, fe, ps = p.executed(1.1, command)
    assert (hand, fe, ps) == (40.0, WRIST_FE.low, WRIST_PS.high)  # F/E clipped at its bound


def test_the_hand_is_kept_open_until_the_release_only():
    rng = np.random.default_rng(1)
    delays = [HandDelay.draw(rng, arrival_s=3.0) for _ in range(100)]
    assert all(HAND_DELAY_S[0] <= d.delay_s <= HAND_DELAY_S[1] for d in delays)
    assert all(d.release_s == pytest.approx(2.9 + d.delay_s) for d in delays)
    delay = HandDelay(release_s=3.5, delay_s=0.6)
    np.testing.assert_array_equal(delay.executed(3.4, np.array([30.0, 50.0, 30.0])), [0, 50, 30])
    command = np.array([30.0, 50.0, 30.0])
    assert delay.executed(3.5, command) is command


def test_a_creep_ends_well_before_the_arrival_and_never_before_the_reaction():
    rng = np.random.default_rng(0)
    for _ in range(200):
        creep = HandCreep.draw(rng, earliest_s=0.3, arrival_s=3.0)
        end_s = creep.start_s + creep.duration_s
        assert creep.start_s >= 0.3 and creep.duration_s <= CREEP_DURATION_S[1]
        assert 3.0 - CREEP_END_BEFORE_ARRIVAL_S[1] <= end_s <= 3.0 - CREEP_END_BEFORE_ARRIVAL_S[0]
        assert CREEP_UNITS[0] <= creep.units <= CREEP_UNITS[1]
    assert HandCreep.LABEL != HandDelay.LABEL


def test_inside_the_creep_the_hand_receives_the_push_and_never_less_than_the_command():
    creep = HandCreep(start_s=1.0, duration_s=0.5, units=10.0)
    np.testing.assert_array_equal(creep.executed(1.2, np.array([0.0, 40.0, 30.0])), [10, 40, 30])
    np.testing.assert_array_equal(creep.executed(1.2, np.array([20.0, 40.0, 0.0])), [20, 40, 0])
    np.testing.assert_array_equal(creep.executed(1.6, np.array([0.0, 40.0, 0.0])), [0, 40, 0])


def test_a_crept_demo_pairs_a_partly_closed_encoder_with_the_experts_open_hand():
    scene = ("table", "013_apple", 0)
    plain = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=1.8)
    crept = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=1.8, hand_creep=1.0)
    creep = crept.label()[HandCreep.LABEL]
    # the same scene, person and wrist disturbance, and the expert's hand commands unchanged
    np.testing.assert_array_equal(plain.images[0], crept.images[0])
    assert crept.label()["wrist_perturbation"] == plain.label()["wrist_perturbation"]
    np.testing.assert_array_equal(plain.actions[:, 0], crept.actions[:, 0])
    time = np.arange(len(crept.actions)) * CONTROL_PERIOD_S
    closing_s = time[np.flatnonzero(crept.actions[:, 0] > 0)[0]]
    pushed = (crept.encoders[:, 0] > 5.0) & (time < closing_s)
    assert pushed.sum() >= 3  # the encoder reads partly closed ...
    assert np.all(crept.actions[pushed, 0] == 0.0)  # ... while the store keeps the open hand
    window_end_s = creep["start_s"] + creep["duration_s"]
    assert time[pushed].max() < window_end_s + 0.3  # and it reopens at the motor's speed
    assert np.abs(crept.encoders[(time > window_end_s + 0.3) & (time < closing_s), 0]).max() < 2
    assert crept.success and crept.sim_invalid is None


def test_a_stall_comes_just_after_the_expert_may_turn_and_holds_p_s_alone():
    rng = np.random.default_rng(0)
    for _ in range(200):
        stall = TurnStall.draw(rng, turn_from_s=1.5)
        assert 1.5 + STALL_AFTER_TURN_S[0] <= stall.start_s <= 1.5 + STALL_AFTER_TURN_S[1]
        assert STALL_DURATION_S[0] <= stall.duration_s <= STALL_DURATION_S[1]
        assert stall.ps == 0.0 and stall.fe_offset == 0.0
    assert len({TurnStall.LABEL, LateWristTurn.LABEL, WristPerturbation.LABEL}) == 3
    hand, fe, ps = TurnStall(1.0, 0.3, 0.0, 0.0).executed(1.1, np.array([20.0, 40.0, 30.0]))
    assert (hand, fe, ps) == (20.0, 40.0, 0.0)


def test_a_stalled_demo_pairs_a_turn_left_short_with_the_experts_command_to_turn_on():
    scene = ("handover", "035_power_drill", 0)
    plain = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=1.8)
    stalled = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=1.8, turn_stall=1.0)
    label = stalled.label()
    stall = label[TurnStall.LABEL]
    # the same scene, person and early disturbance
    np.testing.assert_array_equal(plain.images[0], stalled.images[0])
    assert label["wrist_perturbation"] == plain.label()["wrist_perturbation"]
    time = np.arange(len(stalled.actions)) * CONTROL_PERIOD_S
    inside = (time >= stall["start_s"]) & (time < stall["start_s"] + stall["duration_s"])
    # inside the stall the store keeps the expert turning, the dead-reckoned turn stands still
    assert np.abs(stalled.actions[inside, 2]).max() == WRIST_PS.high
    received = received_ps_commands(stalled.actions[:, 2], label)
    assert np.all(received[inside] == 0.0)
    turned = turn_before_each_step(received)
    assert np.ptp(turned[np.flatnonzero(inside)[1:]]) == 0.0
    # and the expert ends the same turn later, once the wrist is free again
    last_turn_s = [time[np.flatnonzero(d.actions[:, 2])[-1]] for d in (plain, stalled)]
    assert last_turn_s[1] > last_turn_s[0]
    plain_turned = turn_before_each_step(received_ps_commands(plain.actions[:, 2], plain.label()))
    assert turned[-1] == pytest.approx(plain_turned[-1], abs=12)  # to the same plan
    assert stalled.success and stalled.sim_invalid is None


def test_a_perturbed_demo_records_the_expert_and_executes_the_disturbance():
    demo = run_demo("table", "004_sugar_box", 0, perturb_wrist=1.0, perturb_hand=1.0)
    wrist, hand = demo.perturbations
    label = demo.label()
    assert label["wrist_perturbation"] == wrist.label() and label["hand_delay"] == hand.label()
    time = np.arange(len(demo.actions)) * CONTROL_PERIOD_S
    recorded_ps = demo.actions[:, 2]
    # the disturbance is executed, not recorded: the expert turns back against it
    assert np.any(recorded_ps[time >= wrist.start_s] == -wrist.ps)
    # F/E is pushed off the expert's set-point while the recorded command stays on it
    window = (time >= wrist.start_s + 0.2) & (time < wrist.start_s + wrist.duration_s)
    fe_gap = demo.encoders[window, 1] - demo.actions[window, 1]
    assert abs(wrist.fe_offset) > 5  # this seed's draw: large enough to see on the encoder
    assert np.median(fe_gap) * np.sign(wrist.fe_offset) > 0.5 * abs(wrist.fe_offset)
    # the recorded hand closes while the hand, kept open, still reads open
    held_open = (time >= hand.release_s - 0.3) & (time < hand.release_s)
    assert np.all(demo.actions[held_open, 0] > 10) and np.all(demo.encoders[held_open, 0] < 3)
    assert demo.success  # the expert still grasps after both


def test_demos_are_unperturbed_by_default():
    assert run_demo("table", "013_apple", 0).perturbations == ()


def test_collect_refuses_a_share_outside_0_to_1(tmp_path):
    with pytest.raises(HannesError, match="--perturb-wrist"):
        collect(["table"], ["013_apple"], 1, tmp_path / "s.zarr", perturb_wrist=1.5)
    with pytest.raises(HannesError, match="--perturb-hand"):
        collect(["table"], ["013_apple"], 1, tmp_path / "s.zarr", perturb_hand=-0.1)
    with pytest.raises(HannesError, match="--hand-creep"):
        collect(["table"], ["013_apple"], 1, tmp_path / "s.zarr", hand_creep=1.5)
    with pytest.raises(HannesError, match="--turn-stall"):
        collect(["table"], ["013_apple"], 1, tmp_path / "s.zarr", turn_stall=-0.5)
