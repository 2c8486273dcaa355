"""A restricted unpickler for checkpoints of other training stacks: nothing in the file runs.

Tensors are rebuilt by torch's own functions and plain containers are allowed; every class of a
module root in STUB_ROOTS (diffusion_policy, diffusers, torch.nn, torchvision, einops, ...)
becomes an inert `PickledObject` that only records its state; any other global
(``os.system``, ``builtins.eval``, ...) stops the load. `restricted_pickle_module()` is what
``torch.load(pickle_module=...)`` takes (`authors_checkpoint.load_authors_checkpoint`).
"""

from __future__ import annotations

import _compat_pickle
import collections
import importlib
import io
import pickle
import types
from typing import Any

#: Module roots whose classes become inert `PickledObject`s instead of being imported.
STUB_ROOTS = frozenset(
    {
        "diffusion_policy",
        "diffusers",
        "torch",
        "torchvision",
        "einops",
        "robomimic",
        "omegaconf",
        "hydra",
        "numpy",
        "functools",
        "__main__",
    }
)


class PickledObject:
    """An object of a class that was not imported: its class name, constructor arguments,
    pickled state and any items or list entries, nothing else."""

    pickled_module = ""
    pickled_name = ""

    def __new__(cls, *args, **kwargs):
        obj = super().__new__(cls)
        obj.__dict__.update(
            pickled_args=args, pickled_kwargs=kwargs, pickled_state=None, items={}, entries=[]
        )
        return obj

    def __init__(self, *args, **kwargs):
        pass  # __new__ recorded the arguments

    def __setstate__(self, state):
        self.__dict__["pickled_state"] = state

    def __setitem__(self, key, value):
        self.items[key] = value

    def append(self, value):
        self.entries.append(value)

    def extend(self, values):
        self.entries.extend(values)

    @property
    def qualname(self) -> str:
        return f"{self.pickled_module}.{self.pickled_name}"

    @property
    def attrs(self) -> dict:
        """The object's attributes (its pickled __dict__, slots state merged in)."""
        state = self.pickled_state
        if isinstance(state, tuple) and len(state) == 2:
            merged = dict(state[0] or {})
            merged.update(state[1] or {})
            return merged
        return state if isinstance(state, dict) else {}

    def child(self, name: str):
        """A submodule (torch Module's `_modules`) or attribute."""
        modules = self.attrs.get("_modules") or {}
        return modules[name] if name in modules else self.attrs.get(name)

    def __repr__(self) -> str:
        return f"<pickled {self.qualname}>"


_stub_classes: dict[tuple[str, str], type] = {}


def _stub_class(module: str, name: str) -> type:
    key = (module, name)
    if key not in _stub_classes:
        _stub_classes[key] = type(
            name, (PickledObject,), {"pickled_module": module, "pickled_name": name}
        )
    return _stub_classes[key]


def _safe_globals() -> dict[str, Any]:
    import numpy as np
    import torch

    def rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks, metadata=None):
        return torch._utils._rebuild_tensor_v2(
            storage, offset, size, stride, requires_grad, collections.OrderedDict(), metadata
        )

    def rebuild_parameter(data, requires_grad, *_hooks_and_state):
        return torch.nn.Parameter(data, requires_grad=requires_grad)

    def rebuild_from_type_v2(func, new_type, args, _state):
        if func not in rebuilders:
            raise pickle.UnpicklingError(f"refusing tensor rebuild function {func!r}")
        tensor = func(*args)
        return torch.nn.Parameter(tensor) if new_type is torch.nn.Parameter else tensor

    def reconstructor(cls, base, state):  # copyreg._reconstructor, protocols 0 and 1
        if isinstance(cls, type) and issubclass(cls, PickledObject):
            return cls.__new__(cls)
        if base is object and cls in safe_types:
            return cls.__new__(cls)
        raise pickle.UnpicklingError(f"refusing to reconstruct {cls!r}")

    def encode(text, encoding="utf-8"):  # protocol 2 writes bytes as _codecs.encode(s, latin1)
        if not isinstance(text, str) or encoding not in ("latin1", "latin-1", "utf-8"):
            raise pickle.UnpicklingError(f"refusing _codecs.encode with {encoding!r}")
        return text.encode(encoding)

    rebuilders = {rebuild_tensor_v2, torch._utils._rebuild_tensor}
    safe_types = (collections.OrderedDict, dict, list, set)
    allowed: dict[str, Any] = {
        "torch._utils._rebuild_tensor_v2": rebuild_tensor_v2,
        "torch._utils._rebuild_tensor": torch._utils._rebuild_tensor,
        "torch._utils._rebuild_parameter": rebuild_parameter,
        "torch._utils._rebuild_parameter_with_state": rebuild_parameter,
        "torch._tensor._rebuild_from_type_v2": rebuild_from_type_v2,
        "torch.device": torch.device,
        "torch.Size": torch.Size,
        "collections.OrderedDict": collections.OrderedDict,
        "collections.defaultdict": collections.defaultdict,
        "collections.deque": collections.deque,
        "copyreg._reconstructor": reconstructor,
        "_codecs.encode": encode,
        "numpy.dtype": np.dtype,
        "numpy.ndarray": np.ndarray,
    }
    for kind in (dict, list, tuple, set, frozenset, int, float, complex, bool, str, bytes):
        allowed[f"builtins.{kind.__name__}"] = kind
    allowed.update({"builtins.bytearray": bytearray, "builtins.slice": slice})
    multiarray = importlib.import_module(
        "numpy._core.multiarray"
        if np.lib.NumpyVersion(np.__version__) >= "2.0.0"
        else "numpy.core.multiarray"
    )
    for core in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[f"{core}.scalar"] = multiarray.scalar
        allowed[f"{core}._reconstruct"] = _np_reconstruct
    for name in dir(torch):
        value = getattr(torch, name, None)
        if isinstance(value, (torch.dtype, torch.layout, torch.memory_format)):
            allowed[f"torch.{name}"] = value
    return allowed


def _np_reconstruct(subtype, shape, dtype):
    import numpy as np

    if subtype is not np.ndarray:
        raise pickle.UnpicklingError(f"refusing numpy array subtype {subtype!r}")
    return np.ndarray.__new__(np.ndarray, shape, dtype)


class RestrictedUnpickler(pickle.Unpickler):
    """Allows tensors, plain containers and inert stand-ins for the training stack's classes."""

    _allowed: dict[str, Any] | None = None

    def find_class(self, module: str, name: str):
        if RestrictedUnpickler._allowed is None:
            RestrictedUnpickler._allowed = _safe_globals()
        # Protocol 2 (torch.save's default) names builtins the Python 2 way (__builtin__.set).
        if (module, name) in _compat_pickle.NAME_MAPPING:
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        full = f"{module}.{name}"
        if full in self._allowed:
            return self._allowed[full]
        if module.split(".")[0] in STUB_ROOTS:
            return _stub_class(module, name)
        raise pickle.UnpicklingError(
            f"refusing to load the global {full}: it is neither a tensor, a plain container "
            "nor a class of the training stack, and this importer never runs pickled code"
        )


def restricted_pickle_module() -> types.ModuleType:
    """What torch.load calls `pickle_module`: our Unpickler in place of pickle's."""
    module = types.ModuleType("hannes_imitation_restricted_pickle")
    module.Unpickler = RestrictedUnpickler
    module.load = lambda f, **kw: RestrictedUnpickler(f, **kw).load()
    module.loads = lambda b, **kw: RestrictedUnpickler(io.BytesIO(b), **kw).load()
    module.UnpicklingError = pickle.UnpicklingError
    return module
