"""The fast inference path's layout: the C++ loop ships as package data, and the fast-path
modules never import `onnx_export` (the dependency points one way: export -> fast path)."""

import ast
import fnmatch
from importlib import resources
from pathlib import Path

import pytest

import hannes_imitation.policy as policy_package

POLICY = Path(policy_package.__file__).parent
ROOT = POLICY.parents[2]
FAST_PATH = (
    "cache",
    "cuda_graphs",
    "fast",
    "fused_denoiser",
    "native_denoiser",
    "onnx_denoiser",
    "packed_encoder",
    "sampler",
)


def test_the_cpp_loop_is_package_data():
    source = resources.files("hannes_imitation.policy").joinpath("native_denoiser.cpp")
    assert source.is_file()
    assert 'extern "C" int hannes_denoise(' in source.read_text()
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["hannes_imitation.policy"]
    assert any(fnmatch.fnmatch("native_denoiser.cpp", p) for p in patterns)


def policy_imports(module: str) -> set[str]:
    """The `hannes_imitation.policy` modules `module` imports anywhere (functions included)."""
    tree = ast.parse((POLICY / f"{module}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                found.add(node.module.split(".")[0])
            else:  # from . import x
                found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
            "hannes_imitation.policy."
        ):
            found.add(node.module.split(".")[2])
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("hannes_imitation.policy."):
                    found.add(alias.name.split(".")[2])
    return found


def test_onnx_export_and_the_fast_path_have_no_import_cycle():
    for module in FAST_PATH:
        assert "onnx_export" not in policy_imports(module), module
    assert {"fast", "onnx_denoiser"} <= policy_imports("onnx_export")
    graph = {
        m: policy_imports(m) & {*FAST_PATH, "onnx_export"} for m in (*FAST_PATH, "onnx_export")
    }

    def reaches(start: str, target: str, seen: set[str]) -> bool:
        for nxt in graph[start] - seen:
            seen.add(nxt)
            if nxt == target or reaches(nxt, target, seen):
                return True
        return False

    cycles = [m for m in graph if reaches(m, m, set())]
    assert not cycles
