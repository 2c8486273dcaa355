"""`hannes sim render`: pictures and videos of an expert trial, palm view beside external view.

The palm view is the policy's 128x96 image (after the camera pipeline), enlarged: what the
policy sees, not a nicer render of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from ..device import CONTROL_RATE_HZ
from ..errors import HannesError
from .env import GraspSim
from .expert import ScriptedExpert
from .objects import ObjectSpec

VIEW = (320, 240)
MONTAGE_MOMENTS = 4  # in a 2 x 2 grid, spread over the first MONTAGE_SECONDS
MONTAGE_SECONDS = 6.0  # approach, closing and lift; the rest of 10 s is holding


def trial_panel(sim: GraspSim, palm_image: np.ndarray) -> np.ndarray:
    """The policy's palm image enlarged beside the external view, with a caption."""
    palm = cv2.resize(palm_image, VIEW, interpolation=cv2.INTER_NEAREST)
    external = sim.render("external", *VIEW)
    panel = np.concatenate([palm, external], axis=1)
    text = f"{sim.scenario} {sim.object_name} t={sim.time:4.2f}s hand={sim.hand_units():3.0f}"
    cv2.putText(panel, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
    return panel


def expert_trial_frames(
    scenario: str, object_name: str, seed: int, objects: Mapping[str, ObjectSpec] | None = None
) -> list[np.ndarray]:
    """Panels (RGB) of every control tick of an expert trial."""
    sim = GraspSim(scenario, object_name, seed, objects=objects)
    expert = ScriptedExpert.for_trial(sim, seed)
    observation, panels = sim.observe(), []
    while not sim.done:
        panels.append(trial_panel(sim, observation.image))
        observation = sim.step(expert.act(sim))
    panels.append(trial_panel(sim, observation.image))
    sim.close()
    return panels


def render_trial(
    scenario: str,
    object_name: str,
    seed: int,
    out: str | Path,
    objects: Mapping[str, ObjectSpec] | None = None,
) -> Path:
    """A PNG montage (4 moments from start to end, 2 x 2) or an MP4 at the control rate."""
    out = Path(out)
    if out.suffix.lower() not in (".png", ".mp4"):
        raise HannesError(f"{out}: the output must end in .png or .mp4")
    panels = expert_trial_frames(scenario, object_name, seed, objects)
    write_panels(panels, out)
    return out


def write_panels(panels: list[np.ndarray], out: Path) -> Path:
    """A PNG montage (4 moments of the first seconds, 2 x 2) or an MP4 at the control rate."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".png":
        shown = min(len(panels), round(MONTAGE_SECONDS * CONTROL_RATE_HZ))
        picks = np.linspace(0, shown - 1, MONTAGE_MOMENTS).astype(int)
        rows = [np.concatenate([panels[a], panels[b]], axis=1) for a, b in picks.reshape(-1, 2)]
        image = np.concatenate(rows, axis=0)
        cv2.imwrite(str(out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    else:
        h, w = panels[0].shape[:2]
        writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), CONTROL_RATE_HZ, (w, h))
        for panel in panels:
            writer.write(cv2.cvtColor(panel, cv2.COLOR_RGB2BGR))
        writer.release()
    return out
