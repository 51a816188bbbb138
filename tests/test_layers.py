"""The package's imports run one way: down the layers, in no cycle, and none of the package's own
modules is imported inside a function unless it needs an optional heavy dependency at its top.

Layers, bottom to top (a module may import its own layer or a lower one):
utilities; the core (plant, scenarios, what a controller knows of the target, rewards, the schedule's ranges,
seeding, code generation);
the controllers; the closed loop (simulation, batched flights, the time-optimal bound, the flight store); the envs (and the package's
``__init__``, which registers them); the agents; the experiments; the command line."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("impc_gym", "agents")
LAYERS = (
    ("impc_gym.utils",),
    ("impc_gym.core",),
    ("impc_gym.controllers",),
    ("impc_gym.simulation",),
    ("impc_gym.envs", "=impc_gym"),
    ("agents",),
    ("impc_gym.experiments",),
    ("impc_gym.cli", "impc_gym.__main__", "impc_gym.zoo"),
)
HEAVY = {"torch", "stable_baselines3", "sb3_contrib", "rl_zoo3", "ray", "optuna", "sklearn"}


def module_files() -> dict[str, Path]:
    files = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            files[name] = path
    return files


FILES = module_files()
TREES = {name: ast.parse(path.read_text(), str(path)) for name, path in FILES.items()}


def layer(module: str) -> int:
    """The index of the most specific entry of LAYERS that names ``module`` or a package of it (an
    entry ``=name`` names that module only)."""
    best, depth = None, -1
    for index, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            exact = prefix.startswith("=")
            prefix = prefix.lstrip("=")
            if (module == prefix or (not exact and module.startswith(prefix + "."))) and prefix.count(".") > depth:
                best, depth = index, prefix.count(".")
    assert best is not None, f"{module} is in no layer of tests/test_layers.py"
    return best


def targets(node: ast.AST, module: str) -> list[str]:
    """The package modules an import statement reaches (the module itself for ``from M import name``,
    the submodule for ``from M import submodule``)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names if alias.name.split(".")[0] in PACKAGES]
    if not isinstance(node, ast.ImportFrom):
        return []
    base = node.module or ""
    if node.level:
        anchor = module.split(".") if FILES[module].name == "__init__.py" else module.split(".")[:-1]
        anchor = anchor[:len(anchor) - node.level + 1]
        base = ".".join(anchor + ([base] if base else []))
    if base.split(".")[0] not in PACKAGES:
        return []
    found = [f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in FILES]
    return found or [base]


def imports(module: str, inside_functions: bool) -> list[tuple[int, str]]:
    """``(line, target)`` of the module's package imports at its top (``inside_functions`` False) or
    inside a function body (True)."""
    nested: set[int] = set()
    for node in ast.walk(TREES[module]):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            nested.update(id(child) for child in ast.walk(node) if child is not node)
    return [(node.lineno, target) for node in ast.walk(TREES[module])
            if isinstance(node, (ast.Import, ast.ImportFrom)) and (id(node) in nested) == inside_functions
            for target in targets(node, module)]


def needs_heavy(module: str) -> bool:
    """Whether ``module`` imports one of HEAVY at its top (so it may be imported lazily)."""
    for node in TREES[module].body:
        names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        if any(name.split(".")[0] in HEAVY for name in names):
            return True
    return False


@pytest.mark.parametrize("module", sorted(FILES))
def test_imports_run_down_the_layers(module):
    upward = [f"line {line}: {target} (layer {layer(target)})" for line, target in imports(module, False)
              if layer(target) > layer(module)]
    assert not upward, f"{module} (layer {layer(module)}) imports up: {upward}"


@pytest.mark.parametrize("module", sorted(FILES))
def test_no_own_import_inside_a_function(module):
    lazy = [f"line {line}: {target}" for line, target in imports(module, True)
            if target in FILES and not needs_heavy(target)]
    assert not lazy, f"{module} imports the package inside functions: {lazy}"


def test_no_import_cycle():
    graph = {module: {target for _, target in imports(module, False) + imports(module, True)
                      if target in FILES and target != module} for module in FILES}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph[module]):
            if state.get(target) == 1:
                cycles.append(path[path.index(target):] + [target] if target in path else [module, target])
            elif target not in state:
                visit(target, path + [target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, f"import cycles: {cycles}"
