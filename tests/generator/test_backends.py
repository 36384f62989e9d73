"""The Ray backend on a local 2-CPU cluster: retries killed tasks, output identical to local."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import TINY_SEED, tiny_config
from test_pipeline import tree_digest

from generator import pipeline

ray = pytest.importorskip("ray")


def test_ray_backend_retries_killed_tasks_and_matches_local(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CPUAV_FAULT_CRASH_ONCE_DIR", str(tmp_path / "crashes"))
    out = tmp_path / "ray"
    pipeline.generate(tiny_config(), seed=TINY_SEED, out=out, workers=2, backend="ray")
    assert len(list((tmp_path / "crashes").iterdir())) == 3  # every flight's first attempt died
    assert tree_digest(out) == tree_digest(tiny_dataset)
