"""`--height-swap`: training objects stretched or squashed across the side-grasp height, so that
the height, not what the object is, tells the grasp."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hannes_imitation.errors import HannesError
from hannes_imitation.sim.collect import collect, run_demo
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.grasp import taken_from_side
from hannes_imitation.sim.height_swap import (
    SIDE_HEIGHTS_M,
    TOP_HEIGHTS_M,
    draw_swap_height,
    stretched,
    swappable,
)
from hannes_imitation.sim.objects import get_object


def test_only_objects_of_upright_boxes_and_cylinders_are_swapped():
    for name in ("004_sugar_box", "008_pudding_box", "019_pitcher_base", "021_bleach_cleanser"):
        assert swappable(get_object(name))
    for name in ("013_apple", "024_bowl", "011_banana", "035_power_drill", "017_orange"):
        assert not swappable(get_object(name))
    with pytest.raises(ValueError, match="upright"):
        stretched(get_object("013_apple"), 0.15)


@pytest.mark.parametrize(
    ("name", "height"), [("008_pudding_box", 0.15), ("021_bleach_cleanser", 0.08)]
)
def test_a_stretch_sets_the_height_and_the_grasp_and_keeps_the_footprint(name, height):
    obj = get_object(name)
    swapped = stretched(obj, height)
    (hx, hy, hz), (sx, sy, sz) = obj.half_extents(), swapped.half_extents()
    assert 2 * sz == pytest.approx(height)
    assert (sx, sy) == pytest.approx((hx, hy))
    assert swapped.mass == pytest.approx(obj.mass * sz / hz)  # the same density
    assert swapped.scan_stretch == pytest.approx(sz / hz)
    assert taken_from_side(swapped.half_extents()) != taken_from_side(obj.half_extents())
    assert swapped.name == obj.name  # its looks are the object's


def test_the_drawn_height_crosses_the_side_grasp_height_in_its_share_of_demos():
    rng = np.random.default_rng(0)
    for name in ("004_sugar_box", "009_gelatin_box", "061_foam_brick", "019_pitcher_base"):
        obj = get_object(name)
        low, high = TOP_HEIGHTS_M if taken_from_side(obj.half_extents()) else SIDE_HEIGHTS_M
        heights = [draw_swap_height(obj, rng, 1.0) for _ in range(50)]
        assert all(low <= h <= high for h in heights)
        assert draw_swap_height(obj, rng, 0.0) is None
    half = [draw_swap_height(get_object("004_sugar_box"), rng, 0.5) for _ in range(400)]
    assert 0.4 < np.mean([h is not None for h in half]) < 0.6
    assert draw_swap_height(get_object("013_apple"), rng, 1.0) is None  # not swappable


def _visual_height(sim: GraspSim) -> float:
    model, data = sim.model, sim.data
    mujoco.mj_forward(model, data)
    geom = model.geom("object/visual").id
    mesh = model.geom_dataid[geom]
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    vert = model.mesh_vert[start : start + count] @ data.geom_xmat[geom].reshape(3, 3).T
    return float(np.ptp(vert[:, 2]))


@pytest.mark.parametrize(
    ("name", "height", "kind"),
    [("008_pudding_box", 0.16, "side"), ("019_pitcher_base", 0.08, "top")],
)
def test_a_swapped_object_looks_its_height_is_planned_for_it_and_stands(name, height, kind):
    obj = stretched(get_object(name), height)
    sim = GraspSim("table", name, 3, camera=False, objects={name: obj})
    assert sim.plan.kind == kind
    assert _visual_height(sim) == pytest.approx(height, abs=0.006)  # the scan stretched along
    body = sim.model.body("object").id
    assert sim.model.body_mass[body] == pytest.approx(obj.mass)
    for _ in range(500):  # one second alone on the table
        mujoco.mj_step(sim.model, sim.data)
    assert sim.data.xmat[body].reshape(3, 3)[2, 2] > 0.99  # still upright
    sim.close()


def test_a_swapped_demo_records_its_height_and_a_plain_one_none():
    plain = run_demo("table", "008_pudding_box", 1)
    swapped = run_demo("table", "008_pudding_box", 1, height_swap=1.0)
    assert "object_height_m" not in plain.label()
    low, high = SIDE_HEIGHTS_M
    assert low <= swapped.label()["object_height_m"] <= high
    assert swapped.success
    assert not np.array_equal(plain.actions, swapped.actions)


def test_collect_refuses_a_swap_share_past_one(tmp_path):
    with pytest.raises(HannesError, match=r"--height-swap is a share of the demos, 0\.\.1"):
        collect(["table"], ["004_sugar_box"], 1, tmp_path / "s.zarr", height_swap=1.5)
    assert not (tmp_path / "s.zarr").exists()
