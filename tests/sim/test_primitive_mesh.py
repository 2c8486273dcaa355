"""Meshes of the primitives that a user object's print is wrapped round: closed surfaces of the
primitive's size, every face pointing outward, in the primitive's pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hannes_imitation.sim.objects import Primitive
from hannes_imitation.sim.primitive_mesh import mapping_for, primitive_mesh, primitives_mesh

SIDE = math.sqrt(0.5)


def _area_and_outward(vert, faces, centre=(0, 0, 0)):
    tri = vert[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = np.einsum("ij,ij->i", normal, tri.mean(1) - np.asarray(centre)) > 0
    return np.linalg.norm(normal, axis=1).sum() / 2, outward.mean()


@pytest.mark.parametrize(
    ("kind", "size", "area"),
    [
        ("box", (0.02, 0.03, 0.04), 8 * (0.02 * 0.03 + 0.02 * 0.04 + 0.03 * 0.04)),
        ("sphere", (0.03,), 4 * math.pi * 0.03**2),
        ("cylinder", (0.03, 0.06), 2 * math.pi * 0.03 * 0.12 + 2 * math.pi * 0.03**2),
        ("capsule", (0.02, 0.05), 4 * math.pi * 0.02**2 + 2 * math.pi * 0.02 * 0.1),
    ],
)
def test_each_primitive_is_a_closed_outward_surface_of_its_size(kind, size, area):
    vert, faces = primitive_mesh(kind, size)
    mesh_area, outward = _area_and_outward(vert, faces)
    assert outward == 1.0
    assert mesh_area == pytest.approx(area, rel=0.02)  # polygons inside the round surfaces
    radius, length = size[0], size[-1]  # half-sizes
    extent = {"box": size, "sphere": (radius,) * 3, "cylinder": (radius, radius, length)}
    extent = extent.get(kind, (radius, radius, radius + length))  # a capsule's ends
    np.testing.assert_allclose(vert.max(0), extent, rtol=1e-9)
    np.testing.assert_allclose(vert.min(0), -np.array(extent), rtol=1e-9)


def test_meshes_follow_the_primitives_pose_and_the_print_mapping_their_axis():
    lying = Primitive("cylinder", (0.02, 0.05), (0.0, 0.0, 0.02), (SIDE, SIDE, 0.0, 0.0))
    vert, faces = primitives_mesh([lying])
    np.testing.assert_allclose(vert.max(0), (0.02, 0.05, 0.04), atol=1e-9)  # axis along y
    assert _area_and_outward(vert, faces, centre=(0, 0, 0.02))[1] == 1.0
    assert mapping_for([lying]) == "ycyl"
    assert mapping_for([Primitive("capsule", (0.02, 0.05))]) == "zcyl"
    assert mapping_for([Primitive("sphere", (0.03,))]) == "sphere"
    assert mapping_for([Primitive("sphere", (0.03,)), Primitive("box", (0.1, 0.1, 0.1))]) == "box"
