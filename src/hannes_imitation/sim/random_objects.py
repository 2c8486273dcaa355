"""Random graspable objects in the objects-file format, for training on more shapes than the
paper's 15.

Why: the learned policy closes on the views of the objects it was trained on and not on new
shapes (docs/ablations.md, findings 10-13); the standard remedy with few real objects is shape
randomization in simulation. Each object is one primitive (box, cylinder, sphere or capsule,
cylinders and capsules sometimes lying), sized within the range of the YCB objects the hand
grasps, of a random colour and a density of common household goods, optionally wrapped in a
random print (label, moulded plastic or fruit skin with a title) instead of one plain colour, as
the YCB objects are. `hannes sim collect --objects-file` collects expert demonstrations on them
like on any user object.

Left to themselves the primitives stand tall (taken from the side, `grasp.TALL_OBJECT`) about a
third of the time, and the learned policy's wrist then leans to the top grasp on new tall
objects (docs/ablations.md, finding 25); `tall_share` sets that share instead.

Open containers (`random_containers`: a bottom disc and a ring of thin walls, as the catalogue's
stacking cups are built) come in many sizes, so that how large a rim round a bottom looks
through the palm camera stops telling when to close: the policy learned that moment on the two
cups' fixed sizes and waits over the larger-looking mug (docs/ablations.md, finding 28).

Bottles (`random_bottles`: a round or flat body, a rounded shoulder, a neck and a cap, of its own
colour where unprinted) stand taller than `grasp.TALL_OBJECT`, as the mustard and shampoo
bottles do, unless they lie: the primitives' tall shapes are boxes and cylinders, and the policy
turns the wrist to the top grasp over a new tall bottle (docs/ablations.md, findings 25 and 35).
"""

from __future__ import annotations

import colorsys
import json
import math
import zlib
from pathlib import Path

import numpy as np

from ..folders import write_text_atomically
from .grasp import taken_from_side
from .objects import Primitive

# half-sizes (m) per primitive, drawn uniformly: the span of the YCB objects the hand grasps
HALF_SIZES = {
    "box": ((0.015, 0.05), (0.012, 0.04), (0.015, 0.09)),
    "cylinder": ((0.02, 0.045), (0.02, 0.1)),
    "sphere": ((0.025, 0.05),),
    "capsule": ((0.015, 0.03), (0.03, 0.08)),
}
LYING_SHARE = 0.3  # cylinders and capsules lying on their side
LYING_QUAT = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)  # 90 degrees about x
DENSITY = (250.0, 700.0)  # kg/m^3
MASS = (0.05, 0.9)  # kg, within what the hand lifts
# printed shapes: mostly packaging labels, as most of the YCB objects wear
PRINT_SHARES = {"label": 0.6, "plastic": 0.25, "fruit": 0.15}
# open containers, all lower than `grasp.TALL_OBJECT` (taken from the top, as the cups and mug)
CONTAINER_RADIUS = (0.022, 0.05)  # bottom radius (m)
CONTAINER_HEIGHT = (0.03, 0.1)
CONTAINER_FLARE = (0.0, 12.0)  # the walls' lean outwards (degrees)
CONTAINER_MASS = (0.02, 0.25)  # kg: a plastic cup to a full-walled mug
CONTAINER_WALLS = 16
WALL_HALF_THICKNESS = 0.001
BOTTOM_HALF_THICKNESS = 0.0015
# bottles: body half-height, round body radius, flat body half depth and half width, shoulder
# half-height, neck radius and half-height, cap half-height (m); all stand taller than 0.11 m
BOTTLE_BODY_HALF_HEIGHT = (0.045, 0.085)
BOTTLE_ROUND_RADIUS = (0.022, 0.04)
BOTTLE_FLAT_HALF = ((0.016, 0.028), (0.028, 0.045))
BOTTLE_SHOULDER_HALF = (0.008, 0.03)
BOTTLE_NECK_RADIUS = (0.008, 0.014)
BOTTLE_NECK_HALF = (0.006, 0.02)
BOTTLE_CAP_HALF = (0.005, 0.012)
TITLES = ("FRESH", "CLEAN", "SOUP", "RICE", "TEA", "MILK", "OATS", "SALT", "SOAP", "JAM")


def random_print(name: str, style: str | None = None) -> dict:
    """A print in the style of packaged goods (`objects.PRINT_STYLES`), drawn from its own
    stream (seeded by the name) so that the shapes stay those of the plain set; `style` fixes
    the style instead of drawing it."""
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    accent = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.3, 1.0), rng.uniform(0.4, 1.0))
    title = str(rng.choice(TITLES)) if rng.random() < 0.7 else ""
    title_rgb = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 1.0), rng.uniform(0.1, 1.0))
    drawn = str(rng.choice(list(PRINT_SHARES), p=list(PRINT_SHARES.values())))
    return {
        "style": style or drawn,
        "accent": [round(c, 3) for c in accent],
        "title": title,
        "title_rgb": [round(c, 3) for c in title_rgb],
    }


def _random_rgba(rng: np.random.Generator) -> list[float]:
    """A random body colour, from grey to saturated and never near black or white."""
    hue, saturation, value = rng.random(), rng.uniform(0.0, 0.9), rng.uniform(0.25, 0.95)
    return [round(c, 3) for c in colorsys.hsv_to_rgb(hue, saturation, value)] + [1.0]


def _household_mass(rng: np.random.Generator, volume: float) -> float:
    """The mass (kg) of `volume` (m^3) at a household density, within what the hand lifts."""
    return round(float(np.clip(rng.uniform(*DENSITY) * volume, *MASS)), 3)


def random_object(rng: np.random.Generator, name: str) -> dict:
    kind = str(rng.choice(list(HALF_SIZES)))
    size = [round(float(rng.uniform(lo, hi)), 4) for lo, hi in HALF_SIZES[kind]]
    primitive = {"type": kind, "size": size}
    if kind in ("cylinder", "capsule") and rng.random() < LYING_SHARE:
        primitive["quat"] = list(LYING_QUAT)
    rgba = _random_rgba(rng)
    return {
        "name": name,
        "description": f"random {kind}",
        "mass": _household_mass(rng, Primitive(kind, tuple(size)).volume()),
        "rgba": rgba,
        "primitives": [primitive],
    }


def _quat_multiply(a, b) -> list[float]:
    (w1, x1, y1, z1), (w2, x2, y2, z2) = a, b
    return [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]


def random_container(rng: np.random.Generator, name: str) -> dict:
    """An open cup: a bottom disc and `CONTAINER_WALLS` thin boxes round it, each turned to
    face out and leaning out by the flare, overlapping their neighbours so the wall is closed."""
    radius, height = rng.uniform(*CONTAINER_RADIUS), rng.uniform(*CONTAINER_HEIGHT)
    flare = math.radians(rng.uniform(*CONTAINER_FLARE))
    top_radius = radius + WALL_HALF_THICKNESS + height * math.tan(flare)
    mid_radius = radius + WALL_HALF_THICKNESS + height / 2 * math.tan(flare)
    wall_half = [
        WALL_HALF_THICKNESS,
        round(1.1 * math.pi * top_radius / CONTAINER_WALLS, 6),
        round(height / 2 / math.cos(flare), 6),
    ]
    lean = [math.cos(flare / 2), 0.0, math.sin(flare / 2), 0.0]  # about the wall's tangent
    bottom = {
        "type": "cylinder",
        "size": [round(radius, 4), BOTTOM_HALF_THICKNESS],
        "pos": [0.0, 0.0, BOTTOM_HALF_THICKNESS],
    }
    walls = []
    for k in range(CONTAINER_WALLS):
        angle = 2 * math.pi * k / CONTAINER_WALLS
        turn = [math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)]
        walls.append(
            {
                "type": "box",
                "size": wall_half,
                "pos": [
                    round(mid_radius * math.cos(angle), 6),
                    round(mid_radius * math.sin(angle), 6),
                    round(height / 2, 6),
                ],
                "quat": [round(q, 9) for q in _quat_multiply(turn, lean)],
            }
        )
    rgba = _random_rgba(rng)
    return {
        "name": name,
        "description": "random open container",
        "mass": round(float(rng.uniform(*CONTAINER_MASS)), 3),
        "rgba": rgba,
        "primitives": [bottom, *walls],
    }


def _lying(primitive: dict) -> dict:
    """`primitive` turned with its object onto its side (`LYING_QUAT`, about x)."""
    x, y, z = primitive.get("pos", (0.0, 0.0, 0.0))
    quat = _quat_multiply(LYING_QUAT, primitive.get("quat", (1.0, 0.0, 0.0, 0.0)))
    return {**primitive, "pos": [x, -z, y], "quat": [round(q, 9) for q in quat]}


def random_bottle(rng: np.random.Generator, name: str) -> dict:
    """A bottle standing on its base (or, `LYING_SHARE` of the time, lying): a cylinder or a
    flat box, an ellipsoid shoulder as wide as the body, a neck and a wider cap (of another
    colour where the bottle is not printed), each overlapping the one below so the outline is
    closed."""
    half = rng.uniform(*BOTTLE_BODY_HALF_HEIGHT)
    if rng.random() < 0.5:
        radius = rng.uniform(*BOTTLE_ROUND_RADIUS)
        across = (radius, radius)
        body = {"type": "cylinder", "size": [radius, half]}
    else:
        across = tuple(rng.uniform(lo, hi) for lo, hi in BOTTLE_FLAT_HALF)
        body = {"type": "box", "size": [*across, half]}
    shoulder_half = rng.uniform(*BOTTLE_SHOULDER_HALF)
    neck_radius = min(rng.uniform(*BOTTLE_NECK_RADIUS), 0.6 * min(across))
    neck_half, cap_half = rng.uniform(*BOTTLE_NECK_HALF), rng.uniform(*BOTTLE_CAP_HALF)
    neck_z = 2 * half + 0.7 * shoulder_half + neck_half
    cap_z = neck_z + neck_half + 0.7 * cap_half
    cap_rgb = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 1.0), rng.uniform(0.1, 1.0))
    parts = [
        {**body, "pos": [0.0, 0.0, half]},
        {"type": "ellipsoid", "size": [*across, shoulder_half], "pos": [0.0, 0.0, 2 * half]},
        {"type": "cylinder", "size": [neck_radius, neck_half], "pos": [0.0, 0.0, neck_z]},
        {
            "type": "cylinder",
            "size": [neck_radius + rng.uniform(0.001, 0.005), cap_half],
            "pos": [0.0, 0.0, cap_z],
            "rgba": [round(c, 3) for c in cap_rgb] + [1.0],
        },
    ]
    if rng.random() < LYING_SHARE:
        parts = [_lying(p) for p in parts]
    parts = [
        {
            **p,
            "size": [round(float(v), 4) for v in p["size"]],
            "pos": [round(float(v), 6) for v in p["pos"]],
        }
        for p in parts
    ]
    rgba = _random_rgba(rng)
    volume = sum(Primitive(p["type"], tuple(p["size"])).volume() for p in parts)
    return {
        "name": name,
        "description": "random bottle",
        "mass": _household_mass(rng, volume),
        "rgba": rgba,
        "primitives": parts,
    }


def random_bottles(count: int, seed: int, printed: bool = False) -> list[dict]:
    """`count` bottles, from a stream of their own (as `random_containers`); `printed` gives
    each a packaging print, as the shapes'."""
    rng = np.random.default_rng([seed, 2])
    bottles = [random_bottle(rng, f"bottle_{seed}_{i:03d}") for i in range(count)]
    for obj in bottles if printed else ():
        obj["print"] = random_print(obj["name"])
    return bottles


def random_containers(count: int, seed: int, printed: bool = False) -> list[dict]:
    """`count` open containers, from a stream of their own so that adding them leaves the
    primitives drawn with the same seed as they were; `printed` gives each the moulded plastic
    print of the catalogue's cups, bowl and mug."""
    rng = np.random.default_rng([seed, 1])
    containers = [random_container(rng, f"container_{seed}_{i:03d}") for i in range(count)]
    for obj in containers if printed else ():
        obj["print"] = random_print(obj["name"], style="plastic")
    return containers


def stands_tall(obj: dict) -> bool:
    """Whether the grasp planner takes this object (in the objects-file format) from the side."""
    corners = [
        Primitive(
            p["type"],
            tuple(p["size"]),
            tuple(p.get("pos", (0.0, 0.0, 0.0))),
            tuple(p.get("quat", (1.0, 0.0, 0.0, 0.0))),
        ).bounds()
        for p in obj["primitives"]
    ]
    low, high = np.min([c[0] for c in corners], axis=0), np.max([c[1] for c in corners], axis=0)
    return taken_from_side((high - low) / 2)


def random_objects(
    count: int, seed: int, printed: bool = False, tall_share: float | None = None
) -> list[dict]:
    """`count` random objects; `printed` wraps each in a print instead of a plain colour.
    `tall_share`: each object stands tall with this probability (drawn again until it does or
    does not); None keeps the primitives' own mix, and the objects of earlier runs."""
    rng = np.random.default_rng(seed)
    objects = []
    for i in range(count):
        name = f"random_{seed}_{i:03d}"
        obj = random_object(rng, name)
        if tall_share is not None:
            tall = bool(rng.random() < tall_share)
            while stands_tall(obj) != tall:
                obj = random_object(rng, name)
        objects.append(obj)
    for obj in objects if printed else ():
        obj["print"] = random_print(obj["name"])
    return objects


def leave_plain(objects: list[dict], share: float, seed: int) -> None:
    """Take the print off `share` of the printed objects (rounded; chosen from a stream of
    their own), so that they show their plain colour as most household plastics do, while every
    other draw stays as it was."""
    printed = [i for i, obj in enumerate(objects) if "print" in obj]
    chosen = np.random.default_rng([seed, 3]).permutation(len(printed))[
        : round(share * len(printed))
    ]
    for i in chosen:
        del objects[printed[i]]["print"]


def write_random_objects(
    count: int,
    seed: int,
    out: str | Path,
    *,
    printed: bool = False,
    plain_share: float = 0.0,
    tall_share: float | None = None,
    containers: int = 0,
    bottles: int = 0,
) -> Path:
    """Write `count` random objects, then `containers` open containers and `bottles` bottles to
    `out` (atomically) and return its path; `printed` wraps them all in prints, and then
    `plain_share` of them are left plain (`leave_plain`)."""
    out = Path(out)
    objects = random_objects(count, seed, printed, tall_share)
    objects += random_containers(containers, seed, printed)
    objects += random_bottles(bottles, seed, printed)
    leave_plain(objects, plain_share, seed)
    write_text_atomically(out, json.dumps(objects, indent=2) + "\n")
    return out
