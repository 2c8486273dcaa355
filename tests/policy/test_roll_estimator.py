"""`roll_estimator`: a CNN of its own reads the camera's gravity and the denoiser receives it."""

import pytest
import torch

from hannes_imitation.bench import random_policy
from hannes_imitation.errors import HannesError
from hannes_imitation.policy.checkpoint import load_policy, save_policy
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.roll_estimator import RollEstimator
from hannes_imitation.policy.vision import FEATURE_DIM

from helpers.policy_inputs import observation

ROLL = PolicyConfig(image_shape=(32, 32), down_dims=(16, 32), roll_estimator=True)


def gravity(batch: int, steps: int = 2) -> torch.Tensor:
    return torch.nn.functional.normalize(torch.randn(batch, steps, 3), dim=-1)


def test_the_estimator_reads_a_unit_direction_from_frames_of_any_size():
    estimator = RollEstimator((48, 64))
    for frames in (torch.zeros(3, 3, 96, 128, dtype=torch.uint8), torch.rand(2, 3, 48, 64)):
        reading = estimator(frames)
        assert reading.shape == (len(frames), 3)
        torch.testing.assert_close(reading.norm(dim=-1), torch.ones(len(frames)))


def test_the_condition_carries_the_estimators_reading_beside_the_image_features():
    policy = random_policy(ROLL, seed=1)
    images, encoders = observation(2)
    features = policy.frame_features(images)
    assert features.shape == (2, 2, FEATURE_DIM + 3) and policy.frame_feature_dim == FEATURE_DIM + 3
    reading = policy.roll_estimator(images.flatten(0, 1)).reshape(2, 2, 3)
    torch.testing.assert_close(features[..., FEATURE_DIM:], reading)
    torch.testing.assert_close(policy.read_gravity(images), reading)
    cond = policy.global_condition(images, encoders)
    assert cond.shape == (2, 2 * (FEATURE_DIM + 3 + 2))


def test_the_actions_depend_on_the_reading():
    policy = random_policy(ROLL, seed=1)
    images, encoders = observation(2)
    before = policy.predict(images, encoders, torch.Generator().manual_seed(3)).chunk
    with torch.no_grad():
        policy.roll_estimator.head[-1].bias.add_(torch.tensor([3.0, -3.0, 0.0]))
    after = policy.predict(images, encoders, torch.Generator().manual_seed(3)).chunk
    assert not torch.allclose(before, after)


def test_only_the_gravity_error_trains_the_estimator():
    """The denoiser's loss leaves the estimator (its reading enters detached); the recorded
    gravity's error trains it and not the ResNet."""
    policy = random_policy(ROLL, seed=1).train()
    images, encoders = observation(4)
    actions = torch.rand(4, ROLL.horizon, 3) * torch.tensor([100.0, 100.0, 60.0])
    actions[..., 2] -= 30.0
    policy.loss(images, encoders, actions).backward()
    assert all(p.grad is None for p in policy.roll_estimator.parameters())
    assert policy.vision.backbone.conv1.weight.grad is not None
    policy.zero_grad(set_to_none=True)
    policy.loss(images, encoders, actions, gravity(4)).backward()
    assert all(p.grad is not None for p in policy.roll_estimator.parameters())


def test_it_is_saved_with_the_checkpoint_and_one_roll_reader_at_a_time(tmp_path):
    policy = random_policy(ROLL, seed=1)
    save_policy(policy, tmp_path / "ckpt")
    loaded = load_policy(tmp_path / "ckpt")
    images = observation(1)[0]
    torch.testing.assert_close(loaded.frame_features(images), policy.frame_features(images))
    with pytest.raises(HannesError, match="choose one"):
        PolicyConfig(roll_estimator=True, gravity_loss_weight=0.1)
    assert ROLL.reads_gravity and not PolicyConfig().reads_gravity
