"""The MuJoCo simulation of a Hannes-like prosthesis: hand, palm camera, scenes, user, expert.

Rendering is headless: MUJOCO_GL defaults to EGL (Mesa's software renderer on a machine without
a GPU) and must be set before mujoco is first imported, hence here.
"""

import os

from ..errors import HannesError

RENDERERS = ("egl", "osmesa", "glfw")
os.environ.setdefault("MUJOCO_GL", "egl")


def require_renderer() -> None:
    """One clear error for a MUJOCO_GL value that MuJoCo would reject when first imported (the
    `hannes` command checks it before running anything)."""
    if os.environ["MUJOCO_GL"].lower() not in RENDERERS:
        raise HannesError(
            f"MUJOCO_GL={os.environ['MUJOCO_GL']!r} is not a renderer MuJoCo knows; use egl "
            "(apt packages libegl1 libegl-mesa0 libgl1-mesa-dri) or osmesa (apt package "
            "libosmesa6)"
        )


def _register() -> None:
    import gymnasium

    if "HannesGrasp-v0" not in gymnasium.registry:
        gymnasium.register(
            id="HannesGrasp-v0",
            entry_point="hannes_imitation.sim.gym_env:HannesGraspEnv",
            max_episode_steps=200,  # 10 s at 20 Hz
        )


_register()
