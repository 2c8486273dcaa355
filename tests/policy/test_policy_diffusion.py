"""Sampling against the DDPM formulas, and checkpoints that reproduce their actions."""

import json
import math

import pytest
import torch

from hannes_imitation.errors import HannesError
from hannes_imitation.policy.checkpoint import META_FILE, load_policy, save_policy
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.diffusion import DiffusionPolicy
from hannes_imitation.policy.normalizer import PolicyNormalizer, RangeNormalizer

TINY = PolicyConfig(image_shape=(32, 32), batch_size=4)


def make_policy(config: PolicyConfig = TINY) -> DiffusionPolicy:
    torch.manual_seed(0)
    normalizer = PolicyNormalizer(
        action=RangeNormalizer((0.0, 0.0, -30.0), (100.0, 100.0, 30.0)),
        encoders=RangeNormalizer((3000.0, 3000.0), (27000.0, 27000.0)),
    )
    return DiffusionPolicy(config, normalizer).eval()


def observation(batch=2):
    g = torch.Generator().manual_seed(1)
    images = torch.randint(0, 256, (batch, 2, 3, 96, 128), dtype=torch.uint8, generator=g)
    encoders = 3000 + 24000 * torch.rand(batch, 2, 2, generator=g)
    return images, encoders


def ddpm_by_hand(policy, cond, seed):
    """DDPM (Ho et al. 2020) with diffusers' squaredcos_cap_v2 betas, clipped x0, fixed_small
    variance, drawing the same noise in the same order from a generator of the same seed."""
    steps = policy.config.num_train_timesteps

    def alpha_bar(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = torch.tensor(
        [min(1 - alpha_bar((i + 1) / steps) / alpha_bar(i / steps), 0.999) for i in range(steps)]
    )
    alphas_cumprod = torch.cumprod(1 - betas, 0)
    g = torch.Generator().manual_seed(seed)
    x = torch.randn((len(cond), policy.config.horizon, 3), generator=g)
    for t in reversed(range(steps)):
        eps = policy.unet(x, torch.tensor(t), cond)
        ab_t = alphas_cumprod[t]
        ab_prev = alphas_cumprod[t - 1] if t > 0 else torch.tensor(1.0)
        beta_t = 1 - ab_t / ab_prev
        x0 = ((x - (1 - ab_t).sqrt() * eps) / ab_t.sqrt()).clamp(-1, 1)
        mean = (ab_prev.sqrt() * beta_t / (1 - ab_t)) * x0 + (
            (1 - beta_t).sqrt() * (1 - ab_prev) / (1 - ab_t)
        ) * x
        if t > 0:
            variance = beta_t * (1 - ab_prev) / (1 - ab_t)
            x = mean + variance.sqrt() * torch.randn(x.shape, generator=g)
        else:
            x = mean
    return x


@torch.no_grad()
def test_sampling_loop_equals_the_ddpm_formulas():
    policy = make_policy()
    cond = policy.global_condition(*observation())
    sampled = policy.sample(cond, generator=torch.Generator().manual_seed(7))
    expected = ddpm_by_hand(policy, cond, seed=7)
    torch.testing.assert_close(sampled, expected, rtol=1e-4, atol=1e-5)
    assert sampled.abs().max() <= 1.5  # clipped x0 keeps samples near the normalized range


def test_predict_returns_device_units_and_the_executed_slice():
    policy = make_policy()
    prediction = policy.predict(*observation(3), generator=torch.Generator().manual_seed(0))
    assert prediction.chunk.shape == (3, 8, 3) and prediction.executed.shape == (3, 4, 3)
    torch.testing.assert_close(prediction.executed, prediction.chunk[:, 1:5])


def test_ddim_option_samples_with_fewer_steps():
    policy = make_policy(PolicyConfig(image_shape=(32, 32), sampler="ddim", num_inference_steps=3))
    calls = []
    policy.unet.register_forward_hook(lambda *_: calls.append(1))
    policy.predict(*observation(1))
    assert len(calls) == 3


def test_loss_is_a_finite_scalar_with_gradients():
    policy = make_policy().train()
    images, encoders = observation(4)
    actions = torch.rand(4, 8, 3) * torch.tensor([100.0, 100.0, 60.0]) - torch.tensor([0, 0, 30.0])
    loss = policy.loss(images, encoders, actions)
    loss.backward()
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert policy.vision.backbone.conv1.weight.grad is not None


def test_several_noisings_per_sample_share_one_encoding_of_the_observation():
    policy = make_policy(PolicyConfig(image_shape=(32, 32), batch_size=4, noisings_per_sample=3))
    policy.train()
    rows = {"vision": [], "unet": []}
    policy.vision.register_forward_hook(lambda m, args, out: rows["vision"].append(len(args[0])))
    policy.unet.register_forward_hook(lambda m, args, out: rows["unet"].append(len(args[0])))
    images, encoders = observation(4)
    actions = torch.rand(4, 8, 3) * torch.tensor([100.0, 100.0, 60.0]) - torch.tensor([0, 0, 30.0])
    loss = policy.loss(images, encoders, actions)
    loss.backward()
    assert rows == {"vision": [4 * 2], "unet": [3 * 4]}  # To = 2 frames per sample, encoded once
    assert torch.isfinite(loss) and policy.vision.backbone.conv1.weight.grad is not None
    with pytest.raises(HannesError, match="noisings_per_sample"):
        PolicyConfig(noisings_per_sample=0)


def test_observed_steps_lag_the_newest_by_the_stride():
    assert PolicyConfig().obs_lags == (1, 0)  # the paper: two consecutive frames
    assert PolicyConfig(obs_steps=3, obs_stride=4, horizon=8).obs_lags == (8, 4, 0)
    with pytest.raises(HannesError, match="obs_stride"):
        PolicyConfig(obs_stride=0)


def test_checkpoint_round_trip_gives_the_same_actions(tmp_path):
    policy = make_policy()
    save_policy(policy, tmp_path / "ckpt", dataset_fingerprint="abc", extra={"epoch": 3})
    loaded = load_policy(tmp_path / "ckpt")
    obs = observation()
    a = policy.predict(*obs, generator=torch.Generator().manual_seed(11)).chunk
    b = loaded.predict(*obs, generator=torch.Generator().manual_seed(11)).chunk
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    meta = json.loads((tmp_path / "ckpt" / META_FILE).read_text())
    assert [a["name"] for a in meta["actions"]] == ["hand", "wrist_FE", "wrist_PS"]
    assert meta["image"]["stored_shape"] == [96, 128, 3]
    assert meta["dataset_fingerprint"] == "abc" and meta["code_version"]
    assert load_policy(tmp_path / "ckpt" / META_FILE).config == TINY


def test_checkpoint_without_statistics_is_refused(tmp_path):
    save_policy(make_policy(), tmp_path / "ckpt")
    meta_path = tmp_path / "ckpt" / META_FILE
    meta = json.loads(meta_path.read_text())
    del meta["normalizer"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(HannesError, match="no normalizer statistics"):
        load_policy(tmp_path / "ckpt")
    with pytest.raises(HannesError, match="is not a checkpoint"):
        load_policy(tmp_path / "missing")
