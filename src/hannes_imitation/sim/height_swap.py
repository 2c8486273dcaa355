"""Training objects stretched or squashed across the side-grasp height, so that only the height
tells the grasp.

Among the paper's 15 training objects the three taken from the side are also the three tallest
by far (17.5-25 cm against at most 7.3 cm), and each has its own colours: a policy can tell the
grasp from what the object is instead of how tall it is, and calls a new tall object (the
mustard bottle) a top grasp (docs/ablations.md, findings 42-44). A height swap gives a share of
the demos an object of the other kind: a top-grasp box stretched to 12-20 cm, a side-grasp
object squashed to 5-10 cm, its looks (scan, print, colours) stretched with it. Only
flat-bottomed objects made of upright boxes and cylinders are swapped: their stretch is exact
and they stand as firmly as before (a stretched sphere would stand on its tip).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .grasp import taken_from_side
from .objects import ObjectSpec, Primitive

SIDE_HEIGHTS_M = (0.12, 0.20)  # a top-grasp object stretched to this height is taken from the side
TOP_HEIGHTS_M = (0.05, 0.10)  # a side-grasp object squashed to this height is taken from the top
UPRIGHT = (1.0, 0.0, 0.0, 0.0)


def swappable(obj: ObjectSpec) -> bool:
    """Whether `obj` is made only of unrotated boxes and upright cylinders."""
    return bool(obj.primitives) and all(
        p.type in ("box", "cylinder") and tuple(p.quat) == UPRIGHT for p in obj.primitives
    )


def stretched(obj: ObjectSpec, height_m: float) -> ObjectSpec:
    """`obj` stretched along its up axis to `height_m` tall, its mass in proportion to its
    volume. The collision model is its primitives (a mesh-only collision model is refused)."""
    if not swappable(obj):
        raise ValueError(f"{obj.name} is not made of upright boxes and cylinders")
    factor = height_m / (2 * obj.half_extents()[2])

    def stretch(p: Primitive) -> Primitive:
        size = list(p.size)
        size[-1] *= factor  # a box's half height, a cylinder's half length
        return replace(p, size=tuple(size), pos=(p.pos[0], p.pos[1], p.pos[2] * factor))

    return replace(
        obj,
        mass=obj.mass * factor,
        primitives=tuple(stretch(p) for p in obj.primitives),
        scan_stretch=obj.scan_stretch * factor,
    )


def draw_swap_height(obj: ObjectSpec, rng: np.random.Generator, share: float) -> float | None:
    """With probability `share`, the height (m) a swappable object is given in one demo, on the
    other side of the side-grasp height; otherwise None (the object as it is)."""
    if rng.random() >= share or not swappable(obj):
        return None
    low, high = TOP_HEIGHTS_M if taken_from_side(obj.half_extents()) else SIDE_HEIGHTS_M
    return float(rng.uniform(low, high))
