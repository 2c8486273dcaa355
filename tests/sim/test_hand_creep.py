"""Hand creeps: the hand pushed a few units closed during the approach while the expert keeps it
open, so the store shows the open command where the encoder reads partly closed."""

import numpy as np
import pytest

from hannes_imitation.errors import HannesError
from hannes_imitation.sim.collect import CONTROL_PERIOD_S, collect, run_demo
from hannes_imitation.sim.perturbation import (
    CREEP_DURATION_S,
    CREEP_END_BEFORE_ARRIVAL_S,
    CREEP_UNITS,
    HandCreep,
    HandDelay,
)


def test_a_creep_ends_well_before_the_arrival_and_never_before_the_reaction():
    rng = np.random.default_rng(0)
    for _ in range(200):
        creep = HandCreep.draw(rng, earliest_s=0.3, arrival_s=3.0)
        end_s = creep.start_s + creep.duration_s
        assert creep.start_s >= 0.3 and creep.duration_s <= CREEP_DURATION_S[1]
        assert 3.0 - CREEP_END_BEFORE_ARRIVAL_S[1] <= end_s <= 3.0 - CREEP_END_BEFORE_ARRIVAL_S[0]
        assert CREEP_UNITS[0] <= creep.units <= CREEP_UNITS[1]
    assert HandCreep.LABEL != HandDelay.LABEL


def test_inside_the_window_the_hand_receives_the_push_and_never_less_than_the_command():
    creep = HandCreep(start_s=1.0, duration_s=0.5, units=10.0)
    np.testing.assert_array_equal(creep.executed(1.2, np.array([0.0, 40.0, 30.0])), [10, 40, 30])
    np.testing.assert_array_equal(creep.executed(1.2, np.array([20.0, 40.0, 0.0])), [20, 40, 0])
    np.testing.assert_array_equal(creep.executed(1.6, np.array([0.0, 40.0, 0.0])), [0, 40, 0])


def test_the_store_pairs_a_partly_closed_encoder_with_the_experts_open_hand():
    scene = ("table", "013_apple", 0)
    plain = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=1.8)
    crept = run_demo(*scene, perturb_wrist=1.0, turn_lead_s=1.8, hand_creep=1.0)
    creep = crept.label()[HandCreep.LABEL]
    # the same scene, person and wrist disturbance, and the expert's hand commands unchanged
    np.testing.assert_array_equal(plain.images[0], crept.images[0])
    assert crept.label()["wrist_perturbation"] == plain.label()["wrist_perturbation"]
    np.testing.assert_array_equal(plain.actions[:, 0], crept.actions[:, 0])
    steps = np.arange(len(crept.actions)) * CONTROL_PERIOD_S
    closing_s = steps[np.flatnonzero(crept.actions[:, 0] > 0)[0]]
    pushed = (crept.encoders[:, 0] > 5.0) & (steps < closing_s)
    assert pushed.sum() >= 3  # the encoder reads partly closed ...
    assert np.all(crept.actions[pushed, 0] == 0.0)  # ... while the store keeps the open hand
    window_end_s = creep["start_s"] + creep["duration_s"]
    assert steps[pushed].max() < window_end_s + 0.3  # and it reopens at the motor's speed
    assert np.abs(crept.encoders[(steps > window_end_s + 0.3) & (steps < closing_s), 0]).max() < 2
    assert crept.success and crept.sim_invalid is None


def test_without_the_option_the_demo_is_unchanged():
    default = run_demo("shelf", "013_apple", 1, perturb_wrist=1.0)
    none = run_demo("shelf", "013_apple", 1, perturb_wrist=1.0, hand_creep=0.0)
    np.testing.assert_array_equal(default.encoders, none.encoders)
    assert HandCreep.LABEL not in default.label()


@pytest.mark.parametrize("share", [-0.1, 1.5])
def test_collect_refuses_a_share_outside_0_1(tmp_path, share):
    with pytest.raises(HannesError, match="--hand-creep"):
        collect(["table"], ["013_apple"], 1, tmp_path / "s.zarr", hand_creep=share)
