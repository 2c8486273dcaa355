"""Opening zarr stores of either format (v2 as zarr-python 2 writes it, v3) with clear errors."""

from __future__ import annotations

from pathlib import Path

import numcodecs
import zarr

from ..errors import HannesError

# zarr-python 2's default codec: every reader of the authors' format can decode it.
COMPRESSOR = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE)


def is_zarr_group(path: Path) -> bool:
    """True if `path` is a directory holding a zarr group's metadata (format 2 or 3)."""
    return path.is_dir() and ((path / ".zgroup").is_file() or (path / "zarr.json").is_file())


def open_group(path: str | Path, mode: str = "r") -> zarr.Group:
    """Open an existing zarr group, turning every failure into one readable message."""
    path = Path(path)
    if not path.exists():
        raise HannesError(f"{path}: no such file or directory")
    if not is_zarr_group(path):
        raise HannesError(f"{path}: not a zarr store (no .zgroup or zarr.json inside)")
    try:
        return zarr.open_group(str(path), mode=mode)
    except Exception as exc:  # zarr raises many types for broken metadata
        raise HannesError(f"{path}: cannot open as a zarr store ({exc})") from exc


def remove_partial_files(path: Path) -> int:
    """Delete temporary files left by writes that were killed before their atomic rename."""
    leftovers = list(path.rglob("*.partial"))
    for leftover in leftovers:
        leftover.unlink(missing_ok=True)
    return len(leftovers)
