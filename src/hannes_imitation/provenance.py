"""What every saved artefact records: the commit of the code that wrote it; and what every
figure is labelled with: the policy it shows and the machine it came from."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
from pathlib import Path


def git_commit() -> str | None:
    """The commit of the checkout this code runs from, if it runs from one."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and commit else None


def policy_label(policy: str) -> str:
    """How a figure names the policy: a checkpoint by what it is (encoder, image size,
    noisings, how long it trained), the others by their name."""
    meta = Path(policy) / "policy.json"
    if not meta.is_file():
        return policy
    saved = json.loads(meta.read_text())
    config, trained = saved["config"], saved.get("extra") or {}
    height, width = config["image_shape"]
    label = (
        f"Diffusion Policy, {config.get('vision_backbone', 'resnet18')} {height}x{width}, "
        f"{config.get('noisings_per_sample', 1)} noising(s)"
    )
    if config.get("obs_stride", 1) != 1:  # the paper observes consecutive frames
        label += f", frames {config['obs_stride']} steps apart"
    if config.get("crop_shape"):  # training augmentations (none in the paper)
        label += ", random crops"
    if config.get("colour_jitter") or config.get("hue_jitter"):
        label += ", colour jitter"
    if "epoch" in trained:
        label += f", {trained['epoch']} epochs ({trained['metrics']['step']} steps)"
    return label


def machine_label() -> str:
    """The machine a figure's numbers came from: the CPU's model name and its cores."""
    import platform

    model = platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return f"{model}, {os.cpu_count()} cores"


def caption_figure(fig, text: str) -> None:
    """Write `text` (what the figure shows and where it came from) small in the figure's
    bottom-right corner, where the axes leave room."""
    fig.text(0.995, 0.005, text, ha="right", va="bottom", fontsize=6, color="0.35")
