"""Merge raw recordings into one dataset store, aligning every stream onto the camera's clock.

Each camera frame becomes one step; the hand stream (references and encoders share its
timestamps) contributes its nearest sample, or the frame is dropped when that sample is farther
than the tolerance. Frames go through the same pipeline as at deployment (`frames`). The store
is built under a hidden name and renamed into place at the end (`building_store`), so an
interrupted merge never leaves a store at the output path.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..device import CONTROL_PERIOD_S, DOFS, ENCODED_DOFS
from ..errors import HannesError, RawDemoError
from ..frames import to_policy_frames
from .align import Alignment, align
from .raw import RawDemo, read_raw_demo
from .schema import IMAGE_KEY
from .store import StoreWriter, building_store
from .zarr_io import is_zarr_group

DEFAULT_TOLERANCE_PERIODS = 1.5
DEFAULT_TOLERANCE_S = DEFAULT_TOLERANCE_PERIODS * CONTROL_PERIOD_S
READ_BLOCK_FRAMES = 64  # raw frames decoded at once (~59 MB)


@dataclass
class DemoReport:
    """What the merge did with one recording."""

    source: str
    kept: int = 0
    duplicated: int = 0
    dropped: int = 0
    skipped: str | None = None  # the reason, when the demo was not merged

    def line(self) -> str:
        if self.skipped:
            return f"skip {self.source}: {self.skipped}"
        return (
            f"ok   {self.source}: kept {self.kept} steps, {self.duplicated} duplicated "
            f"hand samples, {self.dropped} frames dropped"
        )


@dataclass
class MergeReport:
    out: Path
    tolerance_s: float
    demos: list[DemoReport]

    @property
    def n_merged(self) -> int:
        return sum(1 for d in self.demos if not d.skipped)

    @property
    def n_steps(self) -> int:
        return sum(d.kept for d in self.demos)

    def summary(self) -> str:
        return (
            f"kept {self.n_merged} of {len(self.demos)} demos ({self.n_steps} steps) -> {self.out}"
        )


def find_demos(inputs: Sequence[str | Path]) -> list[Path]:
    """Demo stores named directly, or every sub-folder of a folder of them (sorted by name);
    each path once, in the order given."""
    found: list[Path] = []
    for item in map(Path, inputs):
        if not item.exists():
            raise HannesError(f"{item}: no such file or directory")
        if is_zarr_group(item):
            found.append(item)
        elif item.is_dir():
            found.extend(
                sorted(p for p in item.iterdir() if p.is_dir() and not p.name.startswith("."))
            )
        else:
            raise HannesError(f"{item}: neither a demo store nor a folder of demo stores")
    unique: dict[Path, Path] = {}
    for path in found:
        unique.setdefault(path.resolve(), path)
    return list(unique.values())


def _no_partner_reason(demo: RawDemo, tolerance_s: float) -> str:
    cam, hand = demo.frame_time, demo.time
    if cam[-1] < hand[0] or hand[-1] < cam[0]:
        return (
            f"camera ({cam[0]:.3f}-{cam[-1]:.3f} s) and hand ({hand[0]:.3f}-{hand[-1]:.3f} s) "
            "clocks do not overlap"
        )
    return f"no camera frame has a hand sample within {tolerance_s * 1000:.0f} ms"


def _policy_frames(demo: RawDemo, frame_indices: np.ndarray) -> np.ndarray:
    """Kept frames through the camera pipeline, decoding the raw video block by block."""
    blocks = []
    for lo in range(0, len(frame_indices), READ_BLOCK_FRAMES):
        wanted = frame_indices[lo : lo + READ_BLOCK_FRAMES]
        raw = np.asarray(demo.frames[int(wanted[0]) : int(wanted[-1]) + 1])
        blocks.append(to_policy_frames(raw[wanted - wanted[0]]))
    return np.concatenate(blocks)


def demo_to_episode(demo: RawDemo, tolerance_s: float) -> tuple[dict[str, np.ndarray], Alignment]:
    """The dataset episode of one recording, on the camera's timestamps."""
    alignment = align(demo.frame_time, demo.time, tolerance_s)
    if alignment.n_kept == 0:
        raise RawDemoError(_no_partner_reason(demo, tolerance_s))
    hand = alignment.indices
    episode = {IMAGE_KEY: _policy_frames(demo, np.flatnonzero(alignment.keep))}
    episode.update({d.action_key: demo.references[d.name][hand] for d in DOFS})
    episode.update({d.encoder_key: demo.encoders[d.name][hand] for d in ENCODED_DOFS})
    return episode, alignment


def _merge_one(path: Path, writer: StoreWriter, tolerance_s: float) -> DemoReport:
    report = DemoReport(source=str(path))
    try:
        demo = read_raw_demo(path)
        episode, alignment = demo_to_episode(demo, tolerance_s)
    except RawDemoError as exc:
        report.skipped = str(exc)
        return report
    writer.append(episode, {**demo.label, "source": demo.label.get("source", path.name)})
    report.kept, report.duplicated = alignment.n_kept, alignment.n_duplicated
    report.dropped = alignment.n_dropped
    return report


def merge(
    inputs: Sequence[str | Path],
    out: str | Path,
    *,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    overwrite: bool = False,
    on_demo: Callable[[DemoReport], None] | None = None,
    progress: bool = True,
) -> MergeReport:
    """Merge raw recordings into a new dataset store at `out`; see the module docstring."""
    if not tolerance_s > 0:
        raise HannesError(f"tolerance must be positive, got {tolerance_s}")
    out = Path(out)
    if out.exists() and not overwrite:  # before any work: the same check building_store makes
        raise HannesError(f"{out} already exists; pass --overwrite to replace it")
    demos = find_demos(inputs)
    if not demos:
        raise HannesError("no demonstration recordings found in " + ", ".join(map(str, inputs)))
    report = MergeReport(out=out, tolerance_s=tolerance_s, demos=[])
    with building_store(out, overwrite=overwrite) as writer:
        for path in tqdm(demos, desc="merge", unit="demo", disable=not progress):
            report.demos.append(_merge_one(path, writer, tolerance_s))
            if on_demo:
                on_demo(report.demos[-1])
        if report.n_merged == 0:
            raise HannesError(f"no usable demos: kept 0 of {len(demos)}")
        writer.annotate(
            "merge",
            {
                "alignment": "nearest hand sample to each camera frame",
                "tolerance_s": tolerance_s,
                "demos": [asdict(d) for d in report.demos],
            },
        )
    return report
