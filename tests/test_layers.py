"""The layers of docs/ARCHITECTURE.md, checked statically: a module imports only modules of its
own layer or of a lower one.

Read from the source with ``ast`` (nothing is imported), every ``import`` and ``from ... import``
counts, at module level or inside a function. Folders map to module names by pyproject's
``[tool.setuptools.package-dir]``. Every module must be placed in a layer: a new module fails
here until it is added to :data:`LAYER_OF`.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

LAYERS = ("simulation", "task", "env", "controllers", "experiments", "training", "cli")
"""Lowest first; a module may import its own layer and the ones before it."""

LAYER_OF = {
    # simulation: the batched physics, sensing and messaging, fields, metrics, its config
    "kilo_env.actions": "simulation",
    "kilo_env.atomic": "simulation",
    "kilo_env.backend": "simulation",
    "kilo_env.checks": "simulation",
    "kilo_env.config": "simulation",
    "kilo_env.contacts": "simulation",
    "kilo_env.core": "simulation",
    "kilo_env.estimates": "simulation",
    "kilo_env.inbox": "simulation",
    "kilo_env.fields": "simulation",
    "kilo_env.measure": "simulation",
    "kilo_env.messages": "simulation",
    "kilo_env.metrics": "simulation",
    "kilo_env.motion": "simulation",
    "kilo_env.pairs": "simulation",
    "kilo_env.rendering": "simulation",
    "kilo_env.sensing": "simulation",
    "kilo_env.stepper": "simulation",
    "kilo_env.timing": "simulation",
    "kilo_env.payload": "simulation",
    # task: what a learner sees and is paid
    "kilo_env.env_config": "task",
    "kilo_env.observation": "task",
    "kilo_env.reward": "task",
    "kilo_env.task": "task",
    # env faces (the package root re-exports them and registers the PettingZoo names)
    "kilo_env": "env",
    "kilo_env.env": "env",
    "kilo_env.tianshou_env": "env",
    "kilo_env.vec_env": "env",
    "kilo_env.torchrl_env": "env",
    "kilo_env.benchmarl_tasks": "env",
    "kilo_env.wrappers": "env",
    "kilo_env.baselines": "controllers",
    "kilo_env.baselines.experiments": "experiments",
    "kilo_env.training": "training",
    "kilo_env.firmware": "training",  # exports controllers and trained policies
    "kilo_env.cli": "cli",
    "kilo_env.__main__": "cli",
    "kilo_env.benchmarks": "cli",
}
"""Module name or package prefix -> layer; the longest matching prefix wins."""


def layer_of(module: str) -> str | None:
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        layer = LAYER_OF.get(".".join(parts[:k]))
        if layer is not None:
            return layer
    return None


def project_modules() -> dict[str, Path]:
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    package_dir = pyproject["tool"]["setuptools"]["package-dir"]
    modules = {}
    for name, folder in package_dir.items():
        for path in (REPO / folder).rglob("*.py"):
            parts = [p for p in path.relative_to(REPO / folder).with_suffix("").parts
                     if p != "__init__"]
            # a subfolder mapped on its own (baselines/ inside kilo_env/?) keeps its own name
            modules.setdefault(".".join([name, *parts]), path)
    return modules


def imports_of(module: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``module`` imports (a ``from P import x`` counts as ``P.x`` when
    that is a module, else as ``P``)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                found.add(sub if sub in known else source)
    return {m for m in found if m == "kilo_env" or m.startswith("kilo_env.")}


MODULES = project_modules()


def test_every_module_has_a_layer():
    unplaced = sorted(m for m in MODULES if layer_of(m) is None)
    assert not unplaced, f"add these modules to LAYER_OF: {unplaced}"
    assert set(LAYER_OF.values()) <= set(LAYERS)
    assert "kilo_env.core" in MODULES and "kilo_env.baselines.experiments.sweep" in MODULES


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_layers(module):
    rank = LAYERS.index(layer_of(module))
    upward = sorted(
        f"{target} ({layer_of(target)})"
        for target in imports_of(module, MODULES[module], set(MODULES))
        if layer_of(target) is not None and LAYERS.index(layer_of(target)) > rank
    )
    assert not upward, f"{module} ({layer_of(module)}) imports a higher layer: {upward}"


def test_the_check_sees_an_upward_import(tmp_path):
    bad = tmp_path / "core.py"
    bad.write_text("def f():\n    from kilo_env.reward import REWARD_TERMS\n")
    found = imports_of("kilo_env.core", bad, set(MODULES))
    assert found == {"kilo_env.reward"}
    assert LAYERS.index(layer_of("kilo_env.reward")) > LAYERS.index(layer_of("kilo_env.core"))
