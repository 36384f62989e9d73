"""The import contracts of pyproject.toml (`lint-imports`): kept by the code, and they bite.

The other cases run the same contracts over a throw-away tree of empty packages with the
project's names (found first on PYTHONPATH): as it is, then with one forbidden import added.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
pytestmark = pytest.mark.skipif(LINT_IMPORTS is None, reason="import-linter is not installed")

#: Every module of the throw-away tree (packages get an ``__init__.py``).
_TREE = (
    "coperception_uavs/__init__.py",
    "coperception_uavs/geometry.py",
    "coperception_uavs/cli/__init__.py",
    "coperception_uavs/cli/commands.py",
    "generator/__init__.py",
    "generator/scene/__init__.py",
    "generator/scene/town.py",
    "generator/scene/blocks.py",
    "generator/render/__init__.py",
    "generator/render/world.py",
    "generator/export/__init__.py",
    "generator/export/bev.py",
    "generator/run/__init__.py",
    "generator/run/pipeline.py",
    "devkit/__init__.py",
    "devkit/dataset.py",
    "model/__init__.py",
    "model/train.py",
    "model/evaluation.py",
    "model/infer.py",
    "model/objective.py",
    "model/runtime.py",
    "model/methods.py",
    "model/where2comm.py",
    "model/baselines.py",
    "model/late_fusion.py",
    "model/detector.py",
    "tqdm/__init__.py",
)

#: Allowed imports every contract must keep (the composition root and the arrows of the layers).
_ALLOWED = {
    "coperception_uavs/cli/commands.py": "import generator.run.pipeline, devkit.dataset, model.train\n",
    "generator/run/pipeline.py": "import generator.render.world, generator.export.bev\n",
    "generator/export/bev.py": "import generator.scene.town, coperception_uavs.geometry\n",
    "model/train.py": "import devkit.dataset, model.objective, model.runtime, model.methods\n",
    "model/evaluation.py": "import model.infer\n",
    "model/infer.py": "import model.runtime, model.methods\n",
    "model/objective.py": "import model.runtime, model.detector\n",
    "model/methods.py": "import model.where2comm, model.baselines, model.late_fusion\n",
    "model/where2comm.py": "import model.detector\n",
    "generator/scene/town.py": "import generator.scene.blocks\n",
}

VIOLATIONS = {
    "upward: scene imports run": ("generator/scene/blocks.py", "import generator.run.pipeline"),
    "siblings: render imports export": ("generator/render/world.py", "import generator.export.bev"),
    "generator imports devkit": ("generator/export/bev.py", "import devkit.dataset"),
    "model imports generator": ("model/train.py", "import generator.scene.town"),
    "core imports devkit": ("coperception_uavs/geometry.py", "import devkit.dataset"),
    "a cycle inside scene": ("generator/scene/blocks.py", "import generator.scene.town"),
    "a progress bar outside the CLI": ("generator/run/pipeline.py", "import tqdm"),
    "inference imports training": ("model/infer.py", "import model.train"),
    "the runtime imports the objective": ("model/runtime.py", "import model.objective"),
    "training imports evaluation": ("model/train.py", "import model.evaluation"),
    "a detector imports the registry": ("model/detector.py", "import model.methods"),
}


def _lint(cwd: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` with the project's contracts over the packages found first from ``cwd``."""
    return subprocess.run(
        [LINT_IMPORTS, "--no-cache", str(ROOT / "pyproject.toml")],
        cwd=cwd,
        env={**os.environ, "PYTHONPATH": str(cwd)},
        capture_output=True,
        text=True,
        timeout=60,
    )


def _tree(tmp_path: Path, extra: tuple[str, str] | None = None) -> Path:
    for name in _TREE:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(_ALLOWED.get(name, ""))
    if extra is not None:
        name, line = extra
        with (tmp_path / name).open("a") as f:
            f.write(line + "\n")
    return tmp_path


def test_the_code_keeps_every_contract() -> None:
    result = _lint(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


def test_the_throw_away_tree_keeps_every_contract(tmp_path: Path) -> None:
    result = _lint(_tree(tmp_path))
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("case", list(VIOLATIONS))
def test_a_violation_breaks_a_contract(tmp_path: Path, case: str) -> None:
    result = _lint(_tree(tmp_path, VIOLATIONS[case]))
    assert result.returncode == 1, result.stdout + result.stderr
    assert "BROKEN" in result.stdout
