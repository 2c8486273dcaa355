"""Folders that appear whole or not at all: built under a hidden sibling name, then renamed into
place, so a reader (or a run that was killed half way) never sees half an artefact. Checkpoints,
stores, raw recordings and exported datasets are all written this way."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path


def staging_path(path: Path, what: str) -> Path:
    """The hidden sibling `.NAME.WHAT-PID` to build `path` in, cleared of what an earlier
    attempt of this process id left there (it does not exist on return)."""
    staging = path.with_name(f".{path.name}.{what}-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    return staging


@contextmanager
def file_written_atomically(path: str | Path) -> Iterator[Path]:
    """A hidden sibling of `path` for the block to write; renamed over `path` when the block
    ends, deleted if it raises, so `path` is the old file or the new one, whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def write_text_atomically(path: str | Path, text: str) -> None:
    """Write a text file whole or not at all."""
    with file_written_atomically(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def replace_with(staging: Path, path: Path) -> None:
    """Rename `staging` to `path`. What stood at `path` (a folder or a file) is renamed aside
    first and deleted after, so readers see the old one or the new one, whole."""
    if not path.exists():
        staging.rename(path)
        return
    trash = path.with_name(f".{path.name}.replaced-{os.getpid()}")
    path.rename(trash)
    staging.rename(path)
    if trash.is_dir():
        shutil.rmtree(trash, ignore_errors=True)
    else:
        trash.unlink()


@contextmanager
def write_folder_atomically(
    path: str | Path, what: str = "writing", *, keep: Sequence[str] = (), create: bool = True
) -> Iterator[Path]:
    """Yields the staging folder to write `path` in (empty; with `create=False` not made yet,
    for writers that create their folder themselves). When the block completes, the staging
    folder replaces `path`, with the files named in `keep` carried over from the folder being
    replaced where the block did not write them; when it fails, `path` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = staging_path(path, what)
    if create:
        staging.mkdir()
    try:
        yield staging
        for name in keep:
            if (path / name).is_file() and not (staging / name).exists():
                shutil.copy2(path / name, staging / name)
        replace_with(staging, path)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
