"""`hannes record`, `hannes deploy` and `hannes eval` in the simulation, end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hannes_imitation.cli import build_parser, main
from hannes_imitation.control.trial_store import read_trials
from hannes_imitation.data.raw import read_raw_demo
from hannes_imitation.evaluate import (
    ClosingOnsets,
    FirstGrip,
    TrialJob,
    filmed_trials,
    ps_turn,
    run_trial,
    wilson_interval,
)
from hannes_imitation.provenance import policy_label
from hannes_imitation.sim.collect import run_demo


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """An untrained policy: enough to run the whole path, not to grasp."""
    import torch

    from hannes_imitation.policy.checkpoint import save_policy
    from hannes_imitation.policy.config import PolicyConfig
    from hannes_imitation.policy.diffusion import DiffusionPolicy
    from hannes_imitation.policy.normalizer import PolicyNormalizer, RangeNormalizer

    torch.manual_seed(0)
    normalizer = PolicyNormalizer(
        action=RangeNormalizer((0.0, 0.0, -30.0), (100.0, 100.0, 30.0)),
        encoders=RangeNormalizer((0.0, 0.0), (100.0, 100.0)),
    )
    policy = DiffusionPolicy(PolicyConfig(image_shape=(32, 32)), normalizer)
    return save_policy(policy, tmp_path_factory.mktemp("ckpt") / "policy")


def test_record_with_scripted_keys_writes_raw_demos_that_merge(tmp_path):
    script = [[0.0, "enter", True], [0.2, "z", True], [0.5, "z", False]]
    script += [[0.6 + 0.05 * k, "q", True] for k in range(5)] + [[1.5, "enter", True]]
    (tmp_path / "keys.json").write_text(json.dumps(script))
    code = main(
        [
            "record",
            "--hand",
            "sim",
            "--objects",
            "013_apple",
            "--episodes",
            "2",
            "--keys",
            str(tmp_path / "keys.json"),
            "--out",
            str(tmp_path / "raw"),
        ]
    )
    assert code == 0
    demos = sorted((tmp_path / "raw").glob("*.zarr"))
    assert len(demos) == 2
    demo = read_raw_demo(demos[0])
    ps, hand = demo.references["wrist_PS"], demo.references["hand"]
    t = demo.time  # the simulation clock: the script's times
    assert np.all(ps[(t > 0.2) & (t < 0.45)] == 30) and np.all(ps[t > 0.6] == 0)
    assert hand[-1] == 15 and demo.frames.shape[1:] == (480, 640, 3)
    assert 1.3 < t[-1] < 1.6  # Enter stopped it
    assert (
        main(
            [
                "dataset",
                "merge",
                str(tmp_path / "raw"),
                "--out",
                str(tmp_path / "s.zarr"),
                "--quiet",
            ]
        )
        == 0
    )


def test_expert_through_the_controller_reproduces_the_collected_demo():
    for obj in ("004_sugar_box", "061_foam_brick"):
        demo = run_demo("table", obj, 0)
        outcome = run_trial(TrialJob("expert", "table", obj, 0, seed=0))
        assert outcome.success == demo.success
        assert outcome.timing["interventions"] == {}
        # the expert closes during the final approach, not long before the user arrives
        lead = outcome.extra["arrival_s"] - outcome.extra["close_started_s"]
        assert -0.5 < lead < 1.5
        # the privileged distance shrinks to (nearly) 0 at the grasp pose
        assert demo.distance_to_grasp_m[0] > 0.2 and demo.distance_to_grasp_m.min() < 0.01
        # the fingers grip the object after the closure began, with the wrist on plan
        if outcome.success:
            assert outcome.extra["grip_s"] > outcome.extra["final_close_s"]
            assert outcome.extra["wrist_right_at_grip"] is True


def test_eval_expert_writes_tables_figures_videos_and_trials(tmp_path):
    out = tmp_path / "eval"
    code = main(
        [
            "eval",
            "--policy",
            "expert",
            "--scenarios",
            "table,handover",
            "--objects",
            "013_apple",
            "--trials",
            "1",
            "--videos",
            "1",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    for name in ("results.md", "results.csv", "results.json", "success_heatmap.png"):
        assert (out / name).stat().st_size > 0
    assert len(list(out.glob("video_*.mp4"))) == 1
    report = json.loads((out / "results.json").read_text())
    assert report["table"]["overall"]["trials"] == 2
    assert "| 013_apple |" in (out / "results.md").read_text()
    trials = read_trials(out / "trials.zarr")
    assert len(trials) == 2 and all(t.summary for t in trials)


def test_eval_and_deploy_run_a_checkpoint_end_to_end(checkpoint, tmp_path):
    out = tmp_path / "eval"
    code = main(
        [
            "eval",
            "--policy",
            str(checkpoint),
            "--scenarios",
            "shelf",
            "--objects",
            "013_apple",
            "--trials",
            "1",
            "--videos",
            "0",
            "--latency",
            "measured",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    report = json.loads((out / "results.json").read_text())
    assert report["timing"]["inference_ms_median"] > 0
    code = main(
        [
            "deploy",
            "--checkpoint",
            str(checkpoint),
            "--hand",
            "sim",
            "--trials",
            "2",
            "--episode-seconds",
            "1",
            "--out",
            str(tmp_path / "deploy"),
        ]
    )
    assert code == 0
    trials = read_trials(tmp_path / "deploy" / "trials.zarr")
    assert len(trials) == 2 and len(trials[0].arrays["chunk_actions"]) >= 4


def test_eval_action_steps_sets_how_often_a_chunk_is_asked_for(checkpoint, tmp_path, capsys):
    """Executing 1 action per chunk asks for about 4 times the chunks the paper's 4 do; a Ta the
    chunk cannot hold is refused before any trial runs."""
    chunks = {}
    for steps in (1, 4):
        out = tmp_path / f"steps{steps}"
        argv = ["eval", "--policy", str(checkpoint), "--scenarios", "shelf"]
        argv += ["--objects", "013_apple", "--trials", "1", "--videos", "0"]
        argv += ["--action-steps", str(steps), "--out", str(out)]
        assert main(argv) == 0
        assert json.loads((out / "results.json").read_text())["action_steps"] == steps
        (trial,) = read_trials(out / "trials.zarr")
        chunks[steps] = len(trial.arrays["chunk_actions"])
    assert chunks[1] > 3 * chunks[4] > 0
    argv = ["eval", "--policy", str(checkpoint), "--action-steps", "8", "--out", str(tmp_path)]
    assert main(argv) == 2
    assert "--action-steps must be 1..7" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["eval", "--policy", "missing/ckpt", "--objects", "013_apple"], "not a checkpoint"),
        (["eval", "--policy", "expert", "--action-steps", "2"], "applies to a checkpoint"),
        (["eval", "--policy", "expert", "--latency", "soon"], "--latency"),
        (["eval", "--policy", "expert", "--trials", "0"], "--trials"),
        (["record", "--keys", "nokeys.json"], "--keys"),
        (["deploy", "--checkpoint", "missing/ckpt"], "not a checkpoint"),
        (["reproduce", "--objects-file", "missing.json"], "cannot read objects file"),
        (["reproduce", "--training-objects", "missing.json"], "cannot read objects file"),
        (["reproduce", "--training-object-demos", "0"], "--training-object-demos"),
        (["reproduce", "--random-bottles", "-1"], "--random-bottles"),
    ],
)
def test_bad_input_is_exit_2_with_a_message(argv, message, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("command", [["record"], ["deploy", "--checkpoint", "ckpt"]])
def test_device_is_a_deprecated_alias_of_hand(command, capsys):
    parser = build_parser()
    args = parser.parse_args([*command, "--out", "out", "--device", "hannes"])
    assert args.hand == "hannes"
    assert capsys.readouterr().err == "warning: --device is deprecated, use --hand\n"
    assert parser.parse_args([*command, "--out", "out", "--hand", "hannes"]).hand == "hannes"
    assert parser.parse_args([*command, "--out", "out"]).hand == "sim"
    assert capsys.readouterr().err == ""


def test_films_are_spread_over_the_design_first_and_last_included():
    assert filmed_trials(75, 2) == [0, 74]
    assert filmed_trials(15, 15) == list(range(15))
    assert filmed_trials(3, 10) == [0, 1, 2]
    assert filmed_trials(5, 0) == []


def test_wilson_interval_matches_the_formula():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)


def test_the_wrist_is_judged_at_the_closure_the_hand_ends_in():
    onsets = ClosingOnsets(threshold=5.0)
    errors = iter([40.0, 8.0])  # the wrist's error at each onset, in order
    # wavers past the threshold at 0.5 s, opens again, then closes for good at 2 s
    for time, hand in [(0.0, 0), (0.5, 7), (1.0, 3), (1.5, 4), (2.0, 6), (2.5, 30), (3.0, 90)]:
        onsets.update(time, hand, lambda: next(errors))
    assert (onsets.first_s, onsets.final_s, onsets.final_wrist) == (0.5, 2.0, 8.0)
    assert onsets.peak == 90
    never = ClosingOnsets(threshold=5.0)
    never.update(0.0, 2.0, lambda: 0.0)
    assert (never.first_s, never.final_s, never.final_wrist) == (None, None, None)
    assert never.peak == 2.0


def test_the_first_grip_keeps_the_wrist_it_closed_with():
    grip = FirstGrip()
    errors = iter([12.0, 50.0])
    for time, grips in [(0.0, False), (0.5, False), (1.0, True), (1.5, True)]:
        grip.update(time, lambda grips=grips: grips, lambda: next(errors))
    assert (grip.time_s, grip.wrist_error_deg) == (1.0, 12.0)
    never = FirstGrip()
    never.update(0.0, lambda: False, lambda: 0.0)
    assert (never.time_s, never.wrist_error_deg) == (None, None)


@pytest.mark.parametrize(
    ("start", "reached", "turn"),
    [
        (60, 10, "on plan"),
        (60, 50, "not turned"),
        (60, 85, "wrong way"),
        (60, 35, "short"),
        (60, -40, "past"),
        (-70, -30, "short"),
        (-70, 5, "on plan"),
    ],
)
def test_a_ps_turn_is_read_against_the_plan(start, reached, turn):
    assert ps_turn(start, 0.0, reached) == turn


def test_figures_name_a_checkpoint_by_what_it_is(tmp_path):
    config = {"image_shape": [48, 64], "vision_backbone": "resnet10", "noisings_per_sample": 4}
    extra = {"epoch": 3, "metrics": {"step": 2022}}
    (tmp_path / "policy.json").write_text(json.dumps({"config": config, "extra": extra}))
    label = policy_label(str(tmp_path))
    assert label == "Diffusion Policy, resnet10 48x64, 4 noising(s), 3 epochs (2022 steps)"
    config["obs_stride"] = 4  # frames further apart than the paper's consecutive ones
    (tmp_path / "policy.json").write_text(json.dumps({"config": config, "extra": extra}))
    assert ", frames 4 steps apart, 3 epochs" in policy_label(str(tmp_path))
    config["colour_jitter"] = 0.4  # trained on other colours: a different checkpoint
    (tmp_path / "policy.json").write_text(json.dumps({"config": config, "extra": extra}))
    assert ", frames 4 steps apart, colour jitter, 3 epochs" in policy_label(str(tmp_path))
    assert policy_label("naive") == "naive"
