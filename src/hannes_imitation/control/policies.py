"""Policies behind the control protocol: a trained Diffusion Policy checkpoint, and a replay of
recorded actions. (The scripted expert is in `sim.backend`, the visual servo in `baselines`.)

A checkpoint runs on one of three inference paths (`--inference`):

- ``fast``: `FastPolicy` with the ResNet-18 in bf16; actions within 1 % of each DoF's range of
  the exact ones. The default where the hardware computes bf16 natively (AMX, AVX-512 BF16, a
  GPU with bf16: elsewhere oneDNN emulates it, slower than fp32) and `fast_deviation_pct` on the
  checkpoint is within `FAST_TOLERANCE_PCT`.
- ``exact``: `FastPolicy` in fp32: `DiffusionPolicy.predict`'s actions (to ~1e-6) for the same
  generator, several times faster. The default otherwise.
- ``eager``: `DiffusionPolicy.predict` itself, the reference the other two are checked against.

The two `FastPolicy` paths encode each camera frame once, as it arrives (`observe`, called by
the controller's inference for every new frame), so a chunk's request encodes only the newest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..device import CAMERA, CONTROL_PERIOD_S, DOFS, WRIST_PS_RANGE_DEG
from ..errors import HannesError
from ..policy.precision import native_bf16
from .interfaces import ActionChunk, Frame, PolicyObservation

INFERENCE_MODES = ("fast", "exact", "eager")
#: fast is the default only while its actions stay this close to exact's (% of a DoF's range)
FAST_TOLERANCE_PCT = 1.0
ACCURACY_SAMPLES = 8


def fast_deviation_pct(policy, samples: int = ACCURACY_SAMPLES, seed: int = 0) -> float:
    """Largest |fast - exact| action over `samples` random observations with the same noise, in
    % of the DoF's range: the check that makes fast the default for a checkpoint. Random frames
    and encoders spread over the normalizer's range are harsher than a validation set."""
    import torch

    from ..policy.fast import FastPolicy

    to = policy.config.obs_steps
    g = torch.Generator().manual_seed(seed)
    frames = torch.randint(0, 256, (samples, to, *CAMERA.policy_shape), generator=g)
    ticks = policy.normalizer.encoders
    low, high = torch.tensor(ticks.low), torch.tensor(ticks.high)
    encoders = low + (high - low) * torch.rand(samples, to, 2, generator=g)
    if policy.config.ps_turn_input:  # turns over the joint's whole range
        turn_low, turn_high = WRIST_PS_RANGE_DEG
        turns = turn_low + (turn_high - turn_low) * torch.rand(samples, to, 1, generator=g)
        encoders = torch.cat((encoders, turns), dim=-1)
    ranges = torch.tensor([d.high - d.low for d in DOFS])
    exact, fast = FastPolicy(policy, "exact"), FastPolicy(policy, "fast")
    worst = 0.0
    for i in range(samples):
        noise = exact.draw_noise(1, torch.Generator().manual_seed(seed + i))
        images = frames[i : i + 1].to(torch.uint8)
        a = exact.predict(images, encoders[i : i + 1], noise=noise).chunk[0]
        b = fast.predict(images, encoders[i : i + 1], noise=noise).chunk[0]
        worst = max(worst, float(((a - b).abs() / ranges).max()) * 100)
    return worst


def check_inference(requested: str | None) -> str | None:
    """`requested` itself when it is None or one of `INFERENCE_MODES`; one clear error else."""
    if requested is not None and requested not in INFERENCE_MODES:
        raise HannesError(f"--inference takes {', '.join(INFERENCE_MODES)}, got {requested!r}")
    return requested


def resolve_inference(policy, requested: str | None) -> tuple[str, float | None]:
    """The inference path to run and, when the accuracy check ran, the fast path's deviation (%
    of range). `requested` None: fast where bf16 is native and it passes the check, else exact."""
    if check_inference(requested) is not None:
        return requested, None
    if not native_bf16(next(policy.parameters()).device):
        return "exact", None
    deviation = fast_deviation_pct(policy)
    return ("fast" if deviation <= FAST_TOLERANCE_PCT else "exact"), deviation


def check_action_steps(config, requested: int | None) -> int:
    """The executed steps per chunk: the config's Ta, or `requested` where it fits the chunk."""
    if requested is None:
        return config.action_steps
    if not 1 <= requested <= config.executable_steps:
        raise HannesError(
            f"--action-steps must be 1..{config.executable_steps} for this checkpoint (it "
            f"predicts {config.horizon} actions from {config.obs_steps} observations), "
            f"got {requested}"
        )
    return requested


def inference_model(policy, mode: str, device: str = "cpu"):
    """What predicts on path `mode`: the policy itself (eager) or a `FastPolicy` around it."""
    if mode == "eager":
        return policy.to(device).eval()
    from ..policy.fast import FastPolicy

    # the cache holds every frame an observation still needs, with room for a late request
    span = policy.config.obs_lags[0] + 1
    return FastPolicy(policy, mode, device=device, cache_frames=max(8, 2 * span))


class DiffusionPolicyRunner:
    """A Diffusion Policy on one inference path (`INFERENCE_MODES`), sampling with a seeded
    generator (reset re-seeds and forgets the cached frames), so a closed-loop trial is
    reproducible; exact and eager draw the same noise and give the same chunks. A chunk holds
    the prediction from index To-1 on: Ta actions are executed, the rest cover a late next one.

    `model` is a `DiffusionPolicy` (eager) or a `FastPolicy` around one (`inference_model`).
    `action_steps` overrides the checkpoint's Ta (`executable_steps` bounds it): how many
    actions of a chunk run before the next is asked for."""

    controls_hand = True

    def __init__(self, model, seed: int = 0, action_steps: int | None = None):
        import torch

        from ..policy.fast import FeatureCachingPolicy

        self.torch = torch
        self.model = model
        self.cached = isinstance(model, FeatureCachingPolicy)
        self.inference = model.mode if self.cached else "eager"
        self.device = model.device if self.cached else next(model.parameters()).device
        self.seed = seed
        config = model.config
        self.obs_steps = config.obs_steps
        self.action_steps = check_action_steps(config, action_steps)
        self.obs_stride = config.obs_stride
        self.ps_turn = config.ps_turn_input
        self.start_index = config.executed_slice.start
        self.generator = torch.Generator(device=self.device)
        self.reset()

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, seed: int = 0, device: str = "cpu", inference: str | None = None
    ) -> DiffusionPolicyRunner:
        """A checkpoint on path `inference` (None: fast where its accuracy check passes)."""
        from ..policy.checkpoint import load_policy

        policy = load_policy(path, device=device)
        mode, _ = resolve_inference(policy, inference)
        return cls(inference_model(policy, mode, device), seed=seed)

    def reset(self) -> None:
        self.generator.manual_seed(self.seed)
        if self.cached:
            self.model.clear_cache()

    def observe(self, frame: Frame) -> None:
        """Encode a frame as it arrives (keyed by its time), so a later request does not."""
        if self.cached:
            self.model.observe(frame.image, key=frame.time)

    def predict(self, observation: PolicyObservation) -> ActionChunk:
        if self.cached:
            prediction = self.model.predict(
                observation.images,
                observation.lowdim(self.ps_turn),
                generator=self.generator,
                frame_keys=tuple(float(t) for t in observation.times),
            )
        else:
            torch = self.torch
            frames = np.ascontiguousarray(observation.images.transpose(0, 3, 1, 2))
            images = torch.from_numpy(frames)
            encoders = torch.from_numpy(observation.lowdim(self.ps_turn))
            prediction = self.model.predict(
                images[None].to(self.device), encoders[None].to(self.device), self.generator
            )
        chunk = prediction.chunk[0, self.start_index :].float().cpu().numpy().astype(float)
        return ActionChunk(chunk, observation.time)


class ReplayPolicy:
    """Replays recorded actions open loop, one per control period from the trial's start."""

    obs_steps = 1
    obs_stride = 1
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
