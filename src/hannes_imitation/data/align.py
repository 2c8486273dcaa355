"""Nearest-timestamp alignment of a stream onto reference timestamps, with a tolerance.

The authors align with an O(N*M) argmin and no limit on the gap; here a binary search over the
sorted stream gives the same nearest partner in O(N log M), and reference samples whose nearest
partner is farther than the tolerance are dropped instead of silently paired with stale data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Alignment:
    """Result of aligning a stream onto reference timestamps."""

    keep: np.ndarray  # (N_ref,) bool: reference samples that have a partner within tolerance
    indices: np.ndarray  # (n_kept,) stream index paired with each kept reference sample
    gaps: np.ndarray  # (N_ref,) |t_ref - t_stream| of the nearest partner, seconds

    @property
    def n_kept(self) -> int:
        return int(self.keep.sum())

    @property
    def n_dropped(self) -> int:
        return int((~self.keep).sum())

    @property
    def n_duplicated(self) -> int:
        """Kept samples that reuse a stream sample an earlier kept sample already took."""
        return self.n_kept - len(np.unique(self.indices))


def nearest_indices(reference: np.ndarray, stream: np.ndarray) -> np.ndarray:
    """Index into the sorted `stream` of the nearest timestamp to each `reference` timestamp;
    a tie, or a repeated timestamp, goes to the earliest sample (as numpy's argmin in the
    authors' code)."""
    if len(stream) == 0:
        raise ValueError("cannot align onto an empty stream")
    right = np.clip(np.searchsorted(stream, reference, side="left"), 0, len(stream) - 1)
    left = np.clip(right - 1, 0, len(stream) - 1)
    take_left = np.abs(reference - stream[left]) <= np.abs(stream[right] - reference)
    nearest = np.where(take_left, left, right)
    return np.searchsorted(stream, stream[nearest], side="left")


def align(reference: np.ndarray, stream: np.ndarray, tolerance: float) -> Alignment:
    """Pair each reference timestamp with the nearest stream sample no farther than `tolerance`."""
    nearest = nearest_indices(reference, stream)
    gaps = np.abs(stream[nearest] - reference)
    keep = gaps <= tolerance
    return Alignment(keep=keep, indices=nearest[keep], gaps=gaps)
