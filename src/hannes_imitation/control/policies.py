"""Policies behind the control protocol: a trained Diffusion Policy checkpoint, and a replay of
recorded actions. (The scripted expert is in `sim.backend`, the visual servo in `baselines`.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..device import CONTROL_PERIOD_S
from .interfaces import ActionChunk, PolicyObservation


class DiffusionPolicyRunner:
    """A `DiffusionPolicy` on one device, sampling with a seeded generator (reset re-seeds), so
    a closed-loop trial is reproducible. A chunk holds the prediction from index To-1 on: Ta
    actions are executed, the rest cover a late next chunk."""

    controls_hand = True

    def __init__(self, policy, seed: int = 0, device: str = "cpu"):
        import torch

        self.torch = torch
        self.policy = policy.to(device).eval()
        self.device = device
        self.seed = seed
        config = policy.config
        self.obs_steps, self.action_steps = config.obs_steps, config.action_steps
        self.start_index = config.executed_slice.start
        self.generator = torch.Generator(device=device)
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path, seed: int = 0, device: str = "cpu"):
        from ..policy.checkpoint import load_policy

        return cls(load_policy(path, device=device), seed=seed, device=device)

    def reset(self) -> None:
        self.generator.manual_seed(self.seed)

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        torch = self.torch
        images = torch.from_numpy(np.ascontiguousarray(observation.images.transpose(0, 3, 1, 2)))
        encoders = torch.from_numpy(observation.encoders.astype(np.float32))
        prediction = self.policy.predict(
            images[None].to(self.device), encoders[None].to(self.device), self.generator
        )
        chunk = prediction.chunk[0, self.start_index :].float().cpu().numpy().astype(float)
        return ActionChunk(chunk, observation.time)


class ReplayPolicy:
    """Replays recorded actions open loop, one per control period from the trial's start."""

    obs_steps = 1
    action_steps = 1
    controls_hand = True

    def __init__(self, actions: np.ndarray):
        self.actions = np.asarray(actions, dtype=float)
        self.start: float | None = None

    def reset(self) -> None:
        self.start = None

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        if self.start is None:
            self.start = observation.time
        k = round((observation.time - self.start) / CONTROL_PERIOD_S)
        return ActionChunk(self.actions[min(k, len(self.actions) - 1) :][:4], observation.time)
