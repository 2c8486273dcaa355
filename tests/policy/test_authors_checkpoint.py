"""`hannes import-checkpoint`: a checkpoint of the authors' training script, imported without
diffusion_policy and without running pickled code, predicts what the original model predicts.

The test writes such a checkpoint itself: this project's random model (BatchNorm, the authors'
image normalization) is renamed into diffusion_policy's published state-dict names, wrapped in
stand-in classes whose module path is `diffusion_policy.*` (registered in sys.modules only while
saving), and saved the way the authors' train.py saves it."""

from __future__ import annotations

import math
import os
import re
import sys
import types
from collections import OrderedDict
from contextlib import contextmanager

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torchvision = pytest.importorskip("torchvision")
from diffusers import DDPMScheduler  # noqa: E402
from torch import nn  # noqa: E402

from hannes_imitation.cli import main  # noqa: E402
from hannes_imitation.errors import HannesError  # noqa: E402
from hannes_imitation.policy.authors_checkpoint import (  # noqa: E402
    PickledObject,
    import_authors_checkpoint,
    load_authors_checkpoint,
)
from hannes_imitation.policy.checkpoint import load_policy  # noqa: E402
from hannes_imitation.policy.config import PolicyConfig  # noqa: E402
from hannes_imitation.policy.diffusion import DiffusionPolicy  # noqa: E402
from hannes_imitation.policy.normalizer import PolicyNormalizer, RangeNormalizer  # noqa: E402

BACKBONE = "obs_encoder.key_model_map.rgb."
IMAGENET_MEAN, IMAGENET_STD = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]
# Counts the authors printed for their checkpoint (`validate_policy.ipynb` of
# hsp-iit/HannesImitation): ConditionalUnet1D and ResNet-18.
UNET_PARAMETERS, RESNET_PARAMETERS = 965_539, 11_176_512
# A few of diffusion_policy's published names, as they appear in its checkpoints.
PUBLISHED_KEYS = (
    "model.diffusion_step_encoder.1.weight",
    "model.diffusion_step_encoder.3.bias",
    "model.down_modules.0.0.blocks.0.block.0.weight",
    "model.down_modules.0.0.blocks.1.block.1.bias",
    "model.down_modules.0.0.cond_encoder.1.weight",
    "model.down_modules.0.0.residual_conv.weight",
    "model.down_modules.0.2.conv.weight",
    "model.mid_modules.1.cond_encoder.1.bias",
    "model.up_modules.0.0.residual_conv.weight",
    "model.up_modules.0.2.conv.weight",
    "model.final_conv.0.block.0.weight",
    "model.final_conv.1.weight",
    BACKBONE + "conv1.weight",
    BACKBONE + "bn1.running_var",
    BACKBONE + "layer4.1.bn2.weight",
    "normalizer.params_dict.action.scale",
    "normalizer.params_dict.mes_hand.input_stats.max",
    "normalizer.params_dict.image_in_hand.offset",
)


def authors_name(ours: str) -> str:
    """diffusion_policy's name of one of this project's weights (the inverse of the import)."""
    if ours.startswith("vision.backbone."):
        return BACKBONE + ours[len("vision.backbone.") :]
    name = "model." + ours[len("unet.") :]
    name = name.replace("model.step_encoder.", "model.diffusion_step_encoder.")
    name = re.sub(r"^model\.((?:down|up)_modules\.\d+\.2)\.", r"model.\1.conv.", name)
    name = re.sub(r"\.blocks\.(\d)\.(\d)\.", r".blocks.\1.block.\2.", name)
    return re.sub(r"^model\.final_conv\.0\.(\d)\.", r"model.final_conv.0.block.\1.", name)


def authors_limits(low, high) -> dict[str, torch.Tensor]:
    """LinearNormalizer parameters in 'limits' mode, computed as diffusion_policy does."""
    lo, hi = torch.tensor(low, dtype=torch.float32), torch.tensor(high, dtype=torch.float32)
    span = hi - lo
    ignore = span < 1e-4
    span[ignore] = 2.0
    scale = 2.0 / span
    offset = -1.0 - scale * lo
    offset[ignore] = 0.0 - lo[ignore]
    mean, std = (lo + hi) / 2, (hi - lo) / 4
    return {"scale": scale, "offset": offset, "min": lo, "max": hi, "mean": mean, "std": std}


def normalizer_entries(key: str, params: dict) -> dict[str, torch.Tensor]:
    out = {f"normalizer.params_dict.{key}.{n}": params[n] for n in ("scale", "offset")}
    for stat in ("min", "max", "mean", "std"):
        out[f"normalizer.params_dict.{key}.input_stats.{stat}"] = params[stat]
    return out


def source_model() -> DiffusionPolicy:
    torch.manual_seed(3)
    config = PolicyConfig(vision_norm="batch", image_norm="authors")
    normalizer = PolicyNormalizer(
        RangeNormalizer((0.0, 0.0, -30.0), (100.0, 100.0, 30.0)),
        RangeNormalizer((3000.0, 5000.0), (27000.0, 5000.0)),  # the second never moved
    )
    model = DiffusionPolicy(config, normalizer).eval()
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):  # stats away from the defaults
                m.running_mean.normal_(0, 0.2)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0, 0.1)
    return model


def authors_state_dict(model: DiffusionPolicy) -> OrderedDict:
    state = OrderedDict((authors_name(k), v.clone()) for k, v in model.state_dict().items())
    n = model.normalizer
    state.update(normalizer_entries("action", authors_limits(n.action.low, n.action.high)))
    for i, key in enumerate(("mes_hand", "mes_wrist_FE")):
        params = authors_limits(n.encoders.low[i : i + 1], n.encoders.high[i : i + 1])
        state.update(normalizer_entries(key, params))
    image = {"scale": torch.tensor([2.0]), "offset": torch.tensor([-1.0])}
    image.update(min=torch.tensor([0.0]), max=torch.tensor([1.0]), mean=torch.tensor([0.5]))
    image["std"] = torch.tensor([math.sqrt(1 / 12)])
    state.update(normalizer_entries("image_in_hand", image))
    for prefix in ("", "obs_encoder.", "mask_generator."):
        state[prefix + "_dummy_variable"] = torch.zeros(0)
    return state


FAKE_CLASSES = {
    "diffusion_policy.policy.diffusion_unet_image_policy": ["DiffusionUnetImagePolicy"],
    "diffusion_policy.model.vision.multi_image_obs_encoder": ["MultiImageObsEncoder"],
    "diffusion_policy.model.diffusion.conditional_unet1d": ["ConditionalUnet1D"],
    "diffusion_policy.model.diffusion.mask_generator": ["LowdimMaskGenerator"],
    "diffusion_policy.model.common.normalizer": ["LinearNormalizer"],
    "diffusion_policy.model.common.module_attr_mixin": ["Node"],
}


@contextmanager
def fake_diffusion_policy():
    """Stand-in classes under diffusion_policy.*, importable only inside the block."""
    added, classes = [], {}
    for module_name, names in FAKE_CLASSES.items():
        parts = module_name.split(".")
        for i in range(1, len(parts) + 1):
            name = ".".join(parts[:i])
            if name not in sys.modules:
                sys.modules[name] = types.ModuleType(name)
                added.append(name)
        for cls_name in names:
            cls = type(cls_name, (nn.Module,), {"__module__": module_name})
            setattr(sys.modules[module_name], cls_name, cls)
            classes[cls_name] = cls
    try:
        yield classes
    finally:
        for name in added:
            del sys.modules[name]


def module_tree(state: OrderedDict, classes: dict) -> nn.Module:
    """The authors' policy as a module tree whose state_dict() is `state`."""
    root = classes["DiffusionUnetImagePolicy"]()
    special = {
        "model": "ConditionalUnet1D",
        "obs_encoder": "MultiImageObsEncoder",
        "normalizer": "LinearNormalizer",
        "mask_generator": "LowdimMaskGenerator",
    }
    for key, value in state.items():
        *path, leaf = key.split(".")
        node = root
        for depth, part in enumerate(path):
            if part not in node._modules:
                cls = classes[special.get(part, "Node")] if depth == 0 else classes["Node"]
                node.add_module(part, cls())
            node = node._modules[part]
        if leaf.startswith("running_") or leaf == "num_batches_tracked":
            node.register_buffer(leaf, value)
        else:
            node.register_parameter(
                leaf, nn.Parameter(value, requires_grad=value.is_floating_point())
            )
    block = root.model.down_modules._modules["0"]._modules["0"].blocks._modules["0"].block
    norm = nn.GroupNorm(8, 32)
    norm.load_state_dict(block._modules["1"].state_dict())
    block._modules["1"] = norm
    root.obs_encoder.key_shape_map = {"image_in_hand": (3, 96, 128), "mes_hand": (1,)}
    root.obs_encoder.key_shape_map["mes_wrist_FE"] = (1,)
    root.obs_encoder.key_transform_map = nn.ModuleDict(
        {
            "image_in_hand": nn.Sequential(
                nn.Identity(),
                nn.Identity(),
                torchvision.transforms.Normalize(IMAGENET_MEAN, IMAGENET_STD),
            )
        }
    )
    root.horizon, root.n_action_steps, root.n_obs_steps = 8, 4, 2
    root.num_inference_steps, root.obs_as_global_cond, root.kwargs = 10, True, {}
    root.noise_scheduler = DDPMScheduler(
        num_train_timesteps=10,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        prediction_type="epsilon",
    )
    return root


@pytest.fixture(scope="module")
def authors_checkpoint(tmp_path_factory):
    folder = tmp_path_factory.mktemp("authors")
    model = source_model()
    state = authors_state_dict(model)
    with fake_diffusion_policy() as classes:
        policy = module_tree(state, classes)
        assert policy.state_dict().keys() == state.keys()
        optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4, weight_decay=2e-4)
        payload = {
            "policy": policy,
            "policy_state_dict": policy.state_dict(),
            "optimizer": optimizer,
            "noise_scheduler": policy.noise_scheduler,
            "history": {"train_loss": [np.float64(0.5), np.float64(0.0034)]},
        }
        full = folder / "policy_1_4_7_2025_2_19-21_10_9.pth"
        torch.save(payload, full)
        del payload["policy_state_dict"]
        module_only = folder / "module_only.pth"
        torch.save(payload, module_only)
    assert "diffusion_policy" not in sys.modules
    return {"model": model, "state": state, "full": full, "module_only": module_only}


def test_the_authors_layout_has_their_published_names_and_sizes(authors_checkpoint):
    state = authors_checkpoint["state"]
    assert set(PUBLISHED_KEYS) <= set(state)
    unet = sum(v.numel() for k, v in state.items() if k.startswith("model."))
    assert unet == UNET_PARAMETERS
    resnet = {k[len(BACKBONE) :]: v for k, v in state.items() if k.startswith(BACKBONE)}
    counted = [v for k, v in resnet.items() if "running_" not in k and "num_batches" not in k]
    assert sum(v.numel() for v in counted) == RESNET_PARAMETERS
    reference = torchvision.models.resnet18(weights=None)
    reference.fc = nn.Identity()
    reference.load_state_dict(resnet, strict=True)  # torchvision's own names


def test_load_needs_no_diffusion_policy_and_runs_no_pickled_code(authors_checkpoint):
    top = load_authors_checkpoint(authors_checkpoint["full"])
    assert "diffusion_policy" not in sys.modules
    policy = top["policy"]
    assert isinstance(policy, PickledObject)
    assert policy.qualname == (
        "diffusion_policy.policy.diffusion_unet_image_policy.DiffusionUnetImagePolicy"
    )
    assert isinstance(top["optimizer"], PickledObject)
    assert top["noise_scheduler"].pickled_name == "DDPMScheduler"
    assert isinstance(top["policy_state_dict"]["model.final_conv.1.weight"], torch.Tensor)


class _Evil:
    def __init__(self, func, arg):
        self.func, self.arg = func, arg

    def __reduce__(self):
        return (self.func, (self.arg,))


@pytest.mark.parametrize("func", [os.system, eval], ids=["os.system", "builtins.eval"])
def test_the_unpickler_refuses_arbitrary_globals(tmp_path, func):
    marker = tmp_path / "pwned"
    arg = f"touch {marker}" if func is os.system else f"open({str(marker)!r}, 'w')"
    path = tmp_path / "evil.pth"
    torch.save({"policy_state_dict": {}, "history": _Evil(func, arg)}, path)
    with pytest.raises(HannesError, match=r"refusing to load the global (posix|os|builtins)\."):
        load_authors_checkpoint(path)
    assert not marker.exists()
    assert main(["import-checkpoint", str(path), "--out", str(tmp_path / "ckpt")]) == 2
    assert not marker.exists()


def inputs():
    g = torch.Generator().manual_seed(11)
    images = torch.randint(0, 256, (2, 2, 3, 96, 128), generator=g, dtype=torch.uint8)
    encoders = torch.stack(
        [torch.rand(2, 2, generator=g) * 24000 + 3000, torch.full((2, 2), 5000.0)], dim=-1
    )
    return images, encoders


@pytest.mark.parametrize("which", ["full", "module_only"])
def test_imported_policy_returns_the_original_actions(authors_checkpoint, tmp_path, which):
    out = tmp_path / "imported"
    report = import_authors_checkpoint(authors_checkpoint[which], out)
    assert report.weights == ("policy_state_dict" if which == "full" else "policy (pickled module)")
    imported = load_policy(out)
    config = imported.config
    assert (config.vision_norm, config.image_norm, config.n_groups) == ("batch", "authors", 8)
    assert (config.obs_steps, config.horizon, config.action_steps) == (2, 8, 4)
    assert config.down_dims == (32, 64) and config.num_train_timesteps == 10

    source = authors_checkpoint["model"]
    images, encoders = inputs()
    expected = source.predict(images, encoders, generator=torch.Generator().manual_seed(5))
    got = imported.predict(images, encoders, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(got.chunk, expected.chunk)
    torch.testing.assert_close(got.executed, expected.executed)
    assert not torch.allclose(expected.chunk[0], expected.chunk[1])  # inputs matter

    # The image path against torchvision and the authors' normalization, written out here.
    state = authors_checkpoint["state"]
    reference = torchvision.models.resnet18(weights=None)
    reference.fc = nn.Identity()
    reference.load_state_dict({k[len(BACKBONE) :]: v for k, v in state.items() if BACKBONE in k})
    x = images.flatten(0, 1).float() / 255.0
    x = x * state["normalizer.params_dict.image_in_hand.scale"]
    x = x + state["normalizer.params_dict.image_in_hand.offset"]
    mean, std = torch.tensor(IMAGENET_MEAN).view(3, 1, 1), torch.tensor(IMAGENET_STD).view(3, 1, 1)
    with torch.no_grad():
        features = reference.eval()((x - mean) / std)
        torch.testing.assert_close(imported.vision(images.flatten(0, 1)), features)
    # The encoder normalization against the authors' scale and offset.
    for i, key in enumerate(("mes_hand", "mes_wrist_FE")):
        scale = state[f"normalizer.params_dict.{key}.scale"]
        offset = state[f"normalizer.params_dict.{key}.offset"]
        torch.testing.assert_close(
            imported.normalizer.encoders.normalize(encoders)[..., i],
            encoders[..., i] * scale + offset,
        )


def test_cli_imports_and_reports_unusable_files(authors_checkpoint, tmp_path, capsys):
    out = tmp_path / "ckpt"
    assert main(["import-checkpoint", str(authors_checkpoint["full"]), "--out", str(out)]) == 0
    assert "weights from policy_state_dict" in capsys.readouterr().out
    assert load_policy(out).config.image_norm == "authors"
    again = ["import-checkpoint", str(authors_checkpoint["full"]), "--out", str(out)]
    assert main(again) == 2  # an existing checkpoint is replaced only on purpose
    assert main([*again, "--overwrite", "--image-norm", "imagenet"]) == 0
    assert load_policy(out).config.image_norm == "imagenet"

    bad = tmp_path / "not_a_checkpoint.pth"
    bad.write_bytes(b"not a zip")
    assert main(["import-checkpoint", str(bad), "--out", str(tmp_path / "x")]) == 2
    weights_only = tmp_path / "weights_only.pth"
    state = dict(authors_checkpoint["state"])
    del state["model.final_conv.1.weight"]
    torch.save({"policy_state_dict": state}, weights_only)
    assert main(["import-checkpoint", str(weights_only), "--out", str(tmp_path / "y")]) == 2
    assert "final_conv.1.weight" in capsys.readouterr().err
