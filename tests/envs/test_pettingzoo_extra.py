"""The PettingZoo door is an optional extra: without PettingZoo its import says how to get it."""

from __future__ import annotations

import ast
import importlib
import sys
from pathlib import Path

import pytest

import sdqn_torchrl

PACKAGE = Path(sdqn_torchrl.__file__).parent
DOOR = PACKAGE / "envs" / "pettingzoo.py"


def test_missing_pettingzoo_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pettingzoo", None)  # `import pettingzoo` raises ImportError
    monkeypatch.delitem(sys.modules, "sdqn_torchrl.envs.pettingzoo", raising=False)
    with pytest.raises(ImportError, match=r"pip install 'sdqn-torchrl\[pettingzoo\]'"):
        importlib.import_module("sdqn_torchrl.envs.pettingzoo")


def test_no_other_module_of_the_package_imports_pettingzoo():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path == DOOR:
            continue
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            if any(n.split(".")[0] == "pettingzoo" or "envs.pettingzoo" in n for n in names):
                offenders.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert not offenders, f"the base install must run without PettingZoo: {offenders}"
