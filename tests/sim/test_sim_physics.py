"""Simulation v2's physics: the user lifts only a held object, the wrist matters, the physics
holds for any command the safety filter lets through, and user objects can be evaluated."""

import json

import mujoco
import numpy as np
import pytest

from hannes_imitation.cli import main
from hannes_imitation.evaluate import TrialJob, run_trial
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.expert import ScriptedExpert
from hannes_imitation.sim.scene import OBJECT_BODY
from hannes_imitation.sim.user import WAIT_TIMEOUT_S

HALF_OPEN = 50.0


def test_user_waits_for_a_half_closed_hand_in_free_air_then_gives_up_at_the_timeout():
    """The hand stops half-open with the palm turned away from the object: nothing is held,
    so the user does not lift until the timeout."""
    sim = GraspSim("table", "013_apple", 4, camera=False)
    sim.initial_wrist = (-np.pi / 2, 50.0)  # palm facing up, away from the apple
    sim.reset()
    arrival = sim.user.arrival_time
    while not sim.user.lifting and sim.time < arrival + WAIT_TIMEOUT_S + 1.0:
        sim.step(np.array([HALF_OPEN, 50.0, 0.0]))
        assert not sim.grips_object()
    assert sim.hand_units() == pytest.approx(HALF_OPEN, abs=3)
    assert not sim.user.saw_hold
    assert sim.user.lift_started == pytest.approx(arrival + WAIT_TIMEOUT_S, abs=0.06)


@pytest.mark.parametrize("scenario", ["table", "handover"])
def test_user_lifts_once_the_hand_grips_the_object(scenario):
    sim = GraspSim(scenario, "004_sugar_box", 1, camera=False)
    expert = ScriptedExpert(sim, np.random.default_rng(2))
    while not sim.user.lifting and not sim.done:
        sim.step(expert.act(sim))
    assert sim.user.saw_hold and sim.grips_object()
    assert sim.user.lift_started < sim.user.arrival_time + WAIT_TIMEOUT_S - 1.0


def _outcomes(policy: str, cases) -> list:
    return [
        run_trial(TrialJob(policy, scenario, name, index, 1000, threads=1))
        for scenario, name, index in cases
    ]


RANDOM_CASES = [
    ("table", "044_flat_screwdriver", 0),
    ("table", "065-b_cups", 1),
    ("shelf", "019_pitcher_base", 0),
    ("shelf", "061_foam_brick", 0),
    ("handover", "008_pudding_box", 0),
    ("handover", "013_apple", 1),
]


def test_random_commands_through_the_filter_do_not_break_the_physics():
    """Seeds and objects where the earlier simulation's contacts broke (penetration, objects
    shot out of the hand): uniformly random commands must leave every trial valid."""
    outcomes = _outcomes("random", RANDOM_CASES)
    assert [o.sim_invalid for o in outcomes] == [None] * len(RANDOM_CASES)


ELONGATED_CASES = [
    ("table", "004_sugar_box", 0),
    ("table", "035_power_drill", 0),
    ("shelf", "008_pudding_box", 0),
    ("shelf", "021_bleach_cleanser", 0),
    ("handover", "044_flat_screwdriver", 0),
    ("handover", "006_mustard_bottle", 0),
]


def test_a_hand_that_never_turns_its_wrist_fails_where_the_expert_lifts():
    expert = sum(o.success for o in _outcomes("expert", ELONGATED_CASES))
    naive = sum(o.success for o in _outcomes("naive", ELONGATED_CASES))
    assert expert >= len(ELONGATED_CASES) - 1
    assert naive <= expert - 3


@pytest.mark.parametrize("policy", ["expert", "naive"])
def test_trials_of_policies_that_never_look_are_the_same_without_the_camera(policy, tmp_path):
    """Their trials render no palm frames unless frames are kept (here: a trial store): the
    outcome, its timing and the wrist's judgement are those of the trial with the camera."""
    case = ("shelf", "004_sugar_box", 0)
    blind = run_trial(TrialJob(policy, *case, 1000))
    seeing = run_trial(TrialJob(policy, *case, 1000, trial_store=str(tmp_path / "trials")))
    assert list((tmp_path / "trials").iterdir())  # the store kept the rendered frames
    for field in ("success", "sim_invalid", "success_time_s", "end"):
        assert getattr(blind, field) == getattr(seeing, field)
    for key in (
        "wrist_error_deg",
        "close_started_s",
        "final_close_s",
        "arrival_s",
        "hand_peak_units",
    ):
        assert blind.extra[key] == seeing.extra[key]


def test_eval_takes_user_objects_and_rejects_a_bad_file(tmp_path, capsys):
    objects = tmp_path / "objects.json"
    objects.write_text(
        json.dumps(
            [
                {
                    "name": "my_can",
                    "mass": 0.3,
                    "rgba": [0.2, 0.6, 0.9, 1],
                    "primitives": [{"type": "cylinder", "size": [0.033, 0.06]}],
                }
            ]
        )
    )
    args = ["eval", "--policy", "expert", "--scenarios", "table", "--trials", "1"]
    assert (
        main(
            [
                *args,
                "--objects",
                "my_can",
                "--objects-file",
                str(objects),
                "--videos",
                "0",
                "--out",
                str(tmp_path / "ok"),
            ]
        )
        == 0
    )
    report = json.loads((tmp_path / "ok" / "results.json").read_text())
    assert report["objects"] == ["my_can"] and len(report["trials"]) == 1
    capsys.readouterr()
    bad = tmp_path / "bad.json"
    for text, message in (
        ("[{", "is not valid JSON"),
        ('[{"name": "x", "mass": -1, "rgba": [1, 1, 1, 1], "primitives": []}]', "mass"),
    ):
        bad.write_text(text)
        code = main([*args, "--objects-file", str(bad), "--out", str(tmp_path / "bad")])
        err = capsys.readouterr().err.strip()
        assert code == 2 and message in err and len(err.splitlines()) == 1
    code = main(
        [*args, "--objects-file", str(tmp_path / "nope.json"), "--out", str(tmp_path / "x")]
    )
    assert code == 2 and "cannot read objects file" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["025_mug", "004_sugar_box"])
def test_the_partners_palm_stays_under_a_tilted_objects_base(name):
    """The handover's object is held tilted; the palm holding it tilts with it. A level palm
    sank up to a centimetre into the base and showed through the mug's bottom in the palm
    camera's frames (finding 48)."""
    deepest, steepest = 0.0, 0.0
    for seed in range(8):
        sim = GraspSim("handover", name, seed, camera=False)
        m, d = sim.model, sim.data
        palm = m.geom("partner_palm").id
        body = m.body(OBJECT_BODY).id
        steepest = max(steepest, np.hypot(sim.scene.tilt_roll, sim.scene.tilt_pitch))
        for geom in np.flatnonzero(m.geom_bodyid == body):
            fromto = np.zeros(6)
            distance = mujoco.mj_geomDistance(m, d, palm, int(geom), 0.05, fromto)
            deepest = min(deepest, distance)
        sim.close()
    assert steepest > 0.15  # radians: scenes as tilted as the handover's get
    assert deepest > -1e-3
