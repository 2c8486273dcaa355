"""Grasp planning from privileged scene knowledge: top or side grasp, where the palm must be, and
the wrist angles that put it there. The simulated user aims the forearm with it; the scripted
expert turns the wrist with it; a learned policy has to infer the wrist part from the camera.

Kinematics follow `hand.py`: forearm R = Rz(yaw) Ry(pitch); P/S rotates about -x (+ =
pronation); F/E about -z (- = flexion); the palm centre sits PALM_OFFSET along the hand's x and
the palm faces the hand's +y.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from ..device import WRIST_FE_DEG_AT_0, WRIST_FE_DEG_AT_100, WRIST_PS_RANGE_DEG
from .hand import PALM_HALF, PALM_OFFSET
from .scene import SceneInfo

TALL_OBJECT = 0.11  # objects at least this tall (m) are taken from the side
PALM_CLEARANCE = 0.004  # palm surface to object at closing time
SIDE_GRASP_HEIGHT = 0.065  # highest point of a side grasp above the object's base
HANDLE_HALF_DEPTH = 0.006  # a handle bar's half thickness towards the palm


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def hand_rotation(yaw: float, pitch: float, ps: float, fe: float) -> np.ndarray:
    """World orientation of the palm for forearm yaw/pitch and wrist angles (radians)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(-ps) @ rot_z(-fe)


@dataclass(frozen=True)
class GraspPlan:
    kind: str  # "top", "side" or "handle"
    palm_target: np.ndarray  # palm centre at closing time, world
    approach: np.ndarray  # unit direction of the final approach (= desired palm normal)
    ps_rad: float  # wrist angles that make the palm face the object
    fe_rad: float
    forearm_yaw: float
    forearm_pitch: float

    @property
    def wrist_target(self) -> np.ndarray:
        """Where the user must bring the wrist for the palm to reach its target."""
        rotation = hand_rotation(self.forearm_yaw, self.forearm_pitch, self.ps_rad, self.fe_rad)
        return self.palm_target - rotation @ np.array([PALM_OFFSET, 0, 0])


def _best_wrist_angles(normal: np.ndarray, yaw: float, pitch: float, ps_hint: float):
    """Wrist angles within range whose palm normal is closest to `normal`, preferring small F/E
    and P/S near `ps_hint` among near-equals (a 1-degree grid, vectorized)."""
    ps, fe = np.meshgrid(
        np.radians(np.arange(WRIST_PS_RANGE_DEG[0], WRIST_PS_RANGE_DEG[1] + 0.5, 1.0)),
        np.radians(np.arange(WRIST_FE_DEG_AT_0, WRIST_FE_DEG_AT_100 + 0.5, 1.0)),
        indexing="ij",
    )
    # hand_rotation(...) @ (0, 1, 0), written out for the whole grid
    local = np.stack([np.sin(fe), np.cos(ps) * np.cos(fe), -np.sin(ps) * np.cos(fe)], axis=-1)
    normals = local @ (rot_z(yaw) @ rot_y(pitch)).T
    cost = -(normals @ normal) + 0.02 * np.abs(fe) + 0.05 * np.abs(ps - ps_hint)
    i = np.unravel_index(np.argmin(cost), cost.shape)
    return float(ps[i]), float(fe[i])


def _preset_approach(kind: str, scene: SceneInfo, up: np.ndarray) -> tuple[np.ndarray, float]:
    """A preset's palm normal and P/S hint: palm down onto the object for a top grasp (full
    pronation), facing +y with the object's tilt for a side or handle grasp (P/S near 0)."""
    if kind == "top":
        return -up, np.pi / 2
    return rot_x(scene.tilt_roll) @ rot_y(scene.tilt_pitch) @ np.array([0, 1.0, 0]), 0.0


def taken_from_side(half_extents) -> bool:
    """Whether an object of these half-extents (m) is tall enough for a side grasp."""
    return bool(2 * half_extents[2] >= TALL_OBJECT)


def plan_grasp(scene: SceneInfo, yaw: float, pitch: float) -> GraspPlan:
    """The grasp for the object of `scene` with the user's forearm at `yaw`, `pitch`."""
    half = np.array(scene.half_extents)
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, scene.object_quat)
    rotation = rotation.reshape(3, 3)
    up = rotation[:, 2]
    # the grasp aims at where the object's volume is, not at its bounding box's centre
    centre = scene.object_pos + rotation @ np.array([*scene.centroid_xy, 0.0])
    kind = "handle" if scene.handle is not None else "side" if taken_from_side(half) else "top"
    normal, ps_hint = _preset_approach(kind, scene, up)
    if kind == "handle":  # palm against the bar, fingers round it
        bar = scene.object_pos + rotation @ scene.handle
        surface = bar - normal * HANDLE_HALF_DEPTH
    elif kind == "side":
        width = np.abs(rotation[1]) @ half  # the object's half width along the approach (y)
        surface = centre + up * min(half[2], SIDE_GRASP_HEIGHT) - normal * width
    else:
        surface = centre + up * 2 * half[2]
    palm_target = surface - normal * (PALM_CLEARANCE + PALM_HALF[1])
    ps, fe = _best_wrist_angles(normal, yaw, pitch, ps_hint)
    return GraspPlan(kind, palm_target, normal, ps, fe, yaw, pitch)


def opposite_preset(plan: GraspPlan, scene: SceneInfo) -> GraspPlan:
    """The plan with the other wrist preset: a top grasp where a side (or handle) grasp is
    planned and vice versa. The palm target stays: the user aims the forearm as before, only
    the wrist faces the wrong way (the `wrong-wrist` baseline)."""
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, scene.object_quat)
    kind = "side" if plan.kind == "top" else "top"
    normal, ps_hint = _preset_approach(kind, scene, rotation.reshape(3, 3)[:, 2])
    ps, fe = _best_wrist_angles(normal, plan.forearm_yaw, plan.forearm_pitch, ps_hint)
    return replace(plan, kind=kind, approach=normal, ps_rad=ps, fe_rad=fe)
