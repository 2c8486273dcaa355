"""Policy checkpoints: a folder with safetensors weights and one JSON file, no pickle.

The JSON holds everything needed to rebuild and use the model without the training run: the
config, the normalizer statistics, the action order and units, the image size, the dataset's
fingerprint and the code version. Checkpoints written without normalizer statistics (or by
another tool) are refused: their actions would be in the wrong units.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from safetensors import SafetensorError
from safetensors.torch import load_model, save_model

from .. import __version__
from ..device import CAMERA, DOFS, ENCODED_DOFS
from ..errors import HannesError
from ..folders import write_folder_atomically
from ..provenance import git_commit
from .config import PolicyConfig
from .diffusion import DiffusionPolicy
from .normalizer import PolicyNormalizer

WEIGHTS_FILE = "model.safetensors"
META_FILE = "policy.json"
FORMAT = "hannes-imitation-policy"
FORMAT_VERSION = 1


def policy_metadata(
    policy: DiffusionPolicy, dataset_fingerprint: str | None, extra: dict | None
) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": policy.config.to_dict(),
        "normalizer": policy.normalizer.to_dict(),
        "actions": [
            {
                "name": d.name,
                "label": d.label,
                "unit": d.unit,
                "low": d.low,
                "high": d.high,
                "control": d.control.value,
            }
            for d in DOFS
        ],
        "encoders": [d.encoder_key for d in ENCODED_DOFS],
        "image": {
            "stored_shape": list(CAMERA.policy_shape),
            "model_shape": list(policy.config.image_shape),
            "channel_order": CAMERA.policy_channel_order.value,
        },
        "dataset_fingerprint": dataset_fingerprint,
        "code_version": __version__,
        "git_commit": git_commit(),
        "extra": extra or {},
    }


def save_policy(
    policy: DiffusionPolicy,
    path: str | Path,
    dataset_fingerprint: str | None = None,
    extra: dict | None = None,
) -> Path:
    """Write (or replace) a checkpoint folder; readers see the old or the new one, whole."""
    meta = policy_metadata(policy, dataset_fingerprint, extra)

    with write_folder_atomically(path) as folder:
        save_model(policy, str(folder / WEIGHTS_FILE))
        (folder / META_FILE).write_text(json.dumps(meta, indent=2))
    return Path(path)


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The checkpoint's JSON, checked to be ours and to carry normalizer statistics."""
    folder = checkpoint_folder(path)
    try:
        meta = json.loads((folder / META_FILE).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise HannesError(f"{folder / META_FILE} cannot be read: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise HannesError(f"{folder} is not a hannes-imitation policy checkpoint")
    if meta.get("format_version") != FORMAT_VERSION:
        raise HannesError(
            f"{folder} has checkpoint format {meta.get('format_version')!r}; "
            f"this version reads {FORMAT_VERSION}"
        )
    if not meta.get("normalizer"):
        raise HannesError(
            f"{folder} has no normalizer statistics: its actions cannot be mapped back to "
            "device units, so it is refused (retrain, or write it with hannes train)"
        )
    return meta


def checkpoint_folder(path: str | Path) -> Path:
    """Accept the folder or either of its two files."""
    path = Path(path)
    folder = path.parent if path.name in (WEIGHTS_FILE, META_FILE) else path
    if not (folder / META_FILE).is_file() or not (folder / WEIGHTS_FILE).is_file():
        raise HannesError(f"{path} is not a checkpoint: need {META_FILE} and {WEIGHTS_FILE}")
    return folder


def load_policy(path: str | Path, device: str = "cpu") -> DiffusionPolicy:
    """Rebuild a policy from a checkpoint, in eval mode, on `device`."""
    meta = read_metadata(path)
    folder = checkpoint_folder(path)
    config = PolicyConfig.from_dict(meta["config"])
    policy = DiffusionPolicy(config, PolicyNormalizer.from_dict(meta["normalizer"]))
    load_weights(policy, folder, device)
    return policy.to(device).eval()


def load_weights(policy: DiffusionPolicy, path: str | Path, device: str = "cpu") -> None:
    """Put a checkpoint's weights into `policy`, whose config must build the same network."""
    weights = checkpoint_folder(path) / WEIGHTS_FILE
    try:
        load_model(policy, str(weights), strict=True, device=str(device))
    except (SafetensorError, RuntimeError, OSError) as exc:
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise HannesError(f"{weights} does not fit this network: {first_line}") from exc
