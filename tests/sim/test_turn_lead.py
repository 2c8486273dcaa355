"""The expert who looks before turning: P/S waits until shortly before the user's arrival."""

import numpy as np
import pytest

from hannes_imitation.errors import HannesError
from hannes_imitation.sim.collect import CONTROL_PERIOD_S, collect, episode_seed, run_demo
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.expert import TURN_LEAD_JITTER, ScriptedExpert

LEAD_S = 1.8


def first_turn_s(actions: np.ndarray) -> float:
    return float(np.flatnonzero(actions[:, 2] != 0)[0] * CONTROL_PERIOD_S)


def test_a_looking_expert_turns_late_and_still_grasps():
    sim = GraspSim("table", "006_mustard_bottle", episode_seed(0, "table", "006_mustard_bottle", 0))
    arrival_s = sim.user.arrival_time
    sim.close()
    # this demo's approach is long enough to wait in, well past the reaction time
    assert arrival_s > LEAD_S * (1 + TURN_LEAD_JITTER) + 0.6
    eager = run_demo("table", "006_mustard_bottle", 0)
    looking = run_demo("table", "006_mustard_bottle", 0, turn_lead_s=LEAD_S)
    assert first_turn_s(eager.actions) < 0.6  # right after the reaction time
    earliest = arrival_s - LEAD_S * (1 + TURN_LEAD_JITTER) - CONTROL_PERIOD_S
    latest = arrival_s - LEAD_S * (1 - TURN_LEAD_JITTER) + 0.3  # + a few missed key repeats
    assert earliest <= first_turn_s(looking.actions) <= latest
    # the store records when the expert let itself turn: a turn delayed in the data is traceable
    assert "ps_turn_from_s" not in eager.label()
    turn_from_s = looking.label()["ps_turn_from_s"]
    assert earliest <= turn_from_s <= first_turn_s(looking.actions)
    # the same scene and person: the first frames are those of the eager expert's demo
    np.testing.assert_array_equal(looking.images[0], eager.images[0])
    assert looking.success and looking.sim_invalid is None


def test_the_default_expert_is_unchanged_and_a_short_approach_turns_at_the_reaction():
    sim = GraspSim("shelf", "013_apple", 3, camera=False)
    default = ScriptedExpert.for_trial(sim, 3)
    patient = ScriptedExpert.for_trial(sim, 3, turn_lead_s=100.0)
    assert default.turn_from_s == default.reaction_s
    assert patient.reaction_s == default.reaction_s and patient.miss_rate == default.miss_rate
    assert patient.turn_from_s == patient.reaction_s  # the lead is longer than the approach
    sim.close()


@pytest.mark.parametrize("lead", [-0.5, 6.0])
def test_collect_refuses_a_lead_outside_its_range(tmp_path, lead):
    with pytest.raises(HannesError, match="--turn-lead"):
        collect(["table"], ["013_apple"], 1, tmp_path / "s.zarr", turn_lead_s=lead)
