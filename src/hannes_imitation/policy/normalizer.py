"""Min-max normalization of actions and encoder readings to [-1, 1], per dimension.

Fitted on the training episodes only (the authors fit on train + validation, which leaks the
validation set into the model). A dimension that never changes in the training data would
divide by zero; it is mapped to 0 instead and unnormalizes back to its constant value.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from ..data.schema import ACTION_KEYS, ENCODER_KEYS
from ..data.store import DatasetStore
from ..data.windows import window_rows
from ..device import DOFS, HAND
from ..errors import HannesError

RANGE_EPS = 1e-4  # diffusion_policy's range_eps: narrower ranges count as constant


@dataclass(frozen=True)
class RangeNormalizer:
    """Maps [low, high] to [-1, 1] per dimension (the last axis)."""

    low: tuple[float, ...]
    high: tuple[float, ...]

    @classmethod
    def fit(cls, values: np.ndarray) -> RangeNormalizer:
        values = np.asarray(values, dtype=np.float64)
        if values.ndim != 2 or len(values) == 0:
            raise HannesError(f"cannot fit a normalizer on values of shape {values.shape}")
        if not np.all(np.isfinite(values)):
            raise HannesError("cannot fit a normalizer on non-finite values")
        return cls(tuple(values.min(0).tolist()), tuple(values.max(0).tolist()))

    @property
    def constant(self) -> tuple[bool, ...]:
        return tuple(h - lo < RANGE_EPS for lo, h in zip(self.low, self.high, strict=True))

    def _scale_offset(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        low = torch.tensor(self.low, dtype=torch.float64)
        span = torch.tensor(self.high, dtype=torch.float64) - low
        constant = torch.tensor(self.constant)
        scale = torch.where(constant, torch.ones_like(span), 2.0 / span)
        offset = torch.where(constant, -low, -1.0 - low * scale)
        return scale.to(like), offset.to(like)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        scale, offset = self._scale_offset(x)
        return x * scale + offset

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        scale, offset = self._scale_offset(y)
        return (y - offset) / scale

    def to_dict(self) -> dict:
        return {"low": list(self.low), "high": list(self.high)}

    @classmethod
    def from_dict(cls, values: dict) -> RangeNormalizer:
        try:
            low, high = tuple(map(float, values["low"])), tuple(map(float, values["high"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise HannesError(f"normalizer statistics are malformed: {exc}") from exc
        if len(low) != len(high) or not all(h >= lo for lo, h in zip(low, high, strict=True)):
            raise HannesError("normalizer statistics need matching low <= high per dimension")
        return cls(low, high)


@dataclass(frozen=True)
class PolicyNormalizer:
    """The two normalizers a policy needs; images are scaled separately, in the encoder."""

    action: RangeNormalizer  # (hand, wrist_FE, wrist_PS), device units
    encoders: RangeNormalizer  # (mes_hand, mes_wrist_FE), encoder ticks

    def to_dict(self) -> dict:
        return {"action": self.action.to_dict(), "encoders": self.encoders.to_dict()}

    @classmethod
    def from_dict(cls, values: dict) -> PolicyNormalizer:
        if not isinstance(values, dict) or not {"action", "encoders"} <= set(values):
            raise HannesError("normalizer statistics must hold 'action' and 'encoders'")
        action = RangeNormalizer.from_dict(values["action"])
        encoders = RangeNormalizer.from_dict(values["encoders"])
        if len(action.low) != len(ACTION_KEYS) or len(encoders.low) != len(ENCODER_KEYS):
            raise HannesError(
                f"normalizer statistics must have {len(ACTION_KEYS)} action and "
                f"{len(ENCODER_KEYS)} encoder dimensions"
            )
        return cls(action, encoders)


def _stack(store: DatasetStore, episodes: Iterable[int], keys: Sequence[str]) -> np.ndarray:
    parts = [np.concatenate(list(store.episode(e, keys).values()), axis=1) for e in episodes]
    if not parts:
        raise HannesError("cannot fit the normalizer: no training episodes")
    return np.concatenate(parts)


def fit_normalizer(store: DatasetStore, episodes: Iterable[int]) -> PolicyNormalizer:
    """Fit on the given (training) episodes, reading only their low-dimensional arrays."""
    episodes = list(episodes)
    return PolicyNormalizer(
        action=RangeNormalizer.fit(_stack(store, episodes, ACTION_KEYS)),
        encoders=RangeNormalizer.fit(_stack(store, episodes, ENCODER_KEYS)),
    )


def relative_hand_normalizer(
    normalizer: PolicyNormalizer,
    store: DatasetStore,
    windows: np.ndarray,
    obs_steps: int,
    horizon: int,
) -> PolicyNormalizer:
    """`normalizer` with the hand's action range refitted on what `relative_hand_action` trains
    on: every training window's hand actions minus its newest observed hand reading (the
    window's step To-1, where the executed actions begin)."""
    n = store.n_steps
    newest = window_rows(store, windows, np.array([obs_steps - 1]))
    reading = store.read(HAND.encoder_key, 0, n)[:, 0][newest]  # (N, 1)
    actions = store.read(HAND.action_key, 0, n)[:, 0][
        window_rows(store, windows, np.arange(horizon))
    ]
    hand = RangeNormalizer.fit((actions - reading).reshape(-1, 1))
    low, high = list(normalizer.action.low), list(normalizer.action.high)
    index = DOFS.index(HAND)
    low[index], high[index] = hand.low[0], hand.high[0]
    return replace(normalizer, action=RangeNormalizer(tuple(low), tuple(high)))
