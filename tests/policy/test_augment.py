"""Colour jitter: torchvision's operations with one draw per sample, shared by its frames."""

import pytest
import torch
from torchvision.transforms.v2 import functional as TF

from hannes_imitation.errors import HannesError
from hannes_imitation.policy.augment import ColourJitter, hue_rotation
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.diffusion import DiffusionPolicy
from hannes_imitation.policy.normalizer import PolicyNormalizer, RangeNormalizer


def frames(batch=4, seed=0):
    return torch.rand(batch, 2, 3, 12, 16, generator=torch.Generator().manual_seed(seed))


def test_brightness_contrast_and_saturation_are_torchvisions_with_one_draw_per_sample():
    x = frames()
    jitter = ColourJitter(0.4, 0.0).train()
    torch.manual_seed(3)
    out = jitter(x)
    torch.manual_seed(3)
    factors = 1 + 0.4 * (torch.rand(len(x), 3) * 2 - 1)
    for sample, (b, c, s) in zip(range(len(x)), factors.tolist(), strict=True):
        ref = TF.adjust_saturation(TF.adjust_contrast(TF.adjust_brightness(x[sample], b), c), s)
        torch.testing.assert_close(out[sample], ref, atol=1e-4, rtol=0)


def test_the_frames_of_a_sample_share_the_draw_and_samples_differ():
    one = frames(batch=1)[:, :1]
    x = one.expand(6, 2, 3, 12, 16).contiguous()  # six samples of two identical frames
    out = ColourJitter(0.3, 0.2).train()(x)
    torch.testing.assert_close(out[:, 0], out[:, 1])
    assert (out[0] - out[1]).abs().max() > 1e-3
    assert out.min() >= 0 and out.max() <= 1


def test_hue_turns_colours_about_the_grey_axis():
    third = hue_rotation(torch.tensor([1 / 3]))[0]
    red_to_green = torch.tensor([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    torch.testing.assert_close(third, red_to_green, atol=1e-6, rtol=0)
    turns = hue_rotation(torch.rand(5) - 0.5)
    grey = torch.full((3,), 0.4)
    torch.testing.assert_close(turns @ grey, grey.expand(5, 3))  # greys keep their value
    torch.testing.assert_close(turns @ turns.transpose(1, 2), torch.eye(3).expand(5, 3, 3))


def test_eval_mode_and_zero_strength_leave_images_alone():
    x = frames()
    assert ColourJitter(0.5, 0.1).eval()(x) is x
    assert ColourJitter(0.0, 0.0).train()(x) is x


def test_the_policy_jitters_only_in_training_and_the_config_bounds_it():
    normalizer = PolicyNormalizer(
        action=RangeNormalizer((0.0, 0.0, -30.0), (100.0, 100.0, 30.0)),
        encoders=RangeNormalizer((3000.0, 3000.0), (27000.0, 27000.0)),
    )
    policy = DiffusionPolicy(
        PolicyConfig(image_shape=(32, 32), colour_jitter=0.3, hue_jitter=0.1), normalizer
    )
    seen = []
    policy.vision.register_forward_hook(lambda m, args, out: seen.append(args[0].dtype))
    images = torch.randint(0, 256, (2, 2, 3, 32, 32), dtype=torch.uint8)
    encoders = torch.full((2, 2, 2), 15000.0)
    actions = torch.zeros(2, 8, 3)
    assert torch.isfinite(policy.train().loss(images, encoders, actions))
    policy.eval().loss(images, encoders, actions)
    assert seen == [torch.float32, torch.uint8]  # jittered floats in training only
    with pytest.raises(HannesError, match="hue_jitter"):
        PolicyConfig(hue_jitter=0.6)
    with pytest.raises(HannesError, match="colour_jitter"):
        PolicyConfig(colour_jitter=-0.1)
