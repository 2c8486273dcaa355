"""Procedural textures and materials for the scene: what the palm camera sees up close.

A palm camera a few centimetres from a surface sees its fine structure (wood grain, paint
stipple, skin pores, a weave), not a flat colour, so every surface gets an image made here with
numpy (value noise at several scales plus a pattern) and handed to MuJoCo as pixel data: nothing
is read from disk or downloaded. Images are RGB uint8, row 0 at the top.
"""

from __future__ import annotations

import cv2
import mujoco
import numpy as np


def noise(rng: np.random.Generator, h: int, w: int, cell: float) -> np.ndarray:
    """Smooth value noise in about -1..1 with features `cell` pixels across."""
    grid = rng.uniform(-1, 1, (max(2, round(h / cell) + 1), max(2, round(w / cell) + 1)))
    return cv2.resize(grid.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)


def fbm(rng: np.random.Generator, h: int, w: int, cells=(64, 16, 4, 1)) -> np.ndarray:
    """Noise at several scales, each half as strong as the one before (about -1..1)."""
    return sum(0.5**i * noise(rng, h, w, c) for i, c in enumerate(cells)) / 1.9


def shade(rgb, amount: np.ndarray) -> np.ndarray:
    """An image of colour `rgb` (0..1) brightened/darkened by `amount` (-1..1 scale, per pixel)."""
    out = np.asarray(rgb, np.float32)[None, None, :3] * (1 + amount[..., None])
    return to_uint8(out)


def to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(image * 255, 0, 255).astype(np.uint8)


def add_material(
    spec: mujoco.MjSpec,
    name: str,
    image: np.ndarray,
    *,
    repeat=(1.0, 1.0),
    uniform: bool = False,
    specular: float = 0.3,
    shininess: float = 0.3,
) -> str:
    """Register `image` (H, W, 3) uint8 RGB as a 2D texture and a material of that name."""
    h, w = image.shape[:2]
    texture = spec.add_texture(
        name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3
    )
    texture.data = np.ascontiguousarray(image, np.uint8).tobytes()
    spec.add_material(
        name=name,
        textures=["", name],
        texrepeat=list(repeat),
        texuniform=uniform,
        specular=specular,
        shininess=shininess,
    )
    return name


# --- recolouring ---------------------------------------------------------------------------------


def rotate_hue(rgb: np.ndarray, turns: float) -> np.ndarray:
    """`rgb` (..., 3), uint8 or floats in 0..1, with every hue turned by `turns` of the colour
    circle; saturation and value are kept, so greys and whites stay as they are."""
    rgb = np.asarray(rgb)
    scale = 255.0 if rgb.dtype == np.uint8 else 1.0
    flat = np.ascontiguousarray(rgb.reshape(-1, 1, 3), np.float32) / scale
    hsv = cv2.cvtColor(flat, cv2.COLOR_RGB2HSV)  # float input: hue in degrees
    hsv[..., 0] = (hsv[..., 0] + 360.0 * turns) % 360.0
    out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).reshape(rgb.shape)
    if rgb.dtype == np.uint8:
        return np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)
    return np.clip(out, 0.0, 1.0).astype(rgb.dtype)


def rotate_body_hue(model: mujoco.MjModel, body: str, turns: float) -> None:
    """Turn the hue of all the palm camera sees of `body` (its geoms' colours and their
    materials' textures) on the compiled model, in place: a look the scene never had, with the
    shape, the scene and every random draw unchanged. Call it before a renderer uploads the
    model's textures."""
    body_id = model.body(body).id
    role = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
    textures = set()
    for geom in np.flatnonzero(model.geom_bodyid == body_id):
        model.geom_rgba[geom, :3] = rotate_hue(model.geom_rgba[geom, :3], turns)
        material = model.geom_matid[geom]
        if material >= 0 and model.mat_texid[material, role] >= 0:
            textures.add(int(model.mat_texid[material, role]))
    for texture in textures:
        h, w, c = (int(a[texture]) for a in (model.tex_height, model.tex_width, model.tex_nchannel))
        start = model.tex_adr[texture]
        pixels = model.tex_data[start : start + h * w * c].reshape(h, w, c)
        pixels[..., :3] = rotate_hue(pixels[..., :3], turns)


# --- surfaces ------------------------------------------------------------------------------------


def wood(rng: np.random.Generator, tint: float, size: int = 512) -> np.ndarray:
    """Planks of oak-like wood along x: growth rings bent by noise, fibres, dark seams."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    warp = 6 * fbm(rng, size, size, (128, 32))
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (9 * y + warp + 0.4 * x))
    fibres = cv2.resize(rng.uniform(-1, 1, (size, size // 48)).astype(np.float32), (size, size))
    light = np.clip(np.array([0.62, 0.42, 0.24]) * tint, 0, 1)
    dark = np.array([0.36, 0.22, 0.12])
    t = np.clip(0.75 * rings**3 + 0.12 * fibres + 0.08 * noise(rng, size, size, 1.5), 0, 1)
    image = light * (1 - t[..., None]) + dark * t[..., None]
    image[(np.arange(size) % (size // 4)) < 2] *= 0.55  # seams between planks
    return to_uint8(image)


def laminate(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """White melamine: faint mottling and speckle, with a darker edge band on every face."""
    image = shade(
        (0.93, 0.93, 0.91), 0.03 * fbm(rng, size, size) + 0.05 * noise(rng, size, size, 1)
    )
    band = max(2, size // 40)
    for edge in (np.s_[:band], np.s_[-band:]):
        image[edge] = image[edge] * 0.82
        image[:, edge] = image[:, edge] * 0.82
    return image


def paint(rng: np.random.Generator, rgb, size: int = 256) -> np.ndarray:
    """A painted wall: roller stipple and slow mottling."""
    return shade(rgb, 0.05 * fbm(rng, size, size) + 0.04 * noise(rng, size, size, 1.2))


def vinyl(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Grey speckled floor tiles with grout lines."""
    image = shade((0.46, 0.46, 0.48), 0.1 * fbm(rng, size, size) + 0.15 * noise(rng, size, size, 1))
    image[: size // 64] = image[:, : size // 64] = 60
    return image


def skin(rng: np.random.Generator, rgb, size: int = 256) -> np.ndarray:
    """Skin: blotchy tone, pores and a few creases."""
    amount = 0.07 * fbm(rng, size, size) - 0.08 * (noise(rng, size, size, 1.5) > 0.7)
    image = shade(rgb, amount)
    for _ in range(6):
        y = int(rng.integers(0, size))
        points = np.stack([np.linspace(0, size, 8), y + 6 * rng.standard_normal(8)], 1)
        cv2.polylines(image, [points.astype(np.int32)], False, (0.8 * np.array(rgb[:3]) * 255), 1)
    return image


def fabric(rng: np.random.Generator, rgb, size: int = 256) -> np.ndarray:
    """Woven cloth: a fine twill of threads, slub noise and, on some shirts, stripes."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    weave = np.sin(np.pi * (x + y) / 2) * np.sin(np.pi * x / 2)
    amount = 0.12 * weave + 0.08 * noise(rng, size, size, 2) + 0.05 * fbm(rng, size, size)
    if rng.random() < 0.5:
        amount -= 0.25 * ((x // (size / 8)) % 2)
    return shade(rgb, amount)


def clutter(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Packaging seen from afar, tinted by each box's colour: bands, blocks and text lines."""
    image = shade((0.95, 0.95, 0.95), 0.05 * noise(rng, size, size, 1))
    for _ in range(8):
        x, y = rng.integers(0, size, 2)
        w, h = rng.integers(size // 10, size // 2, 2)
        image[y : y + h, x : x + w] = rng.integers(40, 230)
    for y in range(size // 8, size, size // 16):
        cv2.line(image, (size // 8, int(y)), (size // 2, int(y)), (30, 30, 30), 1)
    return image


def print_grain(rng: np.random.Generator, size: int = 64) -> np.ndarray:
    """A near-white grain that tints to any colour: the look of an object with no print."""
    amount = -0.15 + 0.08 * noise(rng, size, size, 1) + 0.05 * fbm(rng, size, size, (16, 4))
    return shade((1.0, 1.0, 1.0), amount)
