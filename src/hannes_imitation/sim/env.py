"""One simulated grasp trial at the control rate: the prosthesis, its palm camera and the user.

`GraspSim.step(command)` takes one command in device units ([hand position, F/E position,
P/S velocity]), runs 50 ms of physics (1 ms steps) and returns what the real device would give:
the palm frame and the two encoders. The motors behave like the Hannes ones as far as the
device spec says: position set-points are followed at a limited speed, and the P/S velocity is
integrated into an angle held by a stiff servo (a geared motor does not drift under load).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..device import (
    CAMERA,
    CONTROL_PERIOD_S,
    DOFS,
    HAND,
    HAND_UNITS_PER_S,
    WRIST_FE,
    WRIST_FE_UNITS_PER_S,
    WRIST_PS_DEG_PER_S_PER_UNIT,
    WRIST_PS_RANGE_DEG,
    wrist_fe_deg,
    wrist_fe_units,
)
from ..frames import to_policy_frame
from .appearance import rotate_body_hue
from .camera_effects import CameraEffects, view_distance
from .grasp import GraspPlan, plan_grasp
from .hand import TENDON_CLOSED
from .objects import ObjectSpec, get_object
from .renderer import SceneRenderer
from .scene import HANDOVER_WELD, OBJECT_BODY, PARTNER_HAND, build_scene
from .user import SimulatedUser, pre_grasp, start_in_view

PHYSICS_STEPS_PER_TICK = round(CONTROL_PERIOD_S / 0.001)
EPISODE_SECONDS = 10.0
LIFT_SUCCESS_M = 0.05  # lifted at least this much above where it started...
HOLD_SUCCESS_S = 0.5  # ...for at least this long
TAIL_AFTER_SUCCESS_S = 0.5  # a trial or demo runs on this long after its success
# The wrist is judged right when, as the hand starts closing (its set-point this far from open),
# the palm's normal is within this angle of the grasp plan's approach direction.
CLOSING_UNITS = 5.0
WRIST_TOLERANCE_DEG = 20.0
MAX_PENETRATION_M = 0.005  # deeper contacts mean the physics went wrong
MAX_OBJECT_SPEED = 2.0  # m/s, faster without being thrown means the physics went wrong
RESTING_SPEED = 0.5  # m/s: below this a deep contact with a support is a solver error
ENCODER_NOISE_UNITS = 0.3
INITIAL_PS_OFFSET_DEG = (30.0, 80.0)  # the wrist's start, away from the planned P/S
START_TRIES = 12  # wrist and start draws until one starts clear of everything
USER_JOINTS = ("user_x", "user_y", "user_z", "user_yaw", "user_pitch")
# Without raw frames the palm camera renders at 1.5 times the policy size, not at 640x480:
# area-downsampled, it gives nearly the same policy frame in a fraction of the time.
POLICY_RENDER_SIZE = (3 * CAMERA.policy_width // 2, 3 * CAMERA.policy_height // 2)


@dataclass
class Observation:
    """What the real device gives the controller at one tick."""

    time: float
    image: np.ndarray | None  # (96, 128, 3) uint8 RGB, the policy's image (None: camera off)
    encoders: np.ndarray  # (2,) hand, F/E in device units
    raw_frame: np.ndarray | None = None  # (480, 640, 3) uint8 BGR upside down, as recorded


@dataclass
class TrialStatus:
    success: bool = False
    sim_invalid: str | None = None  # why the physics is not to be trusted, if it is not
    lifted_for: float = 0.0
    events: list[str] = field(default_factory=list)


class SuccessTail:
    """Ends a trial `tail_s` after its success was first seen (by the check that saw it, at the
    time it was made), so the hold after the lift is part of the trial. One a trial."""

    def __init__(self, tail_s: float = TAIL_AFTER_SUCCESS_S):
        self.tail_s = tail_s
        self.seen_at: float | None = None

    def over(self, sim: GraspSim, now: float | None = None) -> bool:
        """Whether the tail has passed at `now` (the simulation's time by default)."""
        now = sim.time if now is None else now
        if self.seen_at is None and sim.status.success:
            self.seen_at = now
        return self.seen_at is not None and now - self.seen_at >= self.tail_s


def _initial_wrist(plan: GraspPlan, rng: np.random.Generator) -> tuple[float, float]:
    """Where the wrist starts (P/S rad, F/E units): as in the paper's demonstrations, in a random
    configuration away from the grasp pose, so that a hand which never turns its wrist meets
    the object at the wrong orientation. P/S is 30-80 degrees off the plan, to either side
    (mirrored back into the joint range); F/E up to 25 units off."""
    ps_lo, ps_hi = WRIST_PS_RANGE_DEG
    offset = rng.uniform(*INITIAL_PS_OFFSET_DEG) * rng.choice((-1.0, 1.0))
    ps = np.degrees(plan.ps_rad) + offset
    if not ps_lo <= ps <= ps_hi:
        ps = np.degrees(plan.ps_rad) - offset
    fe_goal = wrist_fe_units(np.degrees(plan.fe_rad))
    fe = np.clip(fe_goal + rng.uniform(-25, 25), WRIST_FE.low, WRIST_FE.high)
    return float(np.radians(np.clip(ps, ps_lo, ps_hi))), float(fe)


class GraspSim:
    """A grasp trial of `object_name` in `scenario`, deterministic for a seed."""

    def __init__(
        self,
        scenario: str,
        object_name: str,
        seed: int,
        *,
        use_mesh: bool = False,
        camera: bool = True,
        raw_frames: bool = False,
        objects: Mapping[str, ObjectSpec] | None = None,
        object_hue: float = 0.0,
    ):
        """`objects` adds objects by name (e.g. from `load_objects_file`) to the catalogue's;
        `object_hue` turns the object's colours by that many turns of the hue circle (training
        demonstrations whose colours do not tell the grasp: `collect(object_hue_jitter=...)`)."""
        self.scenario, self.object_name, self.seed = scenario, object_name, seed
        self.camera, self.raw_frames = camera, raw_frames
        rng = np.random.default_rng(seed)
        self.model, self.scene = build_scene(
            scenario,
            get_object(object_name, objects),
            rng,
            use_mesh=use_mesh,
        )
        if object_hue:
            rotate_body_hue(self.model, OBJECT_BODY, object_hue)
        self.data = mujoco.MjData(self.model)
        yaw = rng.uniform(-0.15, 0.15)
        pitch = rng.uniform(-0.05, 0.25)
        self.plan: GraspPlan = plan_grasp(self.scene, yaw, pitch)
        self._ids()
        self.initial_wrist, start = self._choose_start(rng)
        self.user = SimulatedUser(self.plan, start, rng)
        self._noise = np.random.default_rng(seed + 7919)
        self._renderers: dict[tuple[int, int], SceneRenderer] = {}  # by size, made on first use
        self.camera_effects = CameraEffects(seed, CONTROL_PERIOD_S)
        self.reset()

    def _ids(self) -> None:
        m = self.model
        self._act = {a: m.actuator(a).id for a in (*USER_JOINTS, "wrist_PS", "wrist_FE", "hand")}
        self._qpos = {j: m.joint(j).qposadr[0] for j in (*USER_JOINTS, "wrist_PS", "wrist_FE")}
        self._object = m.body(OBJECT_BODY).id
        self._object_qvel = m.jnt_dofadr[m.body_jntadr[self._object]]
        palm = m.body("palm").id
        self._hand_bodies = {b for b in range(m.nbody) if self._in_subtree(b, palm)}
        self._is_hand_body = np.isin(np.arange(m.nbody), list(self._hand_bodies))
        self._thumb_bodies = {b for b in self._hand_bodies if m.body(b).name.startswith("thumb")}
        self._finger_bodies = {b for b in self._hand_bodies if m.body(b).name.startswith("finger")}
        self._partner = m.body(PARTNER_HAND).mocapid[0] if self.scenario == "handover" else None
        self._weld = m.equality(HANDOVER_WELD).id if self.scenario == "handover" else None
        self._palm = palm
        self._camera = m.cam("palm_camera").id
        forearm = m.joint("user_x").bodyid[0]
        self._user_bodies = {b for b in range(m.nbody) if self._in_subtree(b, forearm)}

    def _in_subtree(self, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = self.model.body_parentid[body]
        return False

    # -- the start -------------------------------------------------------------------------
    def _choose_start(self, rng: np.random.Generator) -> tuple[tuple[float, float], np.ndarray]:
        """The wrist's start angles and the wrist's start position, with the palm camera aimed
        at the object: the first draw that comes level with the pre-grasp point or from above
        (a person does not reach up from under a table) and, on the first half of its way,
        touches nothing. After START_TRIES draws the last one is raised to that level."""
        scratch = mujoco.MjData(self.model)
        pre = pre_grasp(self.plan)
        for _ in range(START_TRIES):
            wrist = _initial_wrist(self.plan, rng)
            self._set_pose(scratch, np.zeros(3), wrist)
            offset = scratch.cam_xpos[self._camera].copy()
            direction = -scratch.cam_xmat[self._camera].reshape(3, 3)[:, 2]  # cameras look along -z
            start = start_in_view(self._object_centre(), offset, direction, rng)
            if start[2] >= pre[2] and not any(
                self._touches(scratch, start + (pre - start) * s, wrist) for s in (0.0, 0.25, 0.5)
            ):
                return wrist, start
        start[2] = max(start[2], pre[2])
        return wrist, start

    def _object_centre(self) -> np.ndarray:
        rotation = np.zeros(9)
        mujoco.mju_quat2Mat(rotation, self.scene.object_quat)
        local = np.array([*self.scene.centroid_xy, self.scene.half_extents[2]])
        return self.scene.object_pos + rotation.reshape(3, 3) @ local

    def _set_pose(self, data: mujoco.MjData, wrist_pos: np.ndarray, wrist: tuple[float, float]):
        """Put the forearm at `wrist_pos` (aimed as planned) and the wrist at (P/S rad, F/E
        units), commands included, and update the kinematics."""
        ps, fe_units = wrist
        forearm = (*wrist_pos, self.plan.forearm_yaw, self.plan.forearm_pitch)
        pose = dict(zip(USER_JOINTS, forearm, strict=True))
        pose.update(wrist_PS=ps, wrist_FE=np.radians(wrist_fe_deg(fe_units)))
        for joint, value in pose.items():
            data.qpos[self._qpos[joint]] = value
            data.ctrl[self._act[joint]] = value
        mujoco.mj_forward(self.model, data)

    def _touches(self, data: mujoco.MjData, wrist_pos: np.ndarray, wrist: tuple[float, float]):
        """Whether the forearm and hand, posed so, touch anything."""
        self._set_pose(data, wrist_pos, wrist)
        bodies = self.model.geom_bodyid
        return any(
            bodies[c.geom1] in self._user_bodies or bodies[c.geom2] in self._user_bodies
            for c in data.contact[: data.ncon]
        )

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> Observation:
        mujoco.mj_resetData(self.model, self.data)
        self.time = 0.0
        self.status = TrialStatus()
        self.ps_target, fe_units = self.initial_wrist
        self.fe_setpoint, self.hand_setpoint = fe_units, 0.0
        self._set_pose(self.data, self.user.start, self.initial_wrist)
        self._object_z0 = float(self.data.xpos[self._object][2])
        self._object_peak = self._object_z0
        return self.observe()

    @property
    def ps_angle(self) -> float:
        """True P/S angle (rad): privileged, the device has no P/S encoder."""
        return float(self.data.qpos[self._qpos["wrist_PS"]])

    @property
    def palm_centre(self) -> np.ndarray:
        return self.data.xpos[self._palm].copy()

    def camera_gravity(self) -> np.ndarray:
        """Gravity's unit direction in the palm camera's frame (x right, y up, z out of the
        lens): privileged, the camera's roll and pitch that only its picture shows the device."""
        rotation = self.data.cam_xmat[self._camera].reshape(3, 3)  # camera axes in world
        return rotation.T @ np.array([0.0, 0.0, -1.0])

    def distance_to_grasp_m(self) -> float:
        """How far the forearm still is from the grasp pose (privileged; 0 once arrived): the
        palm-to-object distance the offline analysis bins errors by."""
        wrist = np.array([self.data.qpos[self._qpos[joint]] for joint in USER_JOINTS[:3]])
        return float(np.linalg.norm(wrist - self.user.target))

    def approach_error_deg(self) -> float:
        """Angle between the palm's normal and the grasp plan's approach direction (privileged:
        how right the wrist is, whatever moved it)."""
        normal = self.data.xmat[self._palm].reshape(3, 3)[:, 1]
        return float(np.degrees(np.arccos(np.clip(normal @ self.plan.approach, -1.0, 1.0))))

    def hand_units(self) -> float:
        return float(self.data.ten_length[0] / TENDON_CLOSED * HAND.span)

    def fe_units(self) -> float:
        return wrist_fe_units(np.degrees(self.data.qpos[self._qpos["wrist_FE"]]))

    # -- one tick ----------------------------------------------------------------------------
    def step(self, command: np.ndarray) -> Observation:
        """Apply one command (clamped to the device bounds) and advance one control period."""
        hand, fe, ps_velocity = (
            float(np.clip(c, d.low, d.high)) for c, d in zip(command, DOFS, strict=True)
        )
        dt = CONTROL_PERIOD_S
        self.hand_setpoint += np.clip(
            hand - self.hand_setpoint, -HAND_UNITS_PER_S * dt, HAND_UNITS_PER_S * dt
        )
        self.fe_setpoint += np.clip(
            fe - self.fe_setpoint, -WRIST_FE_UNITS_PER_S * dt, WRIST_FE_UNITS_PER_S * dt
        )
        self.ps_target = float(
            np.clip(
                self.ps_target + np.radians(ps_velocity * WRIST_PS_DEG_PER_S_PER_UNIT) * dt,
                *np.radians(WRIST_PS_RANGE_DEG),
            )
        )
        ctrl = self.data.ctrl
        ctrl[self._act["hand"]] = self.hand_setpoint / HAND.span * TENDON_CLOSED
        ctrl[self._act["wrist_FE"]] = np.radians(wrist_fe_deg(self.fe_setpoint))
        ctrl[self._act["wrist_PS"]] = self.ps_target
        wrist = self.user.update(self.time, self.hand_units(), self.grips_object())
        for joint, value in zip(USER_JOINTS[:3], wrist, strict=True):
            ctrl[self._act[joint]] = value
        partner_feels_it = self.user.saw_hold or self.user.lifting
        if self._weld is not None and partner_feels_it and self.data.eq_active[self._weld]:
            self.data.eq_active[self._weld] = 0  # the partner lets go once the hand holds it
            self.status.events.append(f"partner released at {self.time:.2f} s")
        for _ in range(PHYSICS_STEPS_PER_TICK):
            if self._partner is not None and not self.data.eq_active[self._weld]:
                self.data.mocap_pos[self._partner][2] -= 0.0002  # hand withdraws downwards
            mujoco.mj_step(self.model, self.data)
            self._check_physics()
        self.time += dt
        self._update_success()
        return self.observe()

    def _object_contacts(self) -> tuple[set[int], float, float]:
        """Hand bodies touching the object, and the deepest penetration of the object into the
        hand and into anything else. Runs after every physics step, so on arrays, not per
        contact in Python."""
        d = self.data
        if d.ncon == 0:
            return set(), 0.0, 0.0
        contacts = d.contact
        b1, b2 = self.model.geom_bodyid[contacts.geom1], self.model.geom_bodyid[contacts.geom2]
        mine = (b1 == self._object) | (b2 == self._object)
        if not mine.any():
            return set(), 0.0, 0.0
        other = np.where(b1 == self._object, b2, b1)[mine]
        dist = contacts.dist[mine]
        hand = self._is_hand_body[other]
        into_hand = min(0.0, dist[hand].min()) if hand.any() else 0.0
        into_other = min(0.0, dist[~hand].min()) if not hand.all() else 0.0
        return set(other[hand].tolist()), float(into_hand), float(into_other)

    def grips_object(self) -> bool:
        """The object is touched from opposing sides: by the thumb and a finger, or by the palm
        and a finger (a handle wrapped against the palm)."""
        touching, _, _ = self._object_contacts()
        fingers = bool(touching & self._finger_bodies)
        return fingers and bool(touching & self._thumb_bodies or self._palm in touching)

    def _check_physics(self) -> None:
        """Flag the trial when the object penetrates something or moves faster than a fall from
        its highest point (plus MAX_OBJECT_SPEED) explains: a dropped object is a failure, an
        object shot out of the hand by the solver is a simulation error."""
        if self.status.sim_invalid:
            return
        z = self.data.xpos[self._object][2]
        self._object_peak = max(self._object_peak, z)
        fall = math.sqrt(2 * 9.81 * (self._object_peak - z))
        speed = math.hypot(*self.data.qvel[self._object_qvel : self._object_qvel + 3])
        d = self.data
        # only a contact deeper than the limit somewhere can be one of the object's: the
        # object's contacts are looked at (after every physics step) only then
        if d.ncon and d.contact.dist.min() < -MAX_PENETRATION_M:
            _, into_hand, into_other = self._object_contacts()
            # an object landing after a drop may sink in briefly: only resting contacts count
            deepest = min(into_hand, into_other if speed < RESTING_SPEED else 0.0)
            if deepest < -MAX_PENETRATION_M:
                self.status.sim_invalid = (
                    f"penetration {-deepest * 1000:.1f} mm at {self.time:.2f} s"
                )
                return
        if speed > MAX_OBJECT_SPEED + fall:
            self.status.sim_invalid = f"object speed {speed:.1f} m/s at {self.time:.2f} s"

    def _update_success(self) -> None:
        touching, _, _ = self._object_contacts()
        lifted = self.data.xpos[self._object][2] - self._object_z0 >= LIFT_SUCCESS_M
        released = self._weld is None or not self.data.eq_active[self._weld]
        if lifted and released and len(touching) >= 2:
            self.status.lifted_for += CONTROL_PERIOD_S
        else:
            self.status.lifted_for = 0.0
        if self.status.lifted_for >= HOLD_SUCCESS_S - 1e-9 and not self.status.success:
            self.status.success = True
            self.status.events.append(f"success at {self.time:.2f} s")

    @property
    def done(self) -> bool:
        return self.time >= EPISODE_SECONDS - 1e-9

    # -- sensors -----------------------------------------------------------------------------
    def _renderer_for(self, width: int, height: int) -> SceneRenderer:
        """One renderer per image size, created on first use (never before a fork)."""
        if (width, height) not in self._renderers:
            self._renderers[width, height] = SceneRenderer(self.model, width, height)
        return self._renderers[width, height]

    def render(
        self,
        camera: str = "palm_camera",
        width: int = CAMERA.raw_width,
        height: int = CAMERA.raw_height,
    ) -> np.ndarray:
        """RGB render of a camera (the palm camera upright, as the policy sees it)."""
        return self._renderer_for(width, height).render(self.data, camera)

    def object_mask(
        self,
        camera: str = "palm_camera",
        width: int = CAMERA.raw_width,
        height: int = CAMERA.raw_height,
    ) -> np.ndarray:
        """Ground-truth segmentation: which pixels of an upright render show the object."""
        geoms = self._renderer_for(width, height).geom_ids(self.data, camera)
        return (geoms >= 0) & (self.model.geom_bodyid[geoms] == self._object)

    def observe(self) -> Observation:
        encoders = np.array([self.hand_units(), self.fe_units()])
        encoders += self._noise.normal(0, ENCODER_NOISE_UNITS, 2)
        if not self.camera:
            return Observation(self.time, None, encoders)
        size = (CAMERA.raw_width, CAMERA.raw_height) if self.raw_frames else POLICY_RENDER_SIZE
        clean = self.render("palm_camera", *size)
        distance = view_distance(self.model, self.data, self._camera, self._palm)
        frame = self.camera_effects.apply(clean, distance, self.time)
        raw = np.ascontiguousarray(frame[::-1, ::-1, ::-1])  # upside down, BGR: as real
        return Observation(
            self.time, to_policy_frame(raw), encoders, raw if self.raw_frames else None
        )

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
