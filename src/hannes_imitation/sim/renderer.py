"""Offscreen rendering of a trial's cameras, at the cost a software renderer allows.

A trial renders its palm camera 20 times a second on Mesa's CPU rasterizer, where two costs
dominate and neither changes a pixel when removed:

- making a GL context (about 0.3 s), which `mujoco.Renderer` does for every renderer and so for
  every trial: here one context per process is made on first use (never before a fork) and each
  trial's model only gets its own `MjrContext` (its meshes and textures) on it;
- drawing what the camera cannot see: the rasterizer pays per geom drawn, visible or not, so the
  geoms whose bounding sphere lies outside the camera's view frustum are left out of the scene
  (only in models without reflective materials, where nothing outside the view shows).
"""

from __future__ import annotations

import atexit
import functools
import importlib.util

import mujoco
import numpy as np

from ..errors import HannesError

MAX_GEOMS = 10_000


@functools.cache
def _shared_gl_context():
    """The process's GL context, made once (after triton: see `_load_triton_before_mesa`)."""
    _load_triton_before_mesa()
    try:
        from mujoco import gl_context

        context = gl_context.GLContext(1, 1)  # MuJoCo draws into its own offscreen buffer
    except Exception as exc:
        raise HannesError(
            f"no working MuJoCo renderer ({exc}); install apt packages libegl1 "
            "libegl-mesa0 libgl1-mesa-dri and set MUJOCO_GL=egl (or libosmesa6 and "
            "MUJOCO_GL=osmesa)"
        ) from exc
    atexit.register(context.free)
    return context


def _load_triton_before_mesa() -> None:
    """Import triton (which torch imports lazily) before Mesa's software renderer starts: both
    carry their own LLVM, and triton loaded after a Mesa EGL context segfaults the process."""
    if importlib.util.find_spec("triton") is not None:
        importlib.import_module("triton")


class SceneRenderer:
    """Renders one model's cameras at one image size: RGB, or which geom each pixel shows."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise HannesError(f"{width}x{height} is larger than the model's offscreen buffer")
        self.model, self.width, self.height = model, width, height
        self._context = _shared_gl_context()
        self._context.make_current()
        self.scene = mujoco.MjvScene(model, maxgeom=MAX_GEOMS)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        self._cull = not (model.mat_reflectance > 0).any()
        self._always_drawn = model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """(height, width, 3) uint8 RGB, upright."""
        self._draw(data, camera)
        return self._read_rgb()

    def geom_ids(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """(height, width) int: the model geom each pixel shows, -1 for none."""
        flags = self.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            self._draw(data, camera)
            rgb = self._read_rgb()
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        # each scene geom is drawn in the colour of its segment id + 1 (24 bits; 0: nothing)
        colour = rgb.astype(np.int32) @ np.array([1, 1 << 8, 1 << 16], np.int32)
        to_model = np.full(self.scene.ngeom + 1, -1)
        for g in self.scene.geoms[: self.scene.ngeom]:
            if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                to_model[g.segid + 1] = g.objid
        return to_model[np.where(colour < len(to_model), colour, 0)]

    def _draw(self, data: mujoco.MjData, camera: str) -> None:
        self._camera.fixedcamid = self.model.cam(camera).id
        mujoco.mjv_updateScene(
            self.model,
            data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self.scene,
        )
        if self._cull:
            self._leave_out_unseen(data, self._camera.fixedcamid)
        self._context.make_current()
        # renderers share the GL context: bind this one's offscreen buffer for each frame
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        mujoco.mjr_render(self._rect, self.scene, self._mjr)

    def _read_rgb(self) -> np.ndarray:
        """The frame just drawn, (height, width, 3) uint8, upright (GL reads it bottom up)."""
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, self._rect, self._mjr)
        return rgb[::-1]

    def _leave_out_unseen(self, data: mujoco.MjData, camera: int) -> None:
        """Mark the scene's geoms whose bounding sphere is outside the view frustum as not to
        be drawn (a geom type the renderer skips)."""
        m = self.model
        local = (data.geom_xpos - data.cam_xpos[camera]) @ data.cam_xmat[camera].reshape(3, 3)
        depth, radius = -local[:, 2], m.geom_rbound
        tan_y = np.tan(np.radians(m.cam_fovy[camera]) / 2)
        seen = depth + radius > 0
        for tan, across in ((tan_y * self.width / self.height, local[:, 0]), (tan_y, local[:, 1])):
            # distance of the sphere's centre inside each side plane of the frustum
            inside = (tan * depth - np.abs(across)) / np.hypot(1.0, tan)
            seen &= inside > -radius
        seen |= self._always_drawn
        for g in self.scene.geoms[: self.scene.ngeom]:
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and not seen[g.objid]:
                g.type = mujoco.mjtGeom.mjGEOM_NONE

    def close(self) -> None:
        if self._mjr is not None:
            self._context.make_current()
            self._mjr.free()
            self._mjr = None
