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
    "coperception_uavs/core/geometry.py",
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
    "model/training/train.py",
    "model/scoring/evaluation.py",
    "model/scoring/infer.py",
    "model/training/objective.py",
    "model/training/run_dir.py",
    "model/training/progress.py",
    "model/runtime/data.py",
    "model/methods/registry.py",
    "model/methods/where2comm.py",
    "model/methods/baselines.py",
    "model/methods/late_fusion.py",
    "model/methods/detector.py",
    "model/methods/early_fusion.py",
    "model/config.py",
    "model/encoding/encoder.py",
    "model/encoding/warp.py",
    "model/encoding/inputs.py",
    "model/heads/decoder.py",
    "model/heads/losses.py",
    "model/communication/messages.py",
    "model/fusion/attention.py",
    "model/results/rows.py",
    "model/results/tables.py",
    "model/results/claims.py",
    "model/results/evidence.py",
    "model/results/plots.py",
    "model/results/outputs.py",
    "model/results/report.py",
    "model/results/doc_tables.py",
    "model/runtime/checkpoint.py",
    "model/scoring/explain.py",
    "benchmarks/__init__.py",
    "benchmarks/paper_benchmark.py",
    "tqdm/__init__.py",
)

#: Allowed imports every contract must keep (the composition root and the arrows of the layers).
_ALLOWED = {
    "coperception_uavs/cli/commands.py": "import generator.run.pipeline, devkit.dataset, model.training.train\n",
    "generator/run/pipeline.py": "import generator.render.world, generator.export.bev\n",
    "generator/export/bev.py": "import generator.scene.town, coperception_uavs.core.geometry\n",
    "model/training/train.py": "import devkit.dataset, model.training.objective, model.runtime.data, model.methods.registry\n",
    "model/scoring/evaluation.py": "import model.scoring.infer\n",
    "model/scoring/infer.py": "import model.runtime.data, model.methods.registry\n",
    "model/training/objective.py": "import model.runtime.data, model.methods.detector\n",
    "model/methods/registry.py": "import model.methods.where2comm, model.methods.baselines, model.methods.late_fusion\n",
    "model/methods/where2comm.py": "import model.methods.detector\n",
    "generator/scene/town.py": "import generator.scene.blocks\n",
    "benchmarks/paper_benchmark.py": "import coperception_uavs.cli.commands, model.results.rows\n",
    "model/results/rows.py": "import model.methods.registry, model.config\n",
    "model/fusion/attention.py": "import model.encoding.warp, model.config\n",
    "model/encoding/encoder.py": "import model.encoding.warp, model.config\n",
    "model/heads/losses.py": "import model.heads.decoder\n",
}

VIOLATIONS = {
    "upward: scene imports run": ("generator/scene/blocks.py", "import generator.run.pipeline"),
    "siblings: render imports export": ("generator/render/world.py", "import generator.export.bev"),
    "generator imports devkit": ("generator/export/bev.py", "import devkit.dataset"),
    "model imports generator": ("model/training/train.py", "import generator.scene.town"),
    "core imports devkit": ("coperception_uavs/core/geometry.py", "import devkit.dataset"),
    "a cycle inside scene": ("generator/scene/blocks.py", "import generator.scene.town"),
    "a progress bar outside the CLI": ("generator/run/pipeline.py", "import tqdm"),
    "inference imports training": ("model/scoring/infer.py", "import model.training.train"),
    "the runtime imports the objective": (
        "model/runtime/data.py",
        "import model.training.objective",
    ),
    "training imports evaluation": ("model/training/train.py", "import model.scoring.evaluation"),
    "the core imports the CLI": (
        "coperception_uavs/core/geometry.py",
        "import coperception_uavs.cli",
    ),
    "the model imports the CLI": (
        "model/scoring/infer.py",
        "import coperception_uavs.cli.commands",
    ),
    "the CLI imports a benchmark": (
        "coperception_uavs/cli/commands.py",
        "import benchmarks.paper_benchmark",
    ),
    "encoding imports a method": ("model/encoding/encoder.py", "import model.methods.detector"),
    "fusion imports communication": (
        "model/fusion/attention.py",
        "import model.communication.messages",
    ),
    "results import scoring": ("model/results/rows.py", "import model.scoring.infer"),
    "rows import the tables": ("model/results/rows.py", "import model.results.tables"),
    "the loop imports its run directory": (
        "model/training/train.py",
        "import model.training.run_dir",
    ),
    "the decoder imports the loss": ("model/heads/decoder.py", "import model.heads.losses"),
    "a detector imports the registry": (
        "model/methods/detector.py",
        "import model.methods.registry",
    ),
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
        for package in path.relative_to(tmp_path).parents[:-1]:
            (tmp_path / package / "__init__.py").touch()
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
