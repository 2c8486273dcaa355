"""What every saved artefact shares: the code's commit, and folders replaced atomically."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Callable, Sequence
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


def write_folder(path: str | Path, fill: Callable[[Path], None], keep: Sequence[str] = ()) -> Path:
    """Write (or replace) a folder so readers see the old one or the new one, whole: `fill`
    writes into a staging folder, which is renamed into place. Files named in `keep` are
    carried over from the folder being replaced when `fill` did not write them."""
    path = Path(path)
    staging = path.with_name(f".{path.name}.writing-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    fill(staging)
    for name in keep:
        if (path / name).is_file() and not (staging / name).exists():
            shutil.copy2(path / name, staging / name)
    old = path.with_name(f".{path.name}.old-{os.getpid()}")
    if path.exists():
        path.rename(old)
    staging.rename(path)
    shutil.rmtree(old, ignore_errors=True)
    return path
