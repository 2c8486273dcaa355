"""The palm camera's realism: textured objects and scene, camera effects, the raw frame path."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hannes_imitation.frames import to_policy_frame
from hannes_imitation.sim.camera_effects import FOCUS_NEAR_M, CameraEffects, blur_sigma
from hannes_imitation.sim.env import CONTROL_PERIOD_S, GraspSim
from hannes_imitation.sim.expert import ScriptedExpert
from hannes_imitation.sim.object_looks import SCAN_FACES, _scan, decimate
from hannes_imitation.sim.objects import get_object, load_objects_file


def _grey_std(image: np.ndarray) -> float:
    return float(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).std())


@pytest.mark.parametrize(
    "scenario, object_name",
    [("table", "004_sugar_box"), ("shelf", "006_mustard_bottle"), ("handover", "013_apple")],
)
def test_palm_frame_is_not_flat_when_the_expert_closes(scenario, object_name):
    """At 1-2 cm a flat colour would hide the last centimetres from the policy."""
    image = _frame_when_the_expert_closes(GraspSim(scenario, object_name, 0, camera=False))
    assert _grey_std(image) >= 10


def _frame_when_the_expert_closes(sim: GraspSim) -> np.ndarray:
    """The palm frame of the step where the expert starts closing (the sim is closed after)."""
    expert = ScriptedExpert(sim, np.random.default_rng(1))
    while not expert.closing and not sim.done:
        sim.camera = sim.time > sim.user.arrival_time - 0.6  # the last half second, for speed
        observation = sim.step(expert.act(sim))
    sim.close()
    assert expert.closing
    return observation.image


def test_visual_scan_is_part_of_the_object_and_does_not_touch_or_weigh():
    sim = GraspSim("table", "025_mug", 0, camera=False)
    model = sim.model
    visual = model.geom("object/visual").id
    assert model.geom_bodyid[visual] == model.body("object").id
    assert model.geom_contype[visual] == model.geom_conaffinity[visual] == 0
    assert model.geom_group[visual] == 2  # rendered; the colliding primitives are not
    assert model.body_mass[model.body("object").id] == pytest.approx(get_object("025_mug").mass)
    assert sim.object_mask("external", 160, 120).mean() > 0.003  # the scan's pixels count
    sim.close()


def _frames(seed: int, n: int = 6) -> list[np.ndarray]:
    effects = CameraEffects(seed, CONTROL_PERIOD_S)
    rng = np.random.default_rng(0)
    scene = rng.integers(0, 255, (144, 192, 3), dtype=np.uint8)
    return [effects.apply(scene, 0.01 + 0.01 * k, k * CONTROL_PERIOD_S) for k in range(n)]


def test_camera_effects_are_deterministic_per_seed_and_give_uint8_frames():
    first, again, other = _frames(3), _frames(3), _frames(4)
    for a, b in zip(first, again, strict=True):
        assert a.dtype == np.uint8 and a.shape == (144, 192, 3)
        np.testing.assert_array_equal(a, b)
    assert any((a != c).any() for a, c in zip(first, other, strict=True))


def test_a_frame_at_time_zero_starts_the_trial_again():
    effects = CameraEffects(5, CONTROL_PERIOD_S)
    dark = np.full((96, 128, 3), 30, np.uint8)
    first = effects.apply(dark, 0.2, 0.0)
    for k in range(1, 20):  # the gain adapts to the dark scene...
        effects.apply(dark, 0.2, k * CONTROL_PERIOD_S)
    assert effects.gain > 1.5
    np.testing.assert_array_equal(effects.apply(dark, 0.2, 0.0), first)  # ...until a new trial


def test_defocus_grows_nearer_than_the_focus_distance():
    assert blur_sigma(FOCUS_NEAR_M) == blur_sigma(0.3) == 0.0
    assert 0 < blur_sigma(0.03) < blur_sigma(0.01) < blur_sigma(0.005)


def test_raw_frames_still_come_and_give_a_policy_frame_like_the_fast_path():
    """Raw frames (640x480 BGR upside down) are rendered at full size; without them the policy
    frame is rendered smaller, and must look alike."""
    raw_sim = GraspSim("table", "004_sugar_box", 2, raw_frames=True, camera=False)
    fast_sim = GraspSim("table", "004_sugar_box", 2, camera=False)
    for tick in range(30):
        raw_sim.camera = fast_sim.camera = tick >= 25  # a few frames, for speed
        raw_obs = raw_sim.step(np.array([0.0, raw_sim.fe_setpoint, 0.0]))
        fast_obs = fast_sim.step(np.array([0.0, fast_sim.fe_setpoint, 0.0]))
    raw_sim.close()
    fast_sim.close()
    raw = raw_obs.raw_frame
    assert raw.shape == (480, 640, 3) and raw.dtype == np.uint8
    np.testing.assert_array_equal(to_policy_frame(raw), raw_obs.image)
    assert fast_obs.raw_frame is None
    difference = np.abs(raw_obs.image.astype(float) - fast_obs.image).mean()
    assert difference < 8
    assert _grey_std(fast_obs.image) == pytest.approx(_grey_std(raw_obs.image), rel=0.2)


def _closing_frame_of_a_user_object(tmp_path, printed: bool) -> np.ndarray:
    entry = {"name": "soup", "mass": 0.3, "rgba": [0.8, 0.2, 0.1, 1]}
    entry["primitives"] = [{"type": "cylinder", "size": [0.035, 0.06]}]
    if printed:
        entry["print"] = {"style": "label", "accent": [0.95, 0.9, 0.8], "title": "SOUP"}
    path = tmp_path / f"objects_{printed}.json"
    path.write_text(json.dumps([entry]))
    sim = GraspSim("table", "soup", 0, camera=False, objects=load_objects_file(path))
    return _frame_when_the_expert_closes(sim)


def test_a_user_objects_print_shows_near_contact(tmp_path):
    """A plain user object fills the last centimetres with its colour; a printed one shows its
    label there, as the printed YCB objects do."""
    plain = _grey_std(_closing_frame_of_a_user_object(tmp_path, printed=False))
    printed = _grey_std(_closing_frame_of_a_user_object(tmp_path, printed=True))
    assert printed >= 10 and printed > 1.5 * plain  # 18.5 against 10.6 when written


def _face_normals(vert, faces):
    normal = np.cross(vert[faces[:, 1]] - vert[faces[:, 0]], vert[faces[:, 2]] - vert[faces[:, 0]])
    area = np.linalg.norm(normal, axis=1)
    return normal / (area[:, None] + 1e-18), area, vert[faces].mean(axis=1)


@pytest.mark.parametrize("object_name", ["025_mug", "065-b_cups"])
def test_decimated_scans_keep_their_surfaces_facing_as_they_did(object_name):
    """The thin walls and flat bottoms of the cups and the mug: each decimated face faces as
    the scan's nearest face does (vertex clustering crumpled 11-12 % of their area into the
    blotches the palm camera saw), and lies within 3 mm of it."""
    vert, faces = _scan(get_object(object_name).mesh)
    low_vert, low_faces = decimate(vert, faces)
    assert len(low_faces) <= SCAN_FACES < len(faces)
    normal, _, centre = _face_normals(vert, faces)
    low_normal, low_area, low_centre = _face_normals(low_vert, low_faces)
    pick = np.random.default_rng(0).choice(len(low_faces), 800, replace=False)
    distance = ((low_centre[pick, None] - centre[None]) ** 2).sum(-1)
    nearest = distance.argmin(axis=1)
    agrees = (low_normal[pick] * normal[nearest]).sum(axis=1) > 0.7
    assert np.average(agrees, weights=low_area[pick]) > 0.95
    assert np.sqrt(distance.min(axis=1)).max() < 0.003
