"""The visual-servo baseline: its law converges on a static target, its trigger logic (no
rotation before the trigger, top vs side from the segment, preset reached and held), its tracker,
its policy contract, its errors, and one closed-loop trial in the simulation on true masks."""

import numpy as np
import pytest

from hannes_imitation.baselines.segmentation import BACKGROUND, SIDE, TOP
from hannes_imitation.baselines.visual_servo import (
    FE_IMAGE_SIGN,
    FE_UNITS_PER_DEG,
    HOLD,
    PS_IMAGE_SIGN,
    ROTATE,
    TRACK,
    Intrinsics,
    SegmentTracker,
    ServoConfig,
    VisualServoPolicy,
    load_visual_servo,
    servo_rates,
)
from hannes_imitation.control.interfaces import Policy, PolicyObservation
from hannes_imitation.device import (
    CAMERA,
    CONTROL_PERIOD_S,
    WRIST_FE_UNITS_PER_S,
    WRIST_PS,
    WRIST_PS_DEG_PER_S_PER_UNIT,
    WRIST_PS_RANGE_DEG,
)
from hannes_imitation.errors import HannesError
from hannes_imitation.evaluate import TrialJob, check_policy_spec, run_trial

H, W = CAMERA.policy_height, CAMERA.policy_width
INTRINSICS = Intrinsics.for_frame(W, H)
CONFIG = ServoConfig()


def disc(u: float, v: float, radius: float = 10.0, label: int = TOP, ry: float | None = None):
    """A label image with one filled ellipse (a disc unless `ry` is given)."""
    vv, uu = np.mgrid[0:H, 0:W]
    ry = radius if ry is None else ry
    inside = ((uu - u) / radius) ** 2 + ((vv - v) / ry) ** 2 <= 1.0
    return np.where(inside, label, BACKGROUND).astype(np.uint8)


class World:
    """A static target seen by a camera that only rotates: the P/S angle pans the image and the
    F/E angle tilts it (the palm camera's geometry), with the motors' speed limits."""

    def __init__(self, target_deg=(15.0, -10.0), ps_deg=0.0, fe_units=50.0, label=TOP, radius=10):
        self.target_deg, self.ps_deg, self.fe_units = target_deg, ps_deg, fe_units
        self.ps0, self.fe0 = ps_deg, fe_units  # the target's angles are from the start pose
        self.label, self.radius = label, radius
        self.time = 0.0

    def pixel(self) -> tuple[float, float]:
        fe_deg = (self.fe_units - self.fe0) / FE_UNITS_PER_DEG
        ax = np.radians(self.target_deg[0] + PS_IMAGE_SIGN * (self.ps_deg - self.ps0))
        ay = np.radians(self.target_deg[1] + FE_IMAGE_SIGN * fe_deg)
        return INTRINSICS.pixel(np.tan(ax), np.tan(ay))

    def labels(self, image) -> np.ndarray:  # the segmenter of this world
        return disc(*self.pixel(), radius=self.radius, label=self.label)

    def observation(self, trigger=False) -> PolicyObservation:
        return PolicyObservation(
            images=np.zeros((1, H, W, 3), np.uint8),
            encoders=np.array([[12.0, self.fe_units]]),
            times=np.array([self.time]),
            trigger=trigger,
        )

    def apply(self, action: np.ndarray) -> None:
        _, fe_ref, ps = action
        self.ps_deg = float(
            np.clip(
                self.ps_deg + ps * WRIST_PS_DEG_PER_S_PER_UNIT * CONTROL_PERIOD_S,
                *WRIST_PS_RANGE_DEG,
            )
        )
        step = WRIST_FE_UNITS_PER_S * CONTROL_PERIOD_S
        self.fe_units += float(np.clip(fe_ref - self.fe_units, -step, step))
        self.time += CONTROL_PERIOD_S

    def error_deg(self) -> np.ndarray:
        x, y = INTRINSICS.normalized(*self.pixel())
        return np.degrees(np.arctan([x, y]))


def run(policy, world, ticks, trigger_at=None):
    actions = []
    for k in range(ticks):
        trigger = trigger_at is not None and k >= trigger_at
        chunk = policy.predict(world.observation(trigger))
        assert chunk.actions.shape == (4, 3) and chunk.start_time == world.time
        assert np.all(chunk.actions == chunk.actions[0])  # one action, held for late ticks
        actions.append(chunk.actions[0].copy())
        world.apply(chunk.actions[0])
    return np.array(actions)


# -- the law -----------------------------------------------------------------------------------
@pytest.mark.parametrize("target", [(15.0, -10.0), (-20.0, 12.0), (3.0, 18.0)])
def test_servo_law_centres_a_static_target_to_within_the_dead_band(target):
    world = World(target_deg=target)
    policy = VisualServoPolicy(world)
    errors = [np.abs(world.error_deg())]
    for _ in range(40):  # 2 s
        run(policy, world, 1)
        errors.append(np.abs(world.error_deg()))
    errors = np.array(errors)
    assert errors[0].max() > 10
    assert errors[-1].max() <= CONFIG.dead_band_deg + 0.5
    # it converges without overshooting past the dead-band on the way
    assert np.all(np.diff(errors.max(1)) <= 0.5)
    # and, once inside, it stops: no P/S velocity, an F/E reference that no longer moves
    tail = run(policy, world, 10)
    assert np.all(tail[:, 2] == 0) and np.ptp(tail[:, 1]) == 0


def test_law_signs_gains_dead_band_and_saturation():
    # target to the right (x > 0): pronate, since pronation moves the scene towards -u
    ps, fe = servo_rates(np.tan(np.radians(5.0)), 0.0)
    assert ps == pytest.approx(CONFIG.gain_ps * 5.0 / WRIST_PS_DEG_PER_S_PER_UNIT) and fe == 0
    # target below the centre (y > 0): F/E towards 0, since F/E towards 100 moves it down
    ps, fe = servo_rates(0.0, np.tan(np.radians(5.0)))
    assert ps == 0 and fe < 0
    assert servo_rates(np.tan(np.radians(1.0)), np.tan(np.radians(-1.0))) == (0.0, 0.0)
    ps, fe = servo_rates(np.tan(np.radians(80.0)), np.tan(np.radians(-60.0)))
    assert ps == WRIST_PS.high and fe == CONFIG.max_fe_units_per_s


def test_the_fe_reference_starts_from_the_encoder_and_stays_near_it():
    world = World(target_deg=(0.0, 18.0), fe_units=70.0)
    policy = VisualServoPolicy(world)
    first = policy.predict(world.observation()).actions[0]
    assert first[1] == pytest.approx(70.0 - CONFIG.max_fe_units_per_s * CONTROL_PERIOD_S)
    assert first[0] == 12.0  # the hand: its encoder, untouched (controls_hand is False)
    world.fe_units = 70.0  # a motor that does not follow: the reference may not run away
    for _ in range(20):
        action = policy.predict(world.observation()).actions[0]
    assert action[1] == pytest.approx(70.0 - CONFIG.fe_lead_units)


def test_no_motion_on_a_segment_too_close_to_servo_on():
    world = World(target_deg=(12.0, 8.0), radius=80)  # fills more than half the frame
    actions = run(VisualServoPolicy(world), world, 10)
    assert np.all(actions[:, 2] == 0) and np.all(actions[:, 1] == 50.0)


# -- the trigger -------------------------------------------------------------------------------
def test_no_rotation_before_the_trigger_then_top_goes_to_full_pronation_and_holds():
    world = World(target_deg=(0.0, 0.0), ps_deg=-60.0, label=TOP)
    policy = VisualServoPolicy(world)
    before = run(policy, world, 30)
    assert np.all(before[:, 2] == 0) and policy.phase == TRACK and policy.decision is None
    assert world.ps_deg == -60.0
    after = run(policy, world, 120, trigger_at=0)
    assert policy.decision == "top" and policy.phase == HOLD and policy.settled
    rotating = np.flatnonzero(after[:, 2] != 0)
    assert np.all(after[rotating, 2] == WRIST_PS.high)  # full speed towards pronation...
    assert rotating[0] == 0 and np.all(np.diff(rotating) == 1)  # ...at once, in one go...
    # ...for as long as the whole range takes (the policy does not know where P/S started)
    span = WRIST_PS_RANGE_DEG[1] - WRIST_PS_RANGE_DEG[0]
    needed = span / (WRIST_PS.high * WRIST_PS_DEG_PER_S_PER_UNIT * CONTROL_PERIOD_S)
    assert len(rotating) == pytest.approx(
        needed + CONFIG.rotation_margin_s / CONTROL_PERIOD_S, abs=1
    )
    assert world.ps_deg == WRIST_PS_RANGE_DEG[1]  # the preset: full pronation
    assert policy.ps_bounds == (WRIST_PS_RANGE_DEG[1], WRIST_PS_RANGE_DEG[1])
    assert np.all(after[rotating[-1] + 1 :, 2] == 0)  # then it holds...
    assert np.ptp(after[:, 1]) == 0  # ...and F/E held its servoed reference throughout


def test_side_segment_keeps_the_servoed_wrist_and_settles_at_once():
    world = World(target_deg=(10.0, -6.0), label=SIDE)
    policy = VisualServoPolicy(world)
    run(policy, world, 30)
    ps, fe = world.ps_deg, world.fe_units
    after = run(policy, world, 40, trigger_at=0)
    assert policy.decision == "side" and policy.settled
    assert np.all(after[:, 2] == 0) and np.ptp(after[:, 1]) == 0
    assert world.ps_deg == ps and world.fe_units == pytest.approx(fe, abs=0.5)


@pytest.mark.parametrize(
    ("top_share", "expected"), [(1.0, "top"), (0.7, "top"), (0.3, "side"), (0.0, "side")]
)
def test_grasp_type_is_the_vote_of_the_segments_pixels(top_share, expected):
    class Mixed:
        def labels(self, image):
            labels = disc(W / 2, H / 2, radius=20, label=SIDE)
            rows = np.flatnonzero(labels.any(1))
            cut = rows[0] + round(top_share * len(rows))
            labels[: int(cut)][labels[: int(cut)] == SIDE] = TOP
            return labels

    policy = VisualServoPolicy(Mixed())
    world = World()
    run(policy, world, 5)
    run(policy, world, 1, trigger_at=0)
    assert policy.decision == expected


def test_elongated_and_compact_segments_vote_by_their_labels_not_their_shape():
    """An elongated segment is not a side grasp by itself: seen along the approach, the banana
    (top) is as elongated as the mustard bottle (side); the labels decide."""
    for label, kind in ((TOP, "top"), (SIDE, "side")):
        for ry in (4.0, 14.0):  # elongated 3.5:1, compact (round)
            world = World(target_deg=(0.0, 0.0), label=label)
            world.labels = lambda image, label=label, ry=ry: disc(W / 2, H / 2, 14, label, ry=ry)
            policy = VisualServoPolicy(world)
            run(policy, world, 3)
            run(policy, world, 1, trigger_at=0)
            assert policy.decision == kind


def test_trigger_without_any_segment_does_not_rotate():
    class Nothing:
        def labels(self, image):
            return np.zeros((H, W), np.uint8)

    policy = VisualServoPolicy(Nothing())
    actions = run(policy, World(), 20, trigger_at=5)
    assert policy.decision == "none" and policy.settled and np.all(actions[:, 2] == 0)


def test_the_decision_is_taken_once_at_the_trigger():
    world = World(target_deg=(0.0, 0.0), label=TOP)
    policy = VisualServoPolicy(world)
    run(policy, world, 10)
    run(policy, world, 2, trigger_at=0)
    assert policy.phase == ROTATE and policy.decision == "top"
    world.label = SIDE  # what the camera sees later no longer matters
    run(policy, world, 60, trigger_at=0)
    assert policy.decision == "top" and policy.phase == HOLD
    policy.reset()
    assert policy.phase == TRACK and policy.decision is None and policy.fe_reference is None


# -- tracking ----------------------------------------------------------------------------------
def test_tracker_keeps_its_target_when_a_bigger_segment_appears():
    tracker = SegmentTracker(CONFIG)
    first = tracker.update(disc(60, 48, radius=8))
    assert first.centroid == pytest.approx((60, 48), abs=0.5)
    distractor = disc(110, 20, radius=14)
    both = np.maximum(disc(63, 49, radius=8), distractor)
    assert tracker.update(both).centroid == pytest.approx((63, 49), abs=0.5)
    # the target vanishes: no segment is taken for it until the track is lost...
    for _ in range(CONFIG.lost_frames - 1):
        assert tracker.update(distractor) is None
    # ...then the tracker acquires what there is
    assert tracker.update(distractor) is None
    assert tracker.update(distractor).centroid == pytest.approx((110, 20), abs=0.5)


def test_first_acquisition_prefers_big_central_segments_and_ignores_specks():
    tracker = SegmentTracker(CONFIG)
    labels = np.maximum(disc(64, 48, radius=9), disc(8, 8, radius=11))
    labels[90, 120] = TOP  # one pixel: noise
    assert tracker.update(labels).centroid == pytest.approx((64, 48), abs=0.5)


# -- the contract and its errors ---------------------------------------------------------------
def test_policy_protocol_and_device_units():
    world = World()
    policy = VisualServoPolicy(world)
    assert isinstance(policy, Policy)
    assert (policy.obs_steps, policy.action_steps, policy.controls_hand) == (1, 1, False)
    actions = run(policy, world, 5)
    assert np.all(np.abs(actions[:, 2]) <= WRIST_PS.high)
    assert np.all((actions[:, 1] >= 0) & (actions[:, 1] <= 100))


def test_missing_segmenter_is_a_clear_hannes_error(tmp_path):
    with pytest.raises(HannesError, match="train-segmenter"):
        load_visual_servo(None)
    with pytest.raises(HannesError, match=r"does not exist.*train-segmenter"):
        load_visual_servo(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(HannesError, match="not a segmenter checkpoint"):
        load_visual_servo(tmp_path / "empty")
    with pytest.raises(HannesError, match="segmenter"):
        check_policy_spec("visual-servo:")


# -- the simulation ----------------------------------------------------------------------------
def test_image_motion_signs_match_the_simulation():
    import hannes_imitation.sim  # noqa: F401
    from hannes_imitation.sim.env import GraspSim

    sim = GraspSim("table", "025_mug", 1, camera=False)
    # the user aims the palm camera at the mug with the wrist 57 degrees short of full
    # pronation (so pronating is not stopped by the joint limit); the forearm held still, so
    # that the image moves by the wrist's rotation alone
    assert np.degrees(sim.initial_wrist[0]) < 60
    sim.user.approach_position = lambda t: sim.user.start
    sim.reset()

    def centroid():
        vs, us = np.nonzero(sim.object_mask(width=W, height=H))
        return np.array([us.mean(), vs.mean()])

    try:
        fe = sim.fe_setpoint
        for command, moved, along in (
            ([0, fe, 10.0], PS_IMAGE_SIGN, 0),
            ([0, fe + 8, 0], FE_IMAGE_SIGN, 1),
        ):
            sim.reset()
            start, ps0 = centroid(), sim.ps_angle
            fe0 = sim.fe_units()
            for _ in range(4):
                sim.step(np.array(command))
            shift = centroid() - start
            turned = (
                (sim.ps_angle - ps0)
                if along == 0
                else np.radians((sim.fe_units() - fe0) / FE_UNITS_PER_DEG)
            )
            focal = INTRINSICS.fx if along == 0 else INTRINSICS.fy
            assert np.sign(shift[along]) == np.sign(moved)
            # about one focal length per radian (pure rotation)
            assert abs(shift[along]) == pytest.approx(focal * abs(turned), rel=0.3)
            assert abs(shift[1 - along]) < 0.3 * abs(shift[along])
    finally:
        sim.close()


def test_closed_loop_on_true_masks_tracks_and_ends_in_the_right_wrist_configuration():
    """A side grasp on the shelf: the user aims the palm camera at the bottle, the servo keeps
    it centred through the approach and the wrist faces it when the hand closes. (Side grasps
    from a start far above often end 20-50 degrees off: the servo lags the approach.)"""
    outcome = run_trial(
        TrialJob("visual-servo:ground-truth", "shelf", "006_mustard_bottle", 5, seed=0)
    )
    result = {**outcome.extra, "lifted": outcome.success}
    assert result["tracking_ok"] and result["in_view_share"] == 1.0
    assert result["decision"] == result["planned"] == "side"
    assert result["wrist_ok"] and result["normal_error_deg"] < 20
    # judged once the wrist had its preset, not at the first (noisy) hand command
    assert result["judged_at"] >= result["trigger_time"] > 0.5
    assert result["success"] and result["lifted"]
