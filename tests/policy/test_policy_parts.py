"""The policy's parts: config validation and JSON, normalizer, encoder and U-Net sizes."""

import numpy as np
import pytest
import torch

from hannes_imitation.data.store import DatasetStore
from hannes_imitation.errors import HannesError
from hannes_imitation.policy.config import PRESETS, PolicyConfig, preset
from hannes_imitation.policy.normalizer import RangeNormalizer, fit_normalizer
from hannes_imitation.policy.unet import ConditionalUnet1D
from hannes_imitation.policy.vision import ImageEncoder

from helpers.tiny_store import write_tiny_store


def test_paper_defaults_and_json_round_trip():
    config = PolicyConfig()
    assert (config.obs_steps, config.horizon, config.action_steps) == (2, 8, 4)
    assert config.down_dims == (32, 64) and config.step_embed_dim == 32
    assert config.num_train_timesteps == 10 and config.beta_schedule == "squaredcos_cap_v2"
    assert config.lr == 1e-4 and config.weight_decay == 2e-4 and config.epochs == 100
    assert config.vision_norm == "group" and config.crop_shape is None
    assert config.executed_slice == slice(1, 5)
    for p in PRESETS.values():
        assert PolicyConfig.from_json(p.to_json()) == p


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"horizon": 7}, "divisible by 2"),
        ({"horizon": 4, "action_steps": 4}, "must not exceed horizon"),
        ({"down_dims": (32, 60)}, "n_groups"),
        ({"sampler": "euler"}, "sampler must be one of"),
        ({"num_inference_steps": 5}, "use sampler=ddim"),
        ({"crop_shape": (100, 100)}, "must fit"),
        ({"batch_size": "big"}, "batch_size must be int"),
    ],
)
def test_invalid_configs_are_refused(changes, message):
    with pytest.raises(HannesError, match=message):
        PolicyConfig(**changes)


def test_overrides_parse_json_values():
    config = PolicyConfig().with_overrides(
        ["crop_shape=[84,112]", "sampler=ddim", "num_inference_steps=4", "grad_clip=1", "ema=true"]
    )
    assert config.crop_shape == (84, 112) and config.sampler == "ddim"
    assert config.grad_clip == 1.0 and config.ema is True
    with pytest.raises(HannesError, match="unknown policy config key 'lr_max'"):
        PolicyConfig().with_overrides(["lr_max=1"])
    with pytest.raises(HannesError, match="key=value"):
        PolicyConfig().with_overrides(["lr"])
    with pytest.raises(HannesError, match="unknown preset"):
        preset("gpu-huge")


def test_normalizer_round_trip_and_range():
    values = np.array([[0.0, -30.0, 5.0], [100.0, 30.0, 5.0], [25.0, 0.0, 5.0]])
    norm = RangeNormalizer.fit(values)
    assert norm.constant == (False, False, True)
    x = torch.tensor(values)
    y = norm.normalize(x)
    torch.testing.assert_close(y[:, 0], torch.tensor([-1.0, 1.0, -0.5], dtype=torch.float64))
    assert torch.isfinite(y).all() and (y[:, 2] == 0).all()  # constant dimension -> 0
    torch.testing.assert_close(norm.unnormalize(y), x)
    assert RangeNormalizer.from_dict(norm.to_dict()) == norm


def test_normalizer_is_fitted_on_the_given_episodes_only(tmp_path):
    store = DatasetStore(write_tiny_store(tmp_path / "s.zarr", n_episodes=6))
    fitted = fit_normalizer(store, [0, 2])  # F/E is red / 255 * 100 per episode: 0 and 2
    fe = [store.episode(e, ["ref_move_wrist_FE"])["ref_move_wrist_FE"][0, 0] for e in (0, 2)]
    assert fitted.action.low[1] == pytest.approx(min(fe))
    assert fitted.action.high[1] == pytest.approx(max(fe))
    with pytest.raises(HannesError, match="no training episodes"):
        fit_normalizer(store, [])


def test_sizes_match_the_authors_checkpoint():
    """The parameter counts the authors printed (`validate_policy.ipynb` of
    hsp-iit/HannesImitation): U-Net 965,539, ResNet 11,176,512."""
    unet = ConditionalUnet1D(input_dim=3, global_cond_dim=2 * (512 + 2))
    assert sum(p.numel() for p in unet.parameters()) == 965_539
    for norm in ("group", "batch"):
        encoder = ImageEncoder((96, 128), norm)
        assert sum(p.numel() for p in encoder.parameters()) == 11_176_512
    has_bn = any(isinstance(m, torch.nn.BatchNorm2d) for m in ImageEncoder((96, 128)).modules())
    assert not has_bn


def test_unet_keeps_the_trajectory_shape():
    unet = ConditionalUnet1D(input_dim=3, global_cond_dim=10)
    out = unet(torch.randn(4, 8, 3), torch.tensor([0, 3, 6, 9]), torch.randn(4, 10))
    assert out.shape == (4, 8, 3)


def test_random_crop_only_in_training():
    encoder = ImageEncoder((32, 32), crop_shape=(24, 24))
    images = torch.randint(0, 256, (3, 3, 32, 32), dtype=torch.uint8)
    assert encoder.preprocess(images).shape == (3, 3, 24, 24)
    encoder.eval()
    torch.testing.assert_close(encoder.preprocess(images), encoder.preprocess(images))
    assert encoder(images).shape == (3, 512)


def test_resnet10_is_the_resnet18_with_one_block_per_stage():
    small, full = ImageEncoder((32, 32), backbone="resnet10"), ImageEncoder((32, 32))
    assert [len(s) for s in (small.backbone.layer1, small.backbone.layer4)] == [1, 1]
    assert sum(p.numel() for p in small.parameters()) < 0.5 * sum(
        p.numel() for p in full.parameters()
    )
    assert small(torch.zeros(2, 3, 32, 32, dtype=torch.uint8)).shape == (2, 512)


def test_masked_encoder_inputs_leave_every_path_blind_to_the_encoders():
    """`encoder_inputs=false`: the condition ignores the readings, in eager and in the
    prepacked path alike (both condition through `encoder_affine`)."""
    from hannes_imitation.bench import random_policy
    from hannes_imitation.policy.fast import FastPolicy

    config = PolicyConfig(image_shape=(32, 32), down_dims=(16, 32), encoder_inputs=False)
    policy = random_policy(config)
    images = torch.randint(0, 256, (1, 2, 3, 96, 128), dtype=torch.uint8)
    low, high = torch.zeros(1, 2, 2) + 3000, torch.zeros(1, 2, 2) + 27000
    cond_low = policy.global_condition(images, low)
    torch.testing.assert_close(cond_low, policy.global_condition(images, high))
    fast = FastPolicy(policy, mode="exact", denoiser="torch")
    features = fast.encode(images[0]).unsqueeze(0)
    torch.testing.assert_close(fast.condition(features, high), cond_low, atol=1e-4, rtol=1e-4)


def test_a_masked_hand_encoder_leaves_every_path_blind_to_the_hand_alone():
    """`hand_encoder_input=false`: the hand's reading no longer moves the condition, F/E's
    still does, in eager and in the prepacked path alike."""
    from hannes_imitation.bench import random_policy
    from hannes_imitation.policy.fast import FastPolicy

    config = PolicyConfig(image_shape=(32, 32), down_dims=(16, 32), hand_encoder_input=False)
    policy = random_policy(config)
    images = torch.randint(0, 256, (1, 2, 3, 96, 128), dtype=torch.uint8)
    readings = torch.zeros(1, 2, 2) + 3000
    hand_moved, fe_moved = readings.clone(), readings.clone()
    hand_moved[..., 0], fe_moved[..., 1] = 27000, 27000
    cond = policy.global_condition(images, readings)
    torch.testing.assert_close(policy.global_condition(images, hand_moved), cond)
    assert not torch.allclose(policy.global_condition(images, fe_moved), cond)
    fast = FastPolicy(policy, mode="exact", denoiser="torch")
    features = fast.encode(images[0]).unsqueeze(0)
    torch.testing.assert_close(fast.condition(features, hand_moved), cond, atol=1e-4, rtol=1e-4)


def test_relative_hand_range_is_fitted_on_offsets_from_each_windows_newest_reading(tmp_path):
    from hannes_imitation.data.windows import episode_windows
    from hannes_imitation.policy.normalizer import relative_hand_normalizer

    store = DatasetStore(write_tiny_store(tmp_path / "s.zarr", n_episodes=3))
    absolute = fit_normalizer(store, [0, 1, 2])
    windows = episode_windows(store, [0, 1], obs_steps=2, horizon=8, action_steps=4)
    relative = relative_hand_normalizer(absolute, store, windows, obs_steps=2, horizon=8)
    offsets = []
    for episode, start in windows:
        e = store.episode(int(episode), ["ref_move_hand", "mes_hand"])
        rows = np.clip(start + np.arange(8), 0, len(e["mes_hand"]) - 1)  # edges repeated
        offsets += list(e["ref_move_hand"][rows, 0] - e["mes_hand"][rows[1], 0])
    assert relative.action.low[0] == pytest.approx(min(offsets))
    assert relative.action.high[0] == pytest.approx(max(offsets))
    assert relative.action.low[1:] == absolute.action.low[1:]
    assert relative.encoders == absolute.encoders


def test_relative_hand_actions_are_anchored_on_the_newest_reading_on_every_path():
    """`relative_hand_action`: the same weights and noise give the absolute policy's chunk with
    the newest hand reading added to the hand column alone, kept within the hand's range, eager
    and fast alike; training regresses the recorded actions minus that reading."""
    from dataclasses import replace

    from hannes_imitation.bench import random_policy
    from hannes_imitation.policy.diffusion import DiffusionPolicy
    from hannes_imitation.policy.fast import FastPolicy

    config = PolicyConfig(image_shape=(32, 32), down_dims=(16, 32), relative_hand_action=True)
    relative = random_policy(config)
    absolute = DiffusionPolicy(replace(config, relative_hand_action=False), relative.normalizer)
    absolute.load_state_dict(relative.state_dict())
    absolute.eval()
    images = torch.randint(0, 256, (1, 2, 3, 96, 128), dtype=torch.uint8)
    readings = torch.tensor([[[20.0, 5000.0], [40.0, 5000.0]]])  # the hand in device units
    shift = torch.tensor([40.0, 0.0, 0.0])

    def chunk(model):
        return model.predict(images, readings, generator=torch.Generator().manual_seed(3)).chunk

    reference = chunk(absolute) + shift
    reference[..., 0] = reference[..., 0].clamp(max=100.0)  # within the hand's range
    assert (reference[..., 0] == 100).any() and (reference[..., 0] < 100).any()
    torch.testing.assert_close(chunk(relative), reference)
    for denoiser in ("torch", "native"):
        fast = FastPolicy(relative, mode="exact", denoiser=denoiser)
        torch.testing.assert_close(chunk(fast), reference, atol=1e-2, rtol=1e-4)
    batch = torch.cat((readings, readings + 30))  # the second window reads 70
    actions = torch.rand(2, 8, 3) * 100
    offsets = actions.clone()
    offsets[..., 0] -= batch[:, -1, :1]
    losses = []
    for model, target in ((relative, actions), (absolute, offsets)):
        torch.manual_seed(5)
        losses.append(model.loss(images.expand(2, -1, -1, -1, -1), batch, target))
    torch.testing.assert_close(losses[0], losses[1])
