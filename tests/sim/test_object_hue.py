"""`--object-hue-jitter`: demos whose object wears other colours, and nothing else changes."""

from __future__ import annotations

import numpy as np
import pytest

from hannes_imitation.errors import HannesError
from hannes_imitation.sim.appearance import rotate_hue
from hannes_imitation.sim.collect import collect, run_demo
from hannes_imitation.sim.env import GraspSim

VIEW = (320, 240)


def test_a_third_of_a_turn_takes_red_to_green_and_leaves_greys_alone():
    assert rotate_hue(np.array([255, 0, 0], np.uint8), 1 / 3).tolist() == [0, 255, 0]
    assert rotate_hue(np.array([255, 0, 0], np.uint8), -1 / 3).tolist() == [0, 0, 255]
    np.testing.assert_allclose(rotate_hue(np.array([0.0, 0.0, 1.0]), 1 / 3), [1, 0, 0], atol=1e-5)
    greys = np.array([[0, 0, 0], [128, 128, 128], [255, 255, 255]], np.uint8)
    assert (rotate_hue(greys, 0.37) == greys).all()
    colours = np.random.default_rng(0).integers(0, 256, (64, 3), dtype=np.uint8)
    back = rotate_hue(rotate_hue(colours, 0.2), -0.2).astype(int)
    assert np.abs(back - colours).max() <= 2  # uint8 rounding only


@pytest.mark.parametrize("object_name", ["004_sugar_box", "021_bleach_cleanser", "016_pear"])
def test_only_the_objects_pixels_change(object_name):
    views, masks = [], []
    for hue in (0.0, 0.5):
        sim = GraspSim("table", object_name, 5, object_hue=hue)
        views.append(sim.render("palm_camera", *VIEW).astype(int))
        masks.append(sim.object_mask("palm_camera", *VIEW))
        sim.close()
    assert (masks[0] == masks[1]).all() and masks[0].sum() > 300
    outside = ~masks[0]
    assert (views[0][outside] == views[1][outside]).all()  # the scene is the same
    changed = np.abs(views[0] - views[1]).max(axis=-1)[masks[0]] > 20
    assert changed.mean() > 0.1  # the object is not (the bleach cleanser is mostly white)


def test_a_jittered_demo_records_its_hue_and_the_same_expert():
    plain = run_demo("table", "013_apple", 0)
    jittered = run_demo("table", "013_apple", 0, object_hue_jitter=0.5)
    assert "object_hue" not in plain.label()
    assert 0 < abs(jittered.label()["object_hue"]) <= 0.5
    assert jittered.object_hue == pytest.approx(jittered.label()["object_hue"], abs=1e-6)
    np.testing.assert_array_equal(plain.actions, jittered.actions)  # colour-blind expert
    assert not np.array_equal(plain.images, jittered.images)


def test_collect_refuses_a_hue_jitter_past_half_a_turn(tmp_path):
    with pytest.raises(HannesError, match=r"0\.\.0\.5"):
        collect(["table"], ["013_apple"], 1, tmp_path / "s.zarr", object_hue_jitter=0.7)
    assert not (tmp_path / "s.zarr").exists()
