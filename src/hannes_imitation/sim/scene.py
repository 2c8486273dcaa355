"""The paper's three scenes around the simulated prosthesis, randomized from one seed.

- table:    a wooden-looking table, the object on it.
- shelf:    objects on top of a white shelf, higher up and with a back panel behind them.
- handover: a partner (body, head, hand) holds the object in the air, tilted, in front of a
            cluttered background; the partner's hand holds it by a weld that is released once
            the prosthesis holds it.

`build_scene` returns the compiled model plus a `SceneInfo` with everything the user, the expert
and the success check need to know (where the object is and what it rests on).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..errors import HannesError
from ..tasks import SCENARIOS
from . import appearance
from .appearance import add_material
from .hand import prosthesis_xml
from .objects import ObjectSpec, add_object, mesh_vertices

OBJECT_BODY = "object"
PARTNER_HAND = "partner_hand"
PARTNER_PALM_HALF_THICKNESS = 0.012  # m
HANDOVER_WELD = "handover_grip"
TABLE_HEIGHT = 0.75
SHELF_HEIGHT = 1.02
HANDOVER_HEIGHT = (0.95, 1.10)
SITE_X = 0.55  # the grasp site in front of the user's start
SUPPORT_FRICTION = (0.4, 0.005, 0.0001)  # sliding, torsional, rolling: lacquer and laminate
MAX_GRIP_WIDTH = 0.1  # wider than this across the grip, an object is taken by its handle


@dataclass(frozen=True)
class SceneInfo:
    scenario: str
    object_name: str
    object_pos: np.ndarray  # initial position of the object frame (bottom centre), world
    object_quat: np.ndarray  # initial orientation, (w, x, y, z)
    support_height: float  # height of what the object rests on (or the partner's palm)
    half_extents: tuple[float, float, float]  # of the object, in its own frame
    tilt_roll: float  # the object's tilt about world x and y, rad (handover only)
    tilt_pitch: float
    centroid_xy: np.ndarray  # where its volume is centred seen from above, object frame
    handle: np.ndarray | None = None  # centre of a handle bar to grasp by (object frame)


def _quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.array([roll, pitch, yaw]), "xyz")
    return quat


def _box(body, name, pos, size, rgba, material=None, collide=True):
    geom = body.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(pos), size=list(size), rgba=list(rgba)
    )
    if material:
        geom.material = material
    if not collide:
        geom.contype = geom.conaffinity = 0
    return geom


def _lighting(spec: mujoco.MjSpec, rng: np.random.Generator) -> None:
    """A ceiling spot and a window-like fill, both with highlights, and little ambient light:
    surfaces shade with their angle to the light, as in a room."""
    world = spec.worldbody
    intensity = rng.uniform(0.55, 0.9)
    world.add_light(
        name="key",
        pos=[rng.uniform(0.0, 0.6), rng.uniform(-0.6, 0.6), 2.6],
        dir=[0, 0, -1],
        diffuse=[intensity] * 3,
        specular=[0.35] * 3,
        cutoff=60,
        exponent=2,
        castshadow=False,  # shadows cost 2.5x the frame time on a software renderer
    )
    world.add_light(
        name="fill",
        pos=[-0.6, 0.0, 1.8],
        dir=[1, 0, -0.6],
        diffuse=[0.35] * 3,
        specular=[0.1] * 3,
        castshadow=False,
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
    )
    spec.visual.headlight.ambient = [0.6 * rng.uniform(0.25, 0.4)] * 3
    spec.visual.headlight.diffuse = [0.05] * 3  # the palm camera carries no lamp
    spec.visual.headlight.specular = [0.0] * 3


def _room(spec: mujoco.MjSpec, rng: np.random.Generator) -> None:
    world = spec.worldbody
    wall = [*(rng.uniform(0.75, 0.9) * np.array([1.0, 0.97, 0.9])), 1.0]
    looks = np.random.default_rng(int(wall[0] * 1e9))  # no draws from the scene's generator
    add_material(spec, "vinyl", appearance.vinyl(looks), repeat=[12, 12], specular=0.2)
    add_material(spec, "paint", appearance.paint(looks, wall), repeat=[8, 8], specular=0.05)
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3, 3, 0.1],
        rgba=[1, 1, 1, 1],
        material="vinyl",
    )
    white = (1, 1, 1, 1)
    _box(world, "back_wall", (1.6, 0, 1.5), (0.02, 2.5, 1.5), white, "paint", collide=False)
    _box(world, "side_wall", (0.5, 1.4, 1.5), (1.5, 0.02, 1.5), white, "paint", collide=False)


def _table(spec: mujoco.MjSpec, rng: np.random.Generator) -> float:
    tint = rng.uniform(0.85, 1.15)
    looks = np.random.default_rng(int(tint * 1e9))
    add_material(spec, "wood", appearance.wood(looks, tint), repeat=[3, 1], specular=0.25)
    table = spec.worldbody.add_body(name="table", pos=[SITE_X + 0.05, 0, TABLE_HEIGHT / 2])
    _box(table, "table_top", (0, 0, 0), (0.4, 0.7, TABLE_HEIGHT / 2), (1, 1, 1, 1), "wood")
    return TABLE_HEIGHT


def _shelf(spec: mujoco.MjSpec, rng: np.random.Generator) -> float:
    white = (1, 1, 1, 1)
    add_material(spec, "laminate", appearance.laminate(np.random.default_rng(3)), specular=0.4)
    shelf = spec.worldbody.add_body(name="shelf", pos=[SITE_X + 0.12, 0, 0])
    for name, pos, size in (
        ("shelf_top", (0, 0, SHELF_HEIGHT - 0.015), (0.2, 0.45, 0.015)),
        ("shelf_back", (0.2, 0, SHELF_HEIGHT + 0.25), (0.015, 0.45, 0.25)),
        ("shelf_side_l", (0, 0.45, SHELF_HEIGHT / 2), (0.2, 0.015, SHELF_HEIGHT / 2)),
        ("shelf_side_r", (0, -0.45, SHELF_HEIGHT / 2), (0.2, 0.015, SHELF_HEIGHT / 2)),
        ("shelf_board0", (0, 0, 0.35), (0.2, 0.45, 0.012)),
        ("shelf_board1", (0, 0, 0.7), (0.2, 0.45, 0.012)),
    ):
        _box(shelf, name, pos, size, white, "laminate")
    return SHELF_HEIGHT


def _partner(
    spec: mujoco.MjSpec, rng: np.random.Generator, hand_pos: np.ndarray, tilt: np.ndarray
) -> None:
    """A standing partner facing the user, and clutter behind; only the hand touches anything.
    The hand holds the object on its palm tilted as the object is (`tilt`, a quaternion), the
    palm's top in the object's base plane: a level palm under a tilted object would sink into
    its base, and show through the bottom of an open container."""
    world = spec.worldbody
    shirt = [*rng.uniform(0.1, 0.8, 3), 1]
    skin = [*(np.array([0.87, 0.68, 0.55]) * rng.uniform(0.7, 1.05)), 1]
    looks = np.random.default_rng(int(shirt[0] * 1e9))
    add_material(spec, "skin", appearance.skin(looks, skin), repeat=[2, 2], specular=0.15)
    add_material(spec, "shirt", appearance.fabric(looks, shirt), repeat=[4, 4], specular=0.02)
    add_material(spec, "denim", appearance.fabric(looks, (0.2, 0.22, 0.35)), repeat=[4, 4])
    white = (1, 1, 1, 1)
    body = world.add_body(name="partner", pos=[hand_pos[0] + 0.45, hand_pos[1] + 0.15, 0])
    for name, kind, pos, size, material in (
        ("torso", mujoco.mjtGeom.mjGEOM_CAPSULE, (0, 0, 1.2), (0.17, 0.28, 0), "shirt"),
        ("head", mujoco.mjtGeom.mjGEOM_SPHERE, (0, 0, 1.68), (0.11, 0, 0), "skin"),
        ("legs", mujoco.mjtGeom.mjGEOM_CAPSULE, (0, 0, 0.45), (0.13, 0.4, 0), "denim"),
    ):
        geom = body.add_geom(
            name=f"partner_{name}",
            type=kind,
            pos=list(pos),
            size=list(size),
            rgba=list(white),
            material=material,
        )
        geom.contype = geom.conaffinity = 0
    hand = world.add_body(name=PARTNER_HAND, pos=list(hand_pos), quat=list(tilt), mocap=True)
    half = PARTNER_PALM_HALF_THICKNESS
    _box(hand, "partner_palm", (0.02, 0.0, -half), (0.05, 0.045, half), white, "skin", False)
    arm = hand.add_geom(
        name="partner_forearm",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0.07, 0, -half, 0.38, 0.1, 0.05 - half],
        size=[0.035, 0, 0],
        rgba=white,
        material="shirt",  # a sleeve
    )
    arm.contype = arm.conaffinity = 0
    clutter = world.add_body(name="clutter", pos=[1.35, 0, 0])
    add_material(spec, "clutter", appearance.clutter(looks), specular=0.3)
    add_material(spec, "clutter_wood", appearance.wood(looks, 0.8), repeat=[2, 1], specular=0.2)
    _box(clutter, "clutter_table", (0, 0, 0.4), (0.2, 0.8, 0.4), white, "clutter_wood")
    for i in range(6):
        size = rng.uniform(0.03, 0.12, 3)
        pos = (rng.uniform(-0.1, 0.1), rng.uniform(-0.7, 0.7), 0.8 + size[2])
        colour = (*rng.uniform(0.1, 0.95, 3), 1)
        _box(clutter, f"clutter{i}", pos, size, colour, "clutter", collide=False)


def build_scene(
    scenario: str, obj: ObjectSpec, rng: np.random.Generator, *, use_mesh: bool = False
) -> tuple[mujoco.MjModel, SceneInfo]:
    """Compile the prosthesis, the scene of `scenario` and `obj` placed at a random pose."""
    if scenario not in SCENARIOS:
        raise HannesError(f"unknown scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    spec = mujoco.MjSpec.from_string(prosthesis_xml())
    spec.visual.map.znear = 0.0003  # relative to the extent: 0.6 mm, below the required 1 mm
    spec.visual.map.zfar = 5.0
    spec.stat.extent = 2.0
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    _lighting(spec, rng)
    _room(spec, rng)
    yaw = _grasp_yaw(obj, rng)
    roll = pitch = 0.0
    x, y = SITE_X + rng.uniform(-0.04, 0.04), rng.uniform(-0.06, 0.06)
    if scenario == "table":
        support = _table(spec, rng)
    elif scenario == "shelf":
        support = _shelf(spec, rng)
        x = SITE_X + rng.uniform(-0.02, 0.03)
    else:
        support = rng.uniform(*HANDOVER_HEIGHT)
        roll, pitch = rng.uniform(-0.25, 0.25), rng.uniform(-0.2, 0.2)
        _partner(spec, rng, np.array([x, y, support]), _quat_from_euler(roll, pitch, 0.0))
    quat = _quat_from_euler(roll, pitch, yaw)
    pos = np.array([x, y, support + 0.0005])
    add_object(
        spec.worldbody,
        obj,
        name=OBJECT_BODY,
        pos=pos,
        quat=quat,
        use_mesh=use_mesh,
        spec=spec,
        visual=True,
    )
    if scenario == "handover":
        weld = spec.add_equality(
            name=HANDOVER_WELD, type=mujoco.mjtEq.mjEQ_WELD, name1=PARTNER_HAND, name2=OBJECT_BODY
        )
        weld.objtype = mujoco.mjtObj.mjOBJ_BODY
        # anchor 0, relative pose all zeros = "keep the pose the two bodies start in"
        weld.data = [0.0] * 10 + [1.0, 0.0]
        weld.solref = [0.02, 1.0]  # a hand, not a vice: the object yields when squeezed
    _external_camera(spec, np.array([x, y, support + 0.08]))
    _slippery_supports(spec)
    model = spec.compile()
    info = SceneInfo(
        scenario,
        obj.name,
        pos,
        quat,
        support,
        obj.half_extents(use_mesh),
        roll,
        pitch,
        footprint(obj)[0],
        handle_bar(obj),
    )
    return model, info


def _slippery_supports(spec: mujoco.MjSpec) -> None:
    """Table and shelf surfaces are lacquered wood and laminate, far more slippery than the
    hand's rubber or the objects: their friction decides every contact they take part in
    (MuJoCo otherwise takes the larger of the two). With rubber-on-table friction a fingertip
    that landed beside a flat object stuck there, where a real one slides in under it."""
    for body in ("table", "shelf"):
        if (support := spec.body(body)) is None:
            continue
        for geom in support.geoms:
            geom.priority = 1
            geom.friction = list(SUPPORT_FRICTION)


def _external_camera(spec: mujoco.MjSpec, target: np.ndarray) -> None:
    """An observer's view of the grasp site from the front left, with room for the lift."""
    eye = target + np.array([-0.35, -0.55, 0.3])
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    spec.worldbody.add_camera(name="external", pos=list(eye), xyaxes=[*right, *up])


def footprint(obj: ObjectSpec) -> tuple[np.ndarray, float, float]:
    """Where the object's volume sits seen from above: its centroid (object frame, xy), the
    angle of its long axis and how round it is (minor / major spread, 1 = round).

    From a volume-weighted grid of points in each primitive's bounds, so an L-shaped drill is
    long along its body, not square like its bounding box; for an object that is a mesh alone,
    from a grid inside the outline of its top view."""
    if obj.primitives:
        points, weights = [], []
        for prim in obj.primitives:
            lo, hi = prim.bounds()
            axes = (np.linspace(a, b, 4) for a, b in zip(lo[:2], hi[:2], strict=True))
            points.append(np.stack(np.meshgrid(*axes), -1).reshape(-1, 2))
            weights.append(np.full(16, prim.volume() / 16))
        points, weights = np.concatenate(points), np.concatenate(weights)
    else:
        points = _top_view_points(obj)
        weights = np.ones(len(points))
    centroid = weights @ points / weights.sum()
    spread = (points - centroid).T @ ((points - centroid) * weights[:, None]) / weights.sum()
    values, vectors = np.linalg.eigh(spread)
    major = vectors[:, 1]
    return centroid, float(np.arctan2(major[1], major[0])), float(np.sqrt(values[0] / values[1]))


def _top_view_points(obj: ObjectSpec, cells: int = 32) -> np.ndarray:
    """Points (object frame, xy) of a grid over a mesh's bounds that fall inside the convex
    outline of its top view: the mesh collides as its convex hull."""
    import cv2

    xy = mesh_vertices(obj)[:, :2]
    lo = xy.min(axis=0)
    span = np.maximum(xy.max(axis=0) - lo, 1e-6)  # a mesh flat in x or y has a line for outline
    pixels = np.round((xy - lo) / span * (cells - 1)).astype(np.int32)
    inside = np.zeros((cells, cells), np.uint8)
    cv2.fillConvexPoly(inside, cv2.convexHull(pixels), 1)
    rows, cols = np.nonzero(inside)
    return lo + np.stack([cols, rows], axis=-1) / (cells - 1) * span


def handle_bar(obj: ObjectSpec) -> np.ndarray | None:
    """The centre of a handle to grasp the object by, when it is too wide for the hand: a thin
    upright bar at the edge of its footprint (the pitcher's)."""
    hx, hy, _ = obj.half_extents()
    if 2 * min(hx, hy) <= MAX_GRIP_WIDTH:
        return None
    for prim in obj.primitives:
        lo, hi = prim.bounds()
        thin = max(hi[:2] - lo[:2]) < 0.02 and hi[2] - lo[2] > 0.06
        if prim.type == "box" and thin:
            return (lo + hi) / 2
    return None


def _grasp_yaw(obj: ObjectSpec, rng: np.random.Generator) -> float:
    """A yaw that turns a long object across the hand's grip axis (x), or a handle towards the
    user's approach (-y); any yaw if round."""
    centroid, long_axis, roundness = footprint(obj)
    handle = handle_bar(obj)
    if handle is not None:
        away = handle[:2] - centroid
        return -np.pi / 2 - np.arctan2(away[1], away[0]) + rng.uniform(-0.15, 0.15)
    if roundness > 0.85:
        return rng.uniform(-np.pi, np.pi)
    return np.pi / 2 - long_axis + rng.uniform(-0.3, 0.3)
