"""Install hints: every message that tells to install an extra pulling torch also says where the
CPU build of torch is (PyPI's torch is a multi-GB CUDA build), and the repo's own installs go
through constraints-cpu.txt. Read from the source with ``ast`` (docstrings excluded)."""

from __future__ import annotations

import ast
import re

from kilo_env.cli import CPU_TORCH_HINT, TORCH_EXTRAS
from tests.test_layers import MODULES, REPO

CPU_INDEX = "https://download.pytorch.org/whl/cpu"
NAMES_WITH_INDEX = {"TRAINING_EXTRA", "CPU_TORCH_INDEX", "CPU_TORCH_HINT"}
"""Constants whose text carries :data:`CPU_INDEX` (checked below)."""
HINT = re.compile(r"pip install[^\n]*\[(" + "|".join(sorted(TORCH_EXTRAS)) + r")\]")


def _text(node: ast.AST) -> str:
    """A string literal's text; an f-string's with its named fields as ``{NAME}``."""
    if isinstance(node, ast.Constant):
        return node.value
    parts = []
    for value in node.values:
        if isinstance(value, ast.Constant):
            parts.append(value.value)
        elif isinstance(value.value, ast.Name):
            parts.append("{" + value.value.id + "}")
        else:
            parts.append("{}")
    return "".join(parts)


def hints_without_index(source: str, name: str) -> list[str]:
    """``name:line: text`` of every hint in ``source`` that lacks the CPU index."""
    tree = ast.parse(source)
    skip = {id(n.value) for n in ast.walk(tree)  # docstrings, and the parts of f-strings
            if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)}
    skip |= {id(v) for n in ast.walk(tree) if isinstance(n, ast.JoinedStr) for v in n.values}
    bad = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.JoinedStr) or (isinstance(node, ast.Constant)
                                               and isinstance(node.value, str)):
            text = _text(node)
            if HINT.search(text) and CPU_INDEX not in text and not any(
                    "{" + name + "}" in text for name in NAMES_WITH_INDEX):
                bad.append(f"{name}:{node.lineno}: {text!r}")
    return bad


def test_every_torch_install_hint_names_the_cpu_index():
    bad = [b for path in sorted(set(MODULES.values()))
           for b in hints_without_index(path.read_text(), str(path.relative_to(REPO)))]
    assert not bad, "install hints without the CPU index:\n" + "\n".join(bad)


def test_the_check_sees_a_bare_hint():
    source = "\n".join([
        "\"\"\"pip install 'kilo_env[training]' in a docstring is fine\"\"\"",
        "raise ImportError(\"needs it: pip install 'kilo_env[training]'\")",
        "x = f\"pip install -e '.[scale]' ({CPU_TORCH_HINT})\"",
        "y = \"pip install -e '.[plots]'\"",
    ])
    bad = hints_without_index(source, "m.py")
    assert len(bad) == 1 and bad[0].startswith("m.py:2:"), bad


def test_names_with_index_carry_it():
    from kilo_env.training.cli import CPU_TORCH_INDEX
    from kilo_env.training.common import TRAINING_EXTRA

    for text in (TRAINING_EXTRA, CPU_TORCH_INDEX, CPU_TORCH_HINT):
        assert CPU_INDEX in text, text
        assert "\n" not in text


def test_repo_installs_use_the_constraints():
    constraints = (REPO / "constraints-cpu.txt").read_text()
    pins = dict(line.split("==") for line in constraints.splitlines()
                if line and not line.startswith("#"))
    assert pins["torch"].endswith("+cpu") and pins["torchvision"] and pins["benchmarl"]
    installs = [line for line in (REPO / "Makefile").read_text().splitlines()
                if "pip install" in line and "--upgrade pip" not in line
                and not line.lstrip().startswith("#")]
    assert installs and all("-c $(CONSTRAINTS)" in line for line in installs), installs
    assert "CONSTRAINTS := constraints-cpu.txt" in (REPO / "Makefile").read_text()
    pyproject = (REPO / "pyproject.toml").read_text()
    assert not re.search(r"\"torch(==|<|~=)", pyproject)  # torch>=X only: no pin, no cap
