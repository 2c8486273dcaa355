"""The simulated prosthesis: joint unit maps, camera, determinism, expert, collection, gym env."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import hannes_imitation.sim  # noqa: F401  (registers HannesGrasp-v0)
from hannes_imitation.cli import main
from hannes_imitation.data.merge import merge
from hannes_imitation.data.schema import GRAVITY_KEY
from hannes_imitation.data.store import DatasetStore
from hannes_imitation.device import (
    CAMERA,
    WRIST_PS,
    WRIST_PS_DEG_PER_S_PER_UNIT,
    wrist_fe_deg,
    wrist_ps_turn_deg,
)
from hannes_imitation.errors import HannesError
from hannes_imitation.sim.collect import collect
from hannes_imitation.sim.env import GraspSim
from hannes_imitation.sim.expert import ScriptedExpert
from hannes_imitation.tasks import SCENARIOS


def _hold(sim, command, seconds):
    for _ in range(round(seconds / 0.05)):
        observation = sim.step(np.asarray(command, dtype=float))
    return observation


@pytest.fixture
def free_sim():
    """A trial whose hand is still in free air for the first seconds, wrist at P/S 0, F/E 50."""
    sim = GraspSim("table", "013_apple", 4, camera=False)
    sim.initial_wrist = (0.0, 50.0)
    sim.reset()
    return sim


def test_fe_follows_a_position_command_in_device_units(free_sim):
    observation = _hold(free_sim, [0, 20, 0], 1.0)
    assert observation.encoders[1] == pytest.approx(20, abs=1.5)
    joint = free_sim.data.qpos[free_sim._qpos["wrist_FE"]]
    assert np.degrees(joint) == pytest.approx(wrist_fe_deg(20), abs=1.5)  # -32.6 deg: flexion


def test_ps_positive_velocity_is_inward_rotation_and_does_not_drift(free_sim):
    normal_before = free_sim.data.xmat[free_sim._palm].reshape(3, 3)[:, 1].copy()
    _hold(free_sim, [0, 50, 30], 0.5)
    turned = np.degrees(free_sim.ps_angle)
    assert turned == pytest.approx(0.5 * 30 * WRIST_PS_DEG_PER_S_PER_UNIT, abs=6)
    normal_after = free_sim.data.xmat[free_sim._palm].reshape(3, 3)[:, 1]
    # the palm starts facing the body's side (+y) and pronation turns it downwards
    assert normal_before[1] > 0.8 and normal_after[2] < normal_before[2] - 0.5
    _hold(free_sim, [0, 50, 0], 1.0)
    assert np.degrees(free_sim.ps_angle) == pytest.approx(turned, abs=1.0)


def test_hand_encoder_follows_the_motor_in_free_air(free_sim):
    assert _hold(free_sim, [50, 50, 0], 1.0).encoders[0] == pytest.approx(50, abs=2.5)
    closed = _hold(free_sim, [100, 50, 0], 1.0).encoders[0]
    assert 95 < closed < 101  # fully closed: the fingertips meet the thumb just short of 100
    assert _hold(free_sim, [0, 50, 0], 1.2).encoders[0] == pytest.approx(0, abs=2.5)


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("object_name", ["013_apple", "004_sugar_box", "035_power_drill"])
def test_palm_camera_sees_the_object_at_the_start_though_the_wrist_is_wrong(scenario, object_name):
    """The wrist starts 30-80 degrees off the planned P/S, and the user aims the palm camera at
    the object all the same: the first frame shows the object."""
    for seed in range(2):
        sim = GraspSim(scenario, object_name, seed, camera=False)
        offset = abs(np.degrees(sim.initial_wrist[0] - sim.plan.ps_rad))
        mask = sim.object_mask(width=160, height=120)
        sim.close()
        assert 30 <= offset <= 80, (scenario, object_name, seed, offset)
        assert mask.mean() > 0.01, (scenario, object_name, seed)


@pytest.mark.parametrize("object_name, seed", [("017_orange", 1), ("056_tennis_ball", 2)])
def test_palm_camera_has_the_real_intrinsics(object_name, seed):
    """A ball's silhouette is centred where the real camera's pinhole model projects its centre,
    with the ball far off the image centre (the user aims at it; the wrist then pans the view),
    where a wrong focal length would show. The scans are not perfect spheres: 3 pixels."""
    sim = GraspSim("table", object_name, seed, camera=False)
    for _ in range(10):  # early in the approach, the ball at rest, the wrist panning the view
        sim.step(np.array([0.0, sim.fe_setpoint, 15.0]))
    mask = sim.object_mask()
    camera = sim.model.cam("palm_camera").id
    centre = sim.data.xpos[sim._object] + np.array([0, 0, sim.scene.half_extents[2]])
    local = sim.data.cam_xmat[camera].reshape(3, 3).T @ (centre - sim.data.cam_xpos[camera])
    depth = -local[2]  # MuJoCo cameras look along their -z, image up is +y
    u = CAMERA.cx + CAMERA.fx * local[0] / depth
    v = CAMERA.cy - CAMERA.fy * local[1] / depth
    rows, cols = np.nonzero(mask)
    sim.close()
    assert 0.05 < depth < 0.6 and len(rows) > 200 and abs(u - CAMERA.cx) > 200
    assert cols.mean() == pytest.approx(u, abs=3) and rows.mean() == pytest.approx(v, abs=3)


def test_same_seed_same_trial():
    runs = []
    for _ in range(2):
        sim = GraspSim("handover", "016_pear", 11)
        expert = ScriptedExpert(sim, np.random.default_rng(12))
        frames = [sim.step(expert.act(sim)) for _ in range(15)]
        runs.append((np.stack([f.image for f in frames]), np.stack([f.encoders for f in frames])))
        sim.close()
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_expert_grasps_and_lifts_on_fixed_seeds(scenario):
    for object_name in ("013_apple", "004_sugar_box", "061_foam_brick", "024_bowl"):
        sim = GraspSim(scenario, object_name, 0, camera=False)
        expert = ScriptedExpert(sim, np.random.default_rng(1))
        while not sim.done and not sim.status.success:
            sim.step(expert.act(sim))
        assert sim.status.success, (scenario, object_name, sim.status)
        assert sim.status.sim_invalid is None
        assert sim.data.xpos[sim._object][2] - sim._object_z0 > 0.05


def test_collected_store_validates_and_raw_recordings_merge(tmp_path):
    summary = collect(
        ["shelf"],
        ["009_gelatin_box"],
        2,
        tmp_path / "sim.zarr",
        raw_dir=tmp_path / "raw",
        progress=False,
    )
    assert summary["kept"] == 2 and not summary["failed"]
    store = DatasetStore(tmp_path / "sim.zarr")
    assert store.scenarios == ["shelf", "shelf"]
    assert {k: store.labels[0][k] for k in ("object", "source", "success")} == {
        "object": "009_gelatin_box",
        "source": "sim",
        "success": True,
    }
    gravity = store.episode(0, [GRAVITY_KEY])[GRAVITY_KEY]
    assert store.optional_keys == (GRAVITY_KEY,) and gravity.shape == (store.episode_lengths[0], 3)
    np.testing.assert_allclose(np.linalg.norm(gravity, axis=1), 1.0, atol=1e-5)
    report = merge([tmp_path / "raw"], tmp_path / "merged.zarr", progress=False)
    merged = DatasetStore(tmp_path / "merged.zarr")
    np.testing.assert_array_equal(merged.episode_lengths, store.episode_lengths)
    assert all(d.dropped == 0 and d.duplicated == 0 for d in report.demos)
    np.testing.assert_array_equal(
        merged.episode(1)["image_in_hand"], store.episode(1)["image_in_hand"]
    )
    np.testing.assert_allclose(
        merged.episode(1)["mes_hand"], store.episode(1)["mes_hand"], atol=1e-4
    )


def _make_env():
    return gym.make("HannesGrasp-v0", scenario="shelf", object_name="016_pear")


def test_gym_env_spaces_and_async_vector_env():
    env = _make_env()
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and info["object"] == "016_pear"
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert not truncated and info["time"] == pytest.approx(0.05)
    assert env.observation_space.contains(obs) and reward == 0 and not terminated
    env.close()
    vector = gym.vector.AsyncVectorEnv([_make_env, _make_env], context="forkserver")
    try:
        obs, _ = vector.reset(seed=[1, 2])
        obs, *_ = vector.step(vector.action_space.sample())
        assert obs["image"].shape == (2, 96, 128, 3)
    finally:
        vector.close()


def test_gym_env_observes_the_dead_reckoned_ps_turn_beside_the_true_angle():
    env = _make_env()
    obs, _ = env.reset(seed=3)
    assert obs["ps_turn_deg"][0] == 0.0
    sim = env.unwrapped.sim
    start_deg = np.degrees(sim.ps_angle)
    velocity = WRIST_PS.low if start_deg > 0 else WRIST_PS.high  # 45 degrees, clear of a stop
    for _ in range(10):  # twice the joint's bound asked: the hand receives the bound
        obs, *_ = env.step(np.array([0.0, 50.0, 2 * velocity]))
    assert obs["ps_turn_deg"][0] == pytest.approx(10 * wrist_ps_turn_deg(velocity))
    # the wrist follows within its servo's lag
    assert np.degrees(sim.ps_angle) - start_deg == pytest.approx(obs["ps_turn_deg"][0], abs=10)
    obs, _ = env.reset(seed=4)
    assert obs["ps_turn_deg"][0] == 0.0
    env.close()


def test_bad_scenario_or_object_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(HannesError, match="unknown scenario"):
        GraspSim("kitchen", "013_apple", 0)
    assert (
        main(
            [
                "sim",
                "render",
                "--scenario",
                "table",
                "--object",
                "999_rock",
                "--out",
                str(tmp_path / "x.png"),
            ]
        )
        == 2
    )
    assert (
        "unknown object(s) 999_rock; use seen, unseen, all or ids from" in capsys.readouterr().err
    )


def test_user_objects_from_a_file(tmp_path, capsys):
    objects = tmp_path / "objects.json"
    objects.write_text(
        '[{"name": "my_can", "mass": 0.3, "rgba": [0.2, 0.6, 0.9, 1],'
        ' "primitives": [{"type": "cylinder", "size": [0.033, 0.06]}]}]'
    )
    out = tmp_path / "mine.zarr"
    assert (
        main(
            [
                "sim",
                "collect",
                "--scenarios",
                "table",
                "--objects",
                "my_can",
                "--objects-file",
                str(objects),
                "--episodes-per-object",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert DatasetStore(out).labels[0]["object"] == "my_can"
    capsys.readouterr()
    assert (
        main(
            [
                "sim",
                "collect",
                "--objects-file",
                str(tmp_path / "nope.json"),
                "--out",
                str(tmp_path / "x.zarr"),
            ]
        )
        == 2
    )
    assert "cannot read objects file" in capsys.readouterr().err


def test_unknown_renderer_is_one_line_with_the_fix():
    import os
    import subprocess
    import sys

    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "hannes_imitation.cli",
            "sim",
            "render",
            "--scenario",
            "table",
            "--object",
            "013_apple",
            "--out",
            "never.png",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "MUJOCO_GL": "nonsense"},
    )
    assert done.returncode == 2
    assert done.stderr.startswith("error: MUJOCO_GL='nonsense' is not a renderer")
    assert "libegl1" in done.stderr and "Traceback" not in done.stderr


def test_camera_gravity_turns_with_the_wrist():
    """The auxiliary target is the palm camera's own: turning P/S by 30 degrees turns gravity
    in the camera frame by nearly as much (the camera looks along the forearm only roughly)."""
    sim = GraspSim("table", "013_apple", 0, camera=False)
    before = sim.camera_gravity()
    sim.data.qpos[sim._qpos["wrist_PS"]] += np.radians(30)
    mujoco.mj_forward(sim.model, sim.data)
    turned = np.degrees(np.arccos(np.clip(before @ sim.camera_gravity(), -1, 1)))
    assert 20 < turned <= 30.5
