"""The package's import graph: imports point down the layers, without cycles.

Layers, lowest first (a library module may import its own layer or a lower one):

    core      device, tasks, frames, errors, provenance, folders, extras (and the package root)
    data      data/
    policy    policy/
    training  training_state, train, validate, bench (they build on policy/; policy/ never
              imports them)
    control   control/
    sim       sim/  (the simulated prosthesis implements control's interfaces)
    baselines baselines/  (the visual servo is a control policy seeing through sim's camera)
    evaluate  evaluate
    pipeline  pipeline, results_doc

Above every library layer sit the commands: each package's `commands.py` (argparse, printing)
ranks above all library modules, in its package's layer order (the root package's
`commands.py`, for the top-level modules' commands, after them all), and `cli.py`, which
assembles them, is the top. A commands module may import any library module and the commands
modules below it; no library module imports a commands module or argparse.

The package's own modules are imported at the top of each file. An import inside a function is
kept only for a module that loads a heavy library (torch, mujoco, cv2, ...) when imported, so
that importing its user stays cheap: `hannes --help` loads none of them.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from functools import cache
from pathlib import Path

import hannes_imitation

PACKAGE = "hannes_imitation"
ROOT = Path(hannes_imitation.__file__).parent

LAYERS = (
    ("core", {"", "device", "tasks", "frames", "errors", "provenance", "folders", "extras"}),
    ("data", {"data"}),
    ("policy", {"policy"}),
    ("training", {"training_state", "train", "validate", "bench"}),
    ("control", {"control"}),
    ("sim", {"sim"}),
    ("baselines", {"baselines"}),
    ("evaluate", {"evaluate"}),
    ("pipeline", {"pipeline", "results_doc"}),
)
HEAVY = {
    "torch",
    "torchvision",
    "diffusers",
    "mujoco",
    "cv2",
    "matplotlib",
    "pyarrow",
    "onnx",
    "onnxruntime",
    "accelerate",
    "safetensors",
}
COMMANDS_RANK = 100  # a package's commands.py: above every library layer
CLI_RANK = 1000


@cache
def modules() -> dict[str, tuple[Path, bool]]:
    """Every module of the package: dotted name -> (file, is a package's __init__)."""
    found = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        found[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return found


class Import:
    def __init__(self, module: str, target: str, node: ast.stmt, in_function: bool):
        self.module, self.target, self.line, self.in_function = (
            module,
            target,
            node.lineno,
            in_function,
        )
        self.text = ast.unparse(node)

    def __str__(self) -> str:
        where = " (inside a function)" if self.in_function else ""
        return f"{self.module} line {self.line}: `{self.text}`{where}"


def _targets(module: str, is_package: bool, node: ast.stmt) -> list[str]:
    """The modules an import statement names (for `from X import a`: X.a if a module, else X)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:
        anchor = module.split(".") if is_package else module.split(".")[:-1]
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join(anchor + ([base] if base else []))
    return sorted(
        {f"{base}.{a.name}" if f"{base}.{a.name}" in modules() else base for a in node.names}
    )


@cache
def imports(module: str) -> tuple[Import, ...]:
    """Every import statement of a module: at the top, under if/try, inside functions."""
    path, is_package = modules()[module]
    found = []

    def walk(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom):
                for target in _targets(module, is_package, child):
                    found.append(Import(module, target, child, in_function))
            function = isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            walk(child, in_function or function)

    walk(ast.parse(path.read_text(), str(path)), False)
    return tuple(found)


def own(target: str) -> bool:
    return target == PACKAGE or target.startswith(PACKAGE + ".")


def layer_index(module: str) -> int:
    first = module.split(".")[1] if "." in module else ""
    for index, (_, members) in enumerate(LAYERS):
        if first in members:
            return index
    raise AssertionError(f"{module} is in no layer: add it to LAYERS in {__file__}")


def rank(module: str) -> int:
    parts = module.split(".")
    if parts[1:] == ["cli"]:
        return CLI_RANK
    if parts[-1] == "commands":
        package = ".".join(parts[:-1])
        return COMMANDS_RANK + (len(LAYERS) if package == PACKAGE else layer_index(package))
    return layer_index(module)


def describe(module: str) -> str:
    r = rank(module)
    if r == CLI_RANK:
        return "the cli"
    if r >= COMMANDS_RANK:
        return "a commands module"
    return f"layer {LAYERS[r][0]}"


def own_imports() -> list[Import]:
    return [i for m in modules() for i in imports(m) if own(i.target) and i.target != m]


@cache
def loads_heavy(module: str) -> bool:
    """Whether importing the module loads a heavy library (through its top-level imports, its
    own modules' and its parent packages')."""
    parents = [".".join(module.split(".")[:n]) for n in range(1, module.count(".") + 1)]
    for i in imports(module):
        if i.in_function:
            continue
        if i.target.split(".")[0] in HEAVY:
            return True
        if own(i.target) and i.target != module and loads_heavy(i.target):
            return True
    return any(loads_heavy(p) for p in parents)


def test_every_module_has_a_layer():
    for module in modules():
        rank(module)


def test_imports_point_down_the_layers():
    wrong = [
        f"{i} imports {describe(i.target)} from {describe(i.module)}"
        for i in own_imports()
        if rank(i.target) > rank(i.module)
    ]
    assert not wrong, "imports pointing up the layers:\n" + "\n".join(wrong)


def test_no_import_cycles():
    graph: dict[str, set[str]] = {m: set() for m in modules()}
    for i in own_imports():
        graph[i.module].add(i.target)
    # Tarjan's strongly connected components; any component of two or more is a cycle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while (w := stack.pop()) != v:
                component.append(w)
            if component:
                cycles.append(sorted([v, *component]))

    for v in graph:
        if v not in index:
            visit(v)
    lines = []
    for cycle in cycles:
        inside = [str(i) for i in own_imports() if i.module in cycle and i.target in cycle]
        lines.append(" <-> ".join(cycle) + ":\n  " + "\n  ".join(inside))
    assert not cycles, "import cycles:\n" + "\n".join(lines)


def test_own_modules_are_imported_at_the_top():
    lazy = [
        f"{i}: import it at the top of the file ({i.target} loads no heavy library)"
        for i in own_imports()
        if i.in_function and not loads_heavy(i.target)
    ]
    assert not lazy, "own modules imported inside functions:\n" + "\n".join(lazy)


def test_only_commands_modules_use_argparse():
    wrong = []
    for module, (path, _) in modules().items():
        if rank(module) >= COMMANDS_RANK:
            continue
        wrong += [
            f"{i}: argparse belongs in a commands.py"
            for i in imports(module)
            if i.target == "argparse"
        ]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr in {"add_parser", "add_argument"}:
                wrong.append(
                    f"{module} line {node.lineno}: .{node.attr}(): belongs in a commands.py"
                )
    assert not wrong, "command-line parsing in library modules:\n" + "\n".join(wrong)


def test_building_the_parser_loads_no_heavy_library():
    code = (
        "import sys; from hannes_imitation.cli import build_parser; build_parser(); "
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {sorted(HEAVY)!r}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]", f"`hannes --help` imports heavy libraries: {out.strip()}"
