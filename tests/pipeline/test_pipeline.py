"""The end-to-end pipeline on a tiny plan: every stage runs, resumes, and the results page is
generated from the stage outputs."""

from __future__ import annotations

import json
import re
from dataclasses import asdict, replace

import pytest

from hannes_imitation import results_doc
from hannes_imitation.data.schema import GRAVITY_KEY
from hannes_imitation.data.store import DatasetStore
from hannes_imitation.errors import HannesError
from hannes_imitation.pipeline import Plan, check_objects_files, run_pipeline, summary_table
from hannes_imitation.results_doc import write_results
from hannes_imitation.sim.random_objects import stands_tall

TINY = Plan(
    objects=("013_apple",),
    unseen=(),  # the unseen-object stages are the same code on other objects
    scenarios=("table",),
    demos_per_object=3,
    perturb_wrist=1.0,  # the stage passes the shares on to the collection
    perturb_hand=0.5,
    overrides=("image_shape=[32, 32]", "epochs=1", "batch_size=16", "num_workers=0"),
    trials=1,
    seen_trials=1,
    baseline_trials=1,
    visual_servo=False,
    workers=1,
)

SOAP = {
    "name": "soap_bar",
    "mass": 0.1,
    "rgba": [0.9, 0.9, 0.8, 1.0],
    "primitives": [{"type": "box", "size": [0.045, 0.03, 0.015]}],
}


def test_pipeline_runs_every_stage_resumes_and_writes_the_results_page(tmp_path, capsys):
    out = tmp_path / "reproduce"
    run_pipeline(replace(TINY, policy=False), out)  # the baselines alone (--baselines-only)
    assert not (out / "run").exists()
    text = write_results(out, tmp_path / "docs" / "results.md", "test machine").read_text()
    assert "not trained in this run" in text and "| wrong-wrist (opposite preset) |" in text
    # a training stopped before its first epoch was saved leaves a run nothing can resume
    (out / "run").mkdir()
    (out / "run" / "config.json").write_text("{}")
    run_pipeline(TINY, out)  # then the policy: the demonstrations and baselines are kept
    timings = json.loads((out / "timings.json").read_text())
    assert {"collect", "train", "validate", "eval policy_seen", "eval naive_seen"} <= set(timings)
    assert "eval wrong_wrist_seen" in timings
    run_pipeline(TINY, out)  # everything is done: nothing runs again
    assert "already done" in capsys.readouterr().out
    assert json.loads((out / "timings.json").read_text()) == timings
    table = summary_table(out)
    assert "| policy_seen |" in table and "| expert_seen |" in table
    page = write_results(out, tmp_path / "docs" / "results.md", "test machine")
    text = page.read_text()
    for heading in (
        "Offline validation",
        "Seen objects (Table II)",
        "Unseen objects (Table III)",
        "Table IV",
        "naive baseline",
        "wrist right",
        "Time per step",
    ):
        assert heading in text
    assert "| 013_apple |" in text and "/ 10/10" in text  # sim beside the paper's 10/10
    assert "not the paper preset's results" in text
    assert "Training's optimisation, summed over its 1 epoch (" in text
    assert (
        "recovery demonstrations: 100 % with the wrist disturbed once, 50 % with the hand" in text
    )
    labels = DatasetStore(out / "dataset.zarr").labels
    assert all("wrist_perturbation" in label for label in labels)
    assert (tmp_path / "docs" / "images" / "results_offline_validation.png").exists()
    # user objects nobody trained on: the policy, the expert and naive are scored on them too
    user = tmp_path / "objects.json"
    user.write_text(json.dumps([SOAP]))
    run_pipeline(replace(TINY, objects_file=str(user)), out)
    timings = json.loads((out / "timings.json").read_text())
    assert {"eval policy_user", "eval expert_user", "eval naive_user"} <= set(timings)
    text = write_results(out, tmp_path / "docs" / "results.md", "test machine").read_text()
    assert "User objects nobody trained on" in text
    assert re.search(r"\| soap_bar \| [01]/1 \|", text)  # one trial, no paper column


def test_random_shapes_and_training_objects_join_the_training_store_not_the_evaluations(
    tmp_path,
):
    out = tmp_path / "reproduce"
    extra = tmp_path / "extra.json"
    extra.write_text(json.dumps([{**SOAP, "name": "extra_soap"}]))
    plan = replace(
        TINY,
        perturb_hand=0.0,
        random_shapes=2,
        printed_shapes=True,
        plain_share=0.5,
        tall_share=1.0,
        open_containers=1,
        random_bottles=1,
        training_objects_file=str(extra),
        training_object_demos=2,
        object_hue_jitter=0.5,  # every training collection gets it, the evaluations do not
        height_swap=1.0,  # ... as does the height swap: the soap is a box, the apple is round
        overrides=(*TINY.overrides, "gravity_loss_weight=1.0"),  # the join keeps the gravity
    )
    run_pipeline(plan, out)
    paper, shapes = DatasetStore(out / "dataset.zarr"), DatasetStore(out / "shapes.zarr")
    objects = DatasetStore(out / "training_objects.zarr")
    training = DatasetStore(out / "training.zarr")
    assert {label["object"] for label in paper.labels} == {"013_apple"}
    drawn = {"random_0_000", "random_0_001", "container_0_000", "bottle_0_000"}
    assert {label["object"] for label in shapes.labels} <= drawn
    assert shapes.n_episodes >= 1  # the expert lifts most random shapes
    assert [label["object"] for label in objects.labels] == ["extra_soap"] * objects.n_episodes
    assert objects.n_episodes >= 1
    assert training.n_episodes == paper.n_episodes + shapes.n_episodes + objects.n_episodes
    assert training.optional_keys == (GRAVITY_KEY,)
    assert all(0 < abs(label["object_hue"]) <= 0.5 for label in training.labels)
    assert not any("object_height_m" in label for label in paper.labels)
    assert all(label["object_height_m"] >= 0.12 for label in objects.labels)  # stood up
    assert [label["object"] for label in training.labels[: paper.n_episodes]] == ["013_apple"] * 3
    assert json.loads((out / "run" / "run.json").read_text())["dataset"].endswith("training.zarr")
    trials = json.loads((out / "policy_seen" / "results.json").read_text())["trials"]
    assert {trial["object_name"] for trial in trials} == {"013_apple"}
    text = write_results(out, tmp_path / "docs" / "results.md", "test machine").read_text()
    assert (
        "2 random printed shapes (100 % of them taken from the side), 1 open containers of "
        "many sizes and 1 bottles, 50 % of the printed ones left plain, x 1 per scenario "
        "(`sim/random_objects.py`, seed 0) and the "
        "objects of `extra.json` x 2 per scenario, so the policy rows are not the paper's design"
        in text
    )
    assert "object colours turned by up to 0.5 of the hue circle (training only" in text
    assert "100 % of the flat-bottomed objects' demonstrations with the object stretched" in text
    assert "reads gravity's direction in the camera frame from single frames" in text
    assert (tmp_path / "docs" / "images" / "results_camera_gravity.png").exists()
    written = json.loads((out / "random_objects.json").read_text())
    *shapes_drawn, container, bottle = written
    assert all(stands_tall(shape) for shape in shapes_drawn)
    assert container["description"] == "random open container" and not stands_tall(container)
    assert bottle["description"] == "random bottle"
    assert sum("print" in obj for obj in written) == 2  # half of the four left plain


def test_training_objects_that_an_evaluation_scores_are_refused_before_any_work(tmp_path):
    extra, user = tmp_path / "extra.json", tmp_path / "user.json"
    user.write_text(json.dumps([SOAP]))
    mug = {**SOAP, "name": "025_mug"}
    for clash, named in (([mug], "025_mug"), ([SOAP], "soap_bar")):
        extra.write_text(json.dumps(clash))
        plan = replace(TINY, unseen=("025_mug",), training_objects_file=str(extra))
        with pytest.raises(HannesError, match=f"training objects {named} share names"):
            check_objects_files(replace(plan, objects_file=str(user)))
    extra.write_text(json.dumps([{**SOAP, "name": "new_soap"}]))
    check_objects_files(replace(TINY, training_objects_file=str(extra), objects_file=str(user)))


def test_the_results_page_names_the_late_turns_creeps_and_stalls_among_the_recovery_demos():
    plan = asdict(
        replace(Plan(), perturb_wrist=1.0, late_turn=0.5, hand_creep=0.25, turn_stall=0.5)
    )
    assert (
        "recovery demonstrations: 100 % with the wrist disturbed once, 50 % with P/S driven off "
        "its plan just before the arrival, 25 % with the hand pushed partly closed during the "
        "approach, 50 % with P/S held still just after the expert started its turn"
        in results_doc._design(plan)
    )
