"""Triangle meshes of MuJoCo primitives, so that a printed texture can be wrapped round a user
object made of primitives the way it is round a YCB scan (`object_looks.add_printed_mesh`).

MuJoCo draws a primitive geom with one colour or a tiled texture, which near contact fills the
palm frame with a flat colour; a mesh with texture coordinates carries a label, a band, text.
Each surface is built as a solid of revolution (sphere, ellipsoid, cylinder, capsule) or six
faces (box)
with outward-facing triangles, in the primitive's pose in the object frame.
"""

from __future__ import annotations

import itertools

import mujoco
import numpy as np

SEGMENTS = 32  # around the axis of a round primitive
ARC_STEPS = 8  # per quarter circle of a sphere or a capsule's end


def rotation(quat) -> np.ndarray:
    """The 3x3 rotation of a (w, x, y, z) quaternion, normalised first."""
    matrix = np.zeros(9)
    mujoco.mju_quat2Mat(matrix, np.asarray(quat, float) / np.linalg.norm(quat))
    return matrix.reshape(3, 3)


def revolve(profile: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """The surface swept by a (radius, z) profile about z, from its first point to its last;
    a point of radius 0 is one vertex (a pole). Faces point away from the axis where the
    profile runs downward, upward (+z) where it runs outward from the axis at one height."""
    angles = np.linspace(0, 2 * np.pi, SEGMENTS, endpoint=False)
    rings, vert = [], []
    for radius, z in profile:
        start = len(vert)
        if radius == 0:
            vert.append((0.0, 0.0, z))
            rings.append([start] * SEGMENTS)
        else:
            vert += [(radius * np.cos(a), radius * np.sin(a), z) for a in angles]
            rings.append(list(range(start, start + SEGMENTS)))
    faces = []
    for upper, lower in itertools.pairwise(rings):
        for j in range(SEGMENTS):
            k = (j + 1) % SEGMENTS
            for face in ((upper[j], lower[j], upper[k]), (upper[k], lower[j], lower[k])):
                if len(set(face)) == 3:  # the triangles that collapse at a pole go
                    faces.append(face)
    return np.array(vert), np.array(faces)


def _box(half) -> tuple[np.ndarray, np.ndarray]:
    """Six faces with vertices of their own (sharp edges under smooth normals)."""
    vert, faces = [], []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3  # e_u x e_v = e_axis
        for sign in (1.0, -1.0):
            corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)][:: int(sign)]
            start = len(vert)
            for a, b in corners:
                point = np.zeros(3)
                point[axis], point[u], point[v] = sign * half[axis], a * half[u], b * half[v]
                vert.append(point)
            faces += [(start, start + 1, start + 2), (start, start + 2, start + 3)]
    return np.array(vert), np.array(faces)


def _arc(radius: float, centre_z: float, start: float, stop: float, steps: int = ARC_STEPS):
    """(radius, z) points of a circle's arc in the profile plane, angles from +z; the points
    on the axis get radius 0 exactly (poles)."""
    angles = np.linspace(start, stop, steps + 1)
    radii = np.where(np.abs(np.sin(angles)) < 1e-9, 0.0, np.abs(radius * np.sin(angles)))
    return [
        (float(r), float(centre_z + radius * np.cos(a))) for r, a in zip(radii, angles, strict=True)
    ]


def _join(*parts) -> tuple[np.ndarray, np.ndarray]:
    vert, faces, offset = [], [], 0
    for v, f in parts:
        vert.append(v)
        faces.append(f + offset)
        offset += len(v)
    return np.concatenate(vert), np.concatenate(faces)


def primitive_mesh(kind: str, size, pos=(0, 0, 0), quat=(1, 0, 0, 0)):
    """(vertices (N, 3), faces (F, 3)) of one primitive (MuJoCo half-sizes) in its pose."""
    if kind == "box":
        vert, faces = _box(size)
    elif kind in ("sphere", "ellipsoid"):
        vert, faces = revolve(_arc(1.0, 0, 0, np.pi, 2 * ARC_STEPS))
        vert = vert * (size if kind == "ellipsoid" else size[0])
    elif kind == "cylinder":
        r, h = size
        vert, faces = _join(
            revolve([(0.0, h), (r, h)]), revolve([(r, h), (r, -h)]), revolve([(r, -h), (0.0, -h)])
        )
    elif kind == "capsule":
        r, h = size
        vert, faces = revolve(_arc(r, h, 0, np.pi / 2) + _arc(r, -h, np.pi / 2, np.pi))
    else:
        raise ValueError(f"no mesh for a {kind}")
    return vert @ rotation(quat).T + np.asarray(pos, float), faces


def primitives_mesh(primitives) -> tuple[np.ndarray, np.ndarray]:
    """One mesh of all of an object's primitives (`objects.Primitive`), in the object frame."""
    return _join(*(primitive_mesh(p.type, p.size, p.pos, p.quat) for p in primitives))


def mapping_for(primitives) -> str:
    """The print projection that suits an object's shape: a sphere's, a cylinder's or a
    capsule's round its axis (x, y or z), else the six faces of its bounding box."""
    if len(primitives) != 1 or primitives[0].type == "box":
        return "box"
    if primitives[0].type in ("sphere", "ellipsoid"):
        return "sphere"
    axis = np.abs(rotation(primitives[0].quat)[:, 2]).argmax()
    return ("xcyl", "ycyl", "zcyl")[axis]
