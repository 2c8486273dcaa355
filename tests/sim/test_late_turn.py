"""Late wrist disturbances: P/S driven off its plan just before the arrival, and an expert who
finishes the turn before it closes."""

import numpy as np
import pytest

from hannes_imitation.data.ps_turn import LATE_DISTURBANCE_LABEL, received_ps_commands
from hannes_imitation.errors import HannesError
from hannes_imitation.sim.collect import CONTROL_PERIOD_S, collect, episode_seed, run_demo
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.expert import ScriptedExpert
from hannes_imitation.sim.perturbation import (
    LATE_DURATION_S,
    LATE_END_BEFORE_ARRIVAL_S,
    LateWristTurn,
    WristPerturbation,
)


def first_closing_s(actions: np.ndarray) -> float:
    return float(np.flatnonzero(actions[:, 0] > 0)[0] * CONTROL_PERIOD_S)


def test_a_late_turn_ends_just_before_the_arrival_and_turns_p_s_alone():
    rng = np.random.default_rng(0)
    for _ in range(200):
        turn = LateWristTurn.draw(rng, arrival_s=3.0, ps_plan_deg=0.0)
        end_s = turn.start_s + turn.duration_s
        assert LATE_DURATION_S[0] <= turn.duration_s <= LATE_DURATION_S[1]
        assert 3.0 - LATE_END_BEFORE_ARRIVAL_S[1] <= end_s <= 3.0 - LATE_END_BEFORE_ARRIVAL_S[0]
        assert turn.fe_offset == 0.0 and abs(turn.ps) == 30.0
    assert LateWristTurn.LABEL != WristPerturbation.LABEL  # both can disturb one demo


def test_the_expert_finishes_the_late_turn_before_it_closes():
    scene = ("handover", "035_power_drill", 2)
    plain = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=1.8)
    late = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=1.8, late_turn=1.0)
    turn = late.label()[LATE_DISTURBANCE_LABEL]
    window_end_s = turn["start_s"] + turn["duration_s"]
    # the same scene, person and early disturbance; the hand closes only after the window
    np.testing.assert_array_equal(plain.images[0], late.images[0])
    assert late.label()["wrist_perturbation"] == plain.label()["wrist_perturbation"]
    assert first_closing_s(late.actions) > max(window_end_s, first_closing_s(plain.actions))
    # inside the window the store keeps the expert's correction, against the pushed way
    steps = np.arange(len(late.actions)) * CONTROL_PERIOD_S
    inside = (steps >= turn["start_s"]) & (steps < window_end_s)
    assert np.all(np.sign(late.actions[inside, 2]) != np.sign(turn["ps"]))
    # and the P/S turn input sums what the hand received, the push included
    received = received_ps_commands(late.actions[:, 2], late.label())
    assert np.all(received[inside] == turn["ps"])
    assert late.success and late.sim_invalid is None


def test_without_the_option_the_expert_and_the_demo_are_unchanged():
    seed = episode_seed(0, "table", "013_apple", 0)
    sim = GraspSim("table", "013_apple", seed, camera=False)
    assert not ScriptedExpert.for_trial(sim, seed).waits_for_wrist
    sim.close()
    default = run_demo("table", "013_apple", 0, perturb_wrist=1.0)
    none = run_demo("table", "013_apple", 0, perturb_wrist=1.0, late_turn=0.0)
    np.testing.assert_array_equal(default.actions, none.actions)
    assert LATE_DISTURBANCE_LABEL not in default.label()


@pytest.mark.parametrize("share", [-0.1, 1.5])
def test_collect_refuses_a_share_outside_0_1(tmp_path, share):
    with pytest.raises(HannesError, match="--late-turn"):
        collect(["table"], ["013_apple"], 1, tmp_path / "s.zarr", late_turn=share)
