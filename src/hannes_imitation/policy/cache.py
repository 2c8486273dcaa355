"""Where the inference paths keep what they build once per machine (the compiled C++ loop,
the exported denoiser graphs): one folder, so tests and users redirect both with one variable.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """$HANNES_IMITATION_CACHE, else ~/.cache/hannes-imitation (read at each call, so a changed
    environment takes effect)."""
    root = os.environ.get("HANNES_IMITATION_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "hannes-imitation"
