"""Checkpoints trained with the authors' code, turned into this project's checkpoints.

The authors' training script saves one ``torch.save`` dict holding the whole pickled
``DiffusionUnetImagePolicy`` of diffusion_policy, its ``policy_state_dict``, the optimizer and
the noise scheduler as pickled objects, and a history (their `scripts/train.py`,
hsp-iit/HannesImitation). Loading that normally needs diffusion_policy importable and runs
whatever the pickle names. Here it is read with a restricted unpickler (`restricted_pickle`)
instead: tensors are rebuilt by torch's own functions, plain containers are allowed, and every
class of the training stack
(diffusion_policy, diffusers, torch.nn, torchvision, einops, ...) becomes an inert
`PickledObject` that only records its state; any other global (``os.system``,
``builtins.eval``, ...) stops the load. Nothing from the file is executed.

The weights (``policy_state_dict``; diffusion_policy workspace checkpoints'
``state_dicts/ema_model`` or ``model`` also work) are renamed onto `DiffusionPolicy`:
``obs_encoder.key_model_map.rgb.*`` (the shared ResNet-18) -> ``vision.backbone.*``, the
ConditionalUnet1D ``model.*`` -> ``unet.*`` (their Conv1dBlock's ``block.`` level and the
Down/Upsample1d ``conv.`` level dropped, ``diffusion_step_encoder`` -> ``step_encoder``). The
LinearNormalizer's ``params_dict.<key>.scale/offset`` become the range normalizers of the
checkpoint's JSON. The architecture is read off the weight shapes, horizons and scheduler
settings off the pickled policy; BatchNorm is kept where the checkpoint has it (theirs does) and
their image normalization ([-1, 1], then ImageNet) is reproduced with ``image_norm="authors"``.
"""

from __future__ import annotations

import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..data.schema import ENCODER_KEYS
from ..device import DOFS
from ..errors import HannesError
from .config import IMAGE_NORMS, PolicyConfig
from .restricted_pickle import PickledObject, restricted_pickle_module

IMAGE_KEY = "image_in_hand"  # the authors' rgb observation key
ACTION_KEY = "action"
BACKBONE_PREFIXES = (
    "obs_encoder.key_model_map.rgb.",  # share_rgb_model=True, as the authors trained
    f"obs_encoder.key_model_map.{IMAGE_KEY}.",  # one ResNet per camera key
    f"obs_encoder.obs_nets.{IMAGE_KEY}.",
)
IGNORED = re.compile(r"(^|\.)_dummy_variable$|^normalizer\.")
# diffusers' defaults for the scheduler options this project does not set (see make_scheduler).
SCHEDULER_DEFAULTS = {
    "variance_type": "fixed_small",
    "clip_sample_range": 1.0,
    "thresholding": False,
    "steps_offset": 0,
    "timestep_spacing": "leading",
    "rescale_betas_zero_snr": False,
    "trained_betas": None,
}
LINEAR_BETAS = {"beta_start": 0.0001, "beta_end": 0.02}


def load_authors_checkpoint(path: str | Path) -> Any:
    """The checkpoint's top-level object, unpickled without running any of its code."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise HannesError(f"{path} not found")
    try:
        return torch.load(
            str(path),
            map_location="cpu",
            pickle_module=restricted_pickle_module(),
            weights_only=False,
        )
    except pickle.UnpicklingError as exc:
        raise HannesError(f"{path}: {exc}") from exc
    except (
        RuntimeError,
        EOFError,
        OSError,
        ValueError,
        KeyError,
        AttributeError,
        TypeError,
        IndexError,
    ) as exc:
        raise HannesError(f"{path} is not a readable torch checkpoint: {exc}") from exc


# ------------------------------------------------------------------------------- weight mapping


def authors_to_ours(key: str) -> str | None:
    """This project's state-dict name of one of the authors' weights (None: not a model
    weight, e.g. the normalizer or diffusion_policy's `_dummy_variable`)."""
    if IGNORED.search(key):
        return None
    for prefix in BACKBONE_PREFIXES:
        if key.startswith(prefix):
            return "vision.backbone." + key[len(prefix) :]
    if key.startswith("model."):
        name = "unet." + key[len("model.") :]
        name = name.replace("unet.diffusion_step_encoder.", "unet.step_encoder.")
        name = re.sub(r"\.block\.(\d+)\.", r".\1.", name)  # Conv1dBlock.block
        name = re.sub(r"^(unet\.(?:down|up)_modules\.\d+\.2)\.conv\.", r"\1.", name)
        return name
    return key  # unknown: reported as unexpected


def _state_dict_of(top: Any) -> tuple[dict, str]:
    """The weights of a checkpoint and where they were found."""
    import torch

    def tensors(d) -> dict | None:
        if isinstance(d, dict) and d and all(isinstance(v, torch.Tensor) for v in d.values()):
            return dict(d)
        return None

    if isinstance(top, dict):
        for key in ("policy_state_dict", "state_dict", "model_state_dict"):
            found = tensors(top.get(key))
            if found:
                return found, key
        dicts = top.get("state_dicts")
        if isinstance(dicts, dict):
            for key in ("ema_model", "model"):
                found = tensors(dicts.get(key))
                if found:
                    return found, f"state_dicts/{key}"
        policy = top.get("policy")
        if isinstance(policy, PickledObject):
            found = _module_tensors(policy)
            if found:
                return found, "policy (pickled module)"
        found = tensors(top)
        if found:
            return found, "top-level state dict"
    raise HannesError(
        "no weights found: expected a dict with policy_state_dict (the authors' train.py), "
        "state_dicts/model (a diffusion_policy workspace) or a pickled policy"
    )


def _module_tensors(module: PickledObject, prefix: str = "") -> dict:
    """A state dict rebuilt from a pickled module tree (parameters and persistent buffers)."""
    import torch

    out = {}
    attrs = module.attrs
    skipped = set(attrs.get("_non_persistent_buffers_set") or ())
    for group in ("_parameters", "_buffers"):
        for name, value in (attrs.get(group) or {}).items():
            if isinstance(value, torch.Tensor) and name not in skipped:
                out[prefix + name] = value
    for name, child in (attrs.get("_modules") or {}).items():
        if isinstance(child, PickledObject):
            out.update(_module_tensors(child, f"{prefix}{name}."))
    return out


# ----------------------------------------------------------------------------------- normalizer


def _linear_params(state: dict, key: str) -> tuple[list[float], list[float]] | None:
    """(low, high) of one LinearNormalizer entry: the inputs that map to -1 and +1."""
    scale = state.get(f"normalizer.params_dict.{key}.scale")
    offset = state.get(f"normalizer.params_dict.{key}.offset")
    if scale is None or offset is None:
        return None
    scale, offset = scale.double().flatten(), offset.double().flatten()
    if scale.shape != offset.shape or not bool((scale > 0).all()):
        raise HannesError(f"normalizer entry {key!r} needs a positive scale per dimension")
    low, high = (-1.0 - offset) / scale, (1.0 - offset) / scale
    # Prefer the recorded data range when it is what the scale and offset came from (limits
    # mode): the JSON then shows the data's own min and max.
    lo = state.get(f"normalizer.params_dict.{key}.input_stats.min")
    hi = state.get(f"normalizer.params_dict.{key}.input_stats.max")
    if lo is not None and hi is not None and lo.numel() == scale.numel():
        lo, hi = lo.double().flatten(), hi.double().flatten()
        moving = (hi - lo) >= 1e-4
        if (
            bool(moving.all())
            and _close(2.0 / (hi - lo), scale)
            and _close(-1 - lo * scale, offset)
        ):
            return lo.tolist(), hi.tolist()
    return low.tolist(), high.tolist()


def _close(a, b) -> bool:
    import torch

    return bool(torch.allclose(a, b, rtol=1e-5, atol=1e-6))


def _normalizer(state: dict):
    from .normalizer import PolicyNormalizer, RangeNormalizer

    action = _linear_params(state, ACTION_KEY)
    if action is None:
        raise HannesError("the checkpoint has no action normalizer (normalizer.params_dict.action)")
    if len(action[0]) != len(DOFS):
        raise HannesError(
            f"the checkpoint's actions have {len(action[0])} dimensions; this project's have "
            f"{len(DOFS)} ({', '.join(d.name for d in DOFS)})"
        )
    keys = sorted(
        {
            m.group(1)
            for k in state
            if (m := re.match(r"normalizer\.params_dict\.([^.]+)\.scale$", k))
        }
        - {ACTION_KEY, IMAGE_KEY}
    )
    if keys != sorted(ENCODER_KEYS):
        raise HannesError(
            f"the checkpoint observes {', '.join(keys) or 'no low-dimensional keys'}; this "
            f"project's policy observes {', '.join(ENCODER_KEYS)}"
        )
    lows, highs = [], []
    for key in ENCODER_KEYS:  # the obs encoder concatenates sorted keys; ENCODER_KEYS is sorted
        low, high = _linear_params(state, key)
        if len(low) != 1:
            raise HannesError(f"normalizer entry {key!r} must be one-dimensional")
        lows += low
        highs += high
    return PolicyNormalizer(RangeNormalizer(*map(tuple, action)), RangeNormalizer(lows, highs))


def _image_norm(state: dict) -> str | None:
    """'authors' if images were mapped [0, 1] -> [-1, 1] before the encoder, 'imagenet' if not
    touched, None if the checkpoint does not say."""
    import torch

    scale = state.get(f"normalizer.params_dict.{IMAGE_KEY}.scale")
    offset = state.get(f"normalizer.params_dict.{IMAGE_KEY}.offset")
    if scale is None or offset is None:
        return None
    scale, offset = scale.double().flatten(), offset.double().flatten()
    if _close(scale, torch.full_like(scale, 2.0)) and _close(offset, torch.full_like(offset, -1.0)):
        return "authors"
    if _close(scale, torch.ones_like(scale)) and _close(offset, torch.zeros_like(offset)):
        return "imagenet"
    raise HannesError(
        f"the checkpoint normalizes images with scale {scale.tolist()} and offset "
        f"{offset.tolist()}; only [0, 1] -> [-1, 1] (the authors') or none is supported"
    )


# ------------------------------------------------------------------------------ configuration


@dataclass
class ImportReport:
    path: Path
    weights: str
    config: dict
    notes: list[str] = field(default_factory=list)

    def line(self) -> str:
        c = self.config
        text = (
            f"wrote {self.path}: weights from {self.weights}; vision {c['vision_norm']}norm, "
            f"image_norm {c['image_norm']}, down_dims {list(c['down_dims'])}, To {c['obs_steps']}, "
            f"Tp {c['horizon']}, Ta {c['action_steps']}, {c['num_train_timesteps']} diffusion steps"
        )
        return text + "".join(f"\nnote: {n}" for n in self.notes)


def _shape(state: dict, key: str, notes_key: str = "") -> tuple[int, ...]:
    value = state.get(key)
    if value is None:
        raise HannesError(f"the checkpoint lacks {key}{notes_key}: not a ConditionalUnet1D policy")
    return tuple(value.shape)


def _architecture(state: dict) -> dict[str, Any]:
    """Denoiser sizes and vision variant, read off the weight shapes."""
    down_dims, i = [], 0
    while f"model.down_modules.{i}.0.blocks.0.block.0.weight" in state:
        down_dims.append(_shape(state, f"model.down_modules.{i}.0.blocks.0.block.0.weight")[0])
        i += 1
    if not down_dims:
        raise HannesError(
            "the checkpoint has no model.down_modules.*: not diffusion_policy's "
            "ConditionalUnet1D (DiffusionUnetImagePolicy)"
        )
    if any(k.startswith("model.local_cond_encoder.") for k in state):
        raise HannesError("the checkpoint's U-Net has a local condition, which is not supported")
    first = _shape(state, "model.down_modules.0.0.blocks.0.block.0.weight")
    input_dim = _shape(state, "model.final_conv.1.weight")[0]
    if first[1] != len(DOFS) or input_dim != len(DOFS):
        raise HannesError(
            f"the checkpoint's U-Net denoises {first[1]}-d trajectories (observations as global "
            f"condition expected, {len(DOFS)}-d actions)"
        )
    step_embed = _shape(state, "model.diffusion_step_encoder.1.weight")[1]
    cond_out, cond_dim = _shape(state, "model.down_modules.0.0.cond_encoder.1.weight")
    backbone = next((p for p in BACKBONE_PREFIXES if f"{p}conv1.weight" in state), None)
    if backbone is None:
        raise HannesError(
            "the checkpoint has no ResNet image encoder under "
            + " or ".join(f"{p}*" for p in BACKBONE_PREFIXES)
        )
    from .vision import FEATURE_DIM

    per_step = FEATURE_DIM + len(ENCODER_KEYS)
    global_dim = cond_dim - step_embed
    if global_dim <= 0 or global_dim % per_step:
        raise HannesError(
            f"the checkpoint's global condition has {global_dim} dims, not a multiple of "
            f"{per_step} (512 image features + {len(ENCODER_KEYS)} encoders per step)"
        )
    return {
        "down_dims": tuple(down_dims),
        "kernel_size": first[2],
        "step_embed_dim": step_embed,
        "cond_predict_scale": cond_out == 2 * down_dims[0],
        "obs_steps": global_dim // per_step,
        "vision_norm": "batch" if f"{backbone}bn1.running_mean" in state else "group",
    }


def _pickled_settings(top: Any, notes: list[str]) -> dict[str, Any]:
    """Horizons, groups, crop and scheduler settings from the pickled policy, where present."""
    policy = top.get("policy") if isinstance(top, dict) else None
    settings: dict[str, Any] = {}
    if not isinstance(policy, PickledObject):
        notes.append(
            "no pickled policy in the checkpoint: horizons, GroupNorm groups and diffusion "
            "settings are this project's defaults (override with --set)"
        )
        scheduler = top.get("noise_scheduler") if isinstance(top, dict) else None
    else:
        a = policy.attrs
        if a.get("obs_as_global_cond") is False:
            raise HannesError("the policy conditions by inpainting (obs_as_global_cond=False)")
        for ours, theirs in (("horizon", "horizon"), ("action_steps", "n_action_steps")):
            if isinstance(a.get(theirs), int):
                settings[ours] = a[theirs]
        if isinstance(a.get("num_inference_steps"), int):
            settings["num_inference_steps"] = a["num_inference_steps"]
        if a.get("kwargs"):
            notes.append(f"scheduler.step keyword arguments {a['kwargs']!r} are not reproduced")
        scheduler = policy.child("noise_scheduler") or top.get("noise_scheduler")
        block = _walk(policy, "model", "down_modules", "0", "0", "blocks", "0", "block", "1")
        if isinstance(block, PickledObject) and isinstance(block.attrs.get("num_groups"), int):
            settings["n_groups"] = block.attrs["num_groups"]
        settings.update(_encoder_settings(policy.child("obs_encoder"), notes))
    if isinstance(scheduler, PickledObject):
        settings.update(_scheduler_settings(scheduler))
    return settings


def _walk(obj, *names):
    for name in names:
        if not isinstance(obj, PickledObject):
            return None
        obj = obj.child(name)
    return obj


def _encoder_settings(encoder, notes: list[str]) -> dict[str, Any]:
    if not isinstance(encoder, PickledObject):
        return {}
    settings: dict[str, Any] = {}
    shapes = encoder.attrs.get("key_shape_map") or {}
    shape = shapes.get(IMAGE_KEY)
    if isinstance(shape, (tuple, list)) and len(shape) == 3:
        settings["image_shape"] = (int(shape[1]), int(shape[2]))
    transform = _walk(encoder, "key_transform_map", IMAGE_KEY)
    steps = list((transform.attrs.get("_modules") or {}).values()) if transform else []
    names = [s.pickled_name for s in steps if isinstance(s, PickledObject)]
    for step in steps:
        if not isinstance(step, PickledObject):
            continue
        if step.pickled_name == "Resize":
            size = step.attrs.get("size")
            if isinstance(size, (tuple, list)) and len(size) == 2:
                settings["image_shape"] = (int(size[0]), int(size[1]))
                notes.append(
                    "the encoder resized images bilinearly; this project resizes by area, so "
                    "actions differ slightly"
                )
        elif step.pickled_name == "CropRandomizer":
            h, w = step.attrs.get("crop_height"), step.attrs.get("crop_width")
            if isinstance(h, int) and isinstance(w, int):
                settings["crop_shape"] = (h, w)
    if transform is not None and "Normalize" not in names:
        raise HannesError(
            "the encoder does not ImageNet-normalize images (imagenet_norm=False); "
            "this project's encoder always does"
        )
    return settings


def _scheduler_settings(scheduler: PickledObject) -> dict[str, Any]:
    config = scheduler.attrs.get("_internal_dict")
    if isinstance(config, PickledObject):
        config = config.items
    if not isinstance(config, dict):
        return {}
    kind = scheduler.pickled_name
    if kind not in ("DDPMScheduler", "DDIMScheduler"):
        raise HannesError(f"noise scheduler {kind} is not supported (DDPM or DDIM)")
    bad = [
        f"{k}={config[k]!r}"
        for k, default in SCHEDULER_DEFAULTS.items()
        if k in config
        and config[k] != default
        and not (kind == "DDIMScheduler" and k == "variance_type")
    ]
    if config.get("beta_schedule") == "linear":
        bad += [f"{k}={config[k]!r}" for k, v in LINEAR_BETAS.items() if config.get(k, v) != v]
    if bad:
        raise HannesError("unsupported noise scheduler settings: " + ", ".join(bad))
    settings = {"sampler": "ddim" if kind == "DDIMScheduler" else "ddpm"}
    for key in ("num_train_timesteps", "beta_schedule", "clip_sample", "prediction_type"):
        if key in config:
            settings[key] = config[key]
    return settings


def import_authors_checkpoint(
    src: str | Path,
    out: str | Path,
    *,
    image_norm: str | None = None,
    overrides: list[str] | None = None,
    overwrite: bool = False,
) -> ImportReport:
    """Read a checkpoint of the authors' training script and write this project's checkpoint.

    `image_norm` forces the image normalization (default: what the checkpoint's normalizer
    says, the authors' when it says nothing); `overrides` are `key=value` config settings for
    what a checkpoint without a pickled policy cannot tell (horizons, groups)."""
    from .checkpoint import save_policy
    from .diffusion import DiffusionPolicy

    if image_norm is not None and image_norm not in IMAGE_NORMS:
        raise HannesError(f"image_norm must be one of {', '.join(IMAGE_NORMS)}")
    src, out = Path(src), Path(out)
    if out.exists() and not overwrite:
        raise HannesError(f"{out} already exists; choose a new path or pass --overwrite")
    top = load_authors_checkpoint(src)
    state, where = _state_dict_of(top)
    notes: list[str] = []
    values = PolicyConfig().to_dict()
    values.update(_architecture(state))
    settings = _pickled_settings(top, notes)
    values.update(settings)
    if "num_inference_steps" not in settings:
        values["num_inference_steps"] = values["num_train_timesteps"]
    found = _image_norm(state)
    values["image_norm"] = image_norm or found or "authors"
    if found is None and image_norm is None:
        notes.append("the checkpoint has no image normalizer: assuming the authors' [-1, 1]")
    if values.get("n_groups", 8) != 8:
        raise HannesError(
            f"the U-Net uses {values['n_groups']} GroupNorm groups; diffusion_policy's final "
            "block always uses 8, which only this project's n_groups=8 reproduces"
        )
    config = PolicyConfig.from_dict(values).with_overrides(overrides or [])
    policy = DiffusionPolicy(config, _normalizer(state))
    mapped = {}
    for key, value in state.items():
        name = authors_to_ours(key)
        if name is not None:
            mapped[name] = value
    _check_keys(policy, mapped)
    policy.load_state_dict(mapped, strict=True)
    extra = {
        "imported_from": {
            "path": str(src),
            "format": "diffusion_policy DiffusionUnetImagePolicy (authors' train.py)",
            "weights": where,
            "notes": notes,
        }
    }
    history = top.get("history") if isinstance(top, dict) else None
    if isinstance(history, dict):
        extra["imported_from"]["history_keys"] = sorted(map(str, history))
    path = save_policy(policy.eval(), out, extra=extra)
    return ImportReport(path, where, config.to_dict(), notes)


def _check_keys(policy, mapped: dict) -> None:
    expected = policy.state_dict()
    missing = sorted(set(expected) - set(mapped))
    unexpected = sorted(set(mapped) - set(expected))
    wrong = [
        f"{k} {tuple(mapped[k].shape)} vs {tuple(v.shape)}"
        for k, v in expected.items()
        if k in mapped and tuple(mapped[k].shape) != tuple(v.shape)
    ]
    problems = []
    for title, items in (("missing", missing), ("unexpected", unexpected), ("shape", wrong)):
        if items:
            shown = ", ".join(items[:4]) + (f" and {len(items) - 4} more" if len(items) > 4 else "")
            problems.append(f"{title}: {shown}")
    if problems:
        raise HannesError("the checkpoint's weights do not fit the model: " + "; ".join(problems))
