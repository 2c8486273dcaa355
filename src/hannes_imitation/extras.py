"""The package's optional parts (pyproject's extras): the modules each needs, and a clear message
instead of an ImportError where one of them is missing."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable

from .errors import HannesError

#: The modules a command of each extra imports, and how to install them.
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "policy": ("torch", "torchvision", "diffusers", "safetensors", "tensorboard", "accelerate"),
    "interop": ("pyarrow", "av"),
}
INSTALL: dict[str, str] = {
    "policy": "run scripts/setup.sh, or pip install torch torchvision, then -e '.[policy]'",
    "interop": "pip install -e '.[interop]' (or pip install pyarrow av)",
}


def missing_modules(modules: Iterable[str]) -> list[str]:
    """Those of `modules` that are not installed (found without importing them)."""
    return [m for m in modules if importlib.util.find_spec(m) is None]


def require_extra(extra: str, command: str) -> None:
    """Fail with how to install `extra` when `hannes COMMAND` would miss one of its modules."""
    missing = missing_modules(EXTRA_MODULES[extra])
    if missing:
        raise HannesError(
            f"hannes {command} needs the {extra} extra ({', '.join(missing)} missing): "
            + INSTALL[extra]
        )
