"""The MuJoCo simulation of a Hannes-like prosthesis: hand, palm camera, scenes, user, expert.

Rendering is headless: MUJOCO_GL defaults to EGL (Mesa's software renderer on a machine without
a GPU) and must be set before mujoco is first imported, hence here.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
