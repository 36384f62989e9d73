"""Copies of the tiny dataset in the other layouts the reading side understands, shared by the
devkit tests (read-only, as ``tiny_dataset`` is)."""

from __future__ import annotations

from pathlib import Path

import pytest

from devkit import export_layout
from tests.devkit.uav3d_fixture import write_uav3d


@pytest.fixture(scope="session")
def cop_uavs_copy(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """DATAROOT of ``cpuav export --layout cop-uavs`` of the tiny dataset."""
    out = tmp_path_factory.mktemp("cop") / "export"
    export_layout.export(tiny_dataset, out, layout="cop-uavs")
    return out


@pytest.fixture(scope="session")
def uav3d_copy(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """DATAROOT of the tiny dataset written in UAV3D's own layout (tests/devkit/uav3d_fixture.py)."""
    out = tmp_path_factory.mktemp("uav3d") / "v1.0"
    write_uav3d(tiny_dataset, out)
    return out
