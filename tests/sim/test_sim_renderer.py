"""The shared-context, frustum-culling renderer gives MuJoCo's own renderer's pixels."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hannes_imitation.sim.env import POLICY_RENDER_SIZE, GraspSim
from hannes_imitation.sim.expert import ScriptedExpert


def _reference_mask(sim: GraspSim, width: int, height: int) -> np.ndarray:
    reference = mujoco.Renderer(sim.model, height, width)
    try:
        reference.enable_segmentation_rendering()
        reference.update_scene(sim.data, "palm_camera")
        ids = reference.render()
    finally:
        reference.close()
    geom = ids[..., 1] == mujoco.mjtObj.mjOBJ_GEOM
    return geom & (sim.model.geom_bodyid[np.where(geom, ids[..., 0], 0)] == sim._object)


@pytest.mark.parametrize("scenario", ["table", "handover"])
def test_frames_and_masks_match_mujocos_renderer_along_an_approach(scenario):
    sim = GraspSim(scenario, "004_sugar_box", 5, camera=False)
    sim.render("palm_camera", *POLICY_RENDER_SIZE)  # ours first: it loads triton before Mesa
    reference = mujoco.Renderer(sim.model, POLICY_RENDER_SIZE[1], POLICY_RENDER_SIZE[0])
    expert = ScriptedExpert.for_trial(sim, sim.seed)
    culled = []
    try:
        for tick in range(80):
            sim.step(expert.act(sim))
            if tick % 8:
                continue
            frame = sim.render("palm_camera", *POLICY_RENDER_SIZE)
            drawn = sim._renderers[POLICY_RENDER_SIZE].scene.geoms
            culled.append(sum(g.type == mujoco.mjtGeom.mjGEOM_NONE for g in drawn))
            reference.update_scene(sim.data, "palm_camera")
            np.testing.assert_array_equal(frame, reference.render())
            # a renderer of another size in the same GL context must not disturb the first
            mask = sim.object_mask(width=128, height=96)
            np.testing.assert_array_equal(mask, _reference_mask(sim, 128, 96))
    finally:
        reference.close()
        sim.close()
    assert max(culled) > 0  # the palm camera never sees the whole scene
