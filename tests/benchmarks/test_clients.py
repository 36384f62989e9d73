"""Benchmarks are clients of the library (docs/architecture.md, "Floors"): every module of
benchmarks/ reaches the library through public names only, and patches nothing private."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LIBRARY = ("coperception_uavs", "generator", "devkit", "model")
#: A dotted path with a private step (``_name``; ``__dunder__`` names are public protocol).
PRIVATE_STEP = re.compile(r"(^|\.)_(?!_)")


def _library(module: str | None) -> bool:
    return module is not None and module.split(".")[0] in LIBRARY


def private_uses(source: str) -> list[str]:
    """``line: what`` of every private library name ``source`` imports, reads off an imported
    library module or object, or names in a patch target (``mock.patch("a._b")``,
    ``patch.object(module, "_b")``, ``monkeypatch.setattr``)."""
    tree = ast.parse(source)
    found, bound = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if _library(alias.name):
                    bound.add((alias.asname or alias.name).split(".")[0])
                    if PRIVATE_STEP.search(alias.name):
                        found.append(f"{node.lineno}: import {alias.name}")
        elif isinstance(node, ast.ImportFrom) and _library(node.module):
            for alias in node.names:
                bound.add(alias.asname or alias.name)
                path = f"{node.module}.{alias.name}"
                if PRIVATE_STEP.search(path):
                    found.append(f"{node.lineno}: from {node.module} import {alias.name}")
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and PRIVATE_STEP.match("." + node.attr)
            and isinstance(node.value, ast.Name)
            and node.value.id in bound
        ):
            found.append(f"{node.lineno}: {node.value.id}.{node.attr}")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute | ast.Name):
            name = node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id
            if name in ("patch", "object", "setattr"):
                for arg in node.args:
                    text = arg.value if isinstance(arg, ast.Constant) else None
                    if isinstance(text, str) and PRIVATE_STEP.search(text):
                        found.append(f"{node.lineno}: patches {text!r}")
    return sorted(set(found))


@pytest.mark.parametrize(
    "source, expected",
    [
        ("from generator.run.capture import _capture_sample\n", ["1: from generator"]),
        ("import model._impl\n", ["1: import model._impl"]),
        ("from generator.scene import flight\nflight._seeds(0, None)\n", ["2: flight._seeds"]),
        (
            "from unittest import mock\nfrom generator.run import capture\n"
            'mock.patch.object(capture, "_capture_sample", None)\n',
            ["3: patches"],
        ),
        ('from unittest import mock\nmock.patch("generator.run.capture._x")\n', ["2: patches"]),
        ("from model.config import GridConfig\nGridConfig.__name__\n", []),
        ("from benchmarks import _common\n_common._helper()\nimport numpy\nnumpy._x\n", []),
    ],
)
def test_private_uses_are_found(source: str, expected: list[str]) -> None:
    found = private_uses(source)
    assert len(found) == len(expected)
    assert all(f.startswith(e) for f, e in zip(sorted(found), sorted(expected), strict=True))


def test_benchmarks_use_only_public_library_names() -> None:
    offences = {
        path.relative_to(ROOT).as_posix(): private_uses(path.read_text())
        for path in sorted((ROOT / "benchmarks").rglob("*.py"))
    }
    assert {path: found for path, found in offences.items() if found} == {}
