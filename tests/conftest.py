"""Session-wide fixtures: one small generated dataset shared by the integration tests."""

from __future__ import annotations

from pathlib import Path

import pytest

# generator.render.gl decides MUJOCO_GL (EGL unless the caller chose one): imported first, before
# any test module imports mujoco itself.
import generator.render.gl  # noqa: F401

#: A reduced tiny preset: 3 flights (discipline + dynamic, two towns), 3 samples, 2 UAVs, 400×225.
TINY_OVERRIDES = (
    "dataset.samples_per_flight=3",
    "swarm.num_uavs=2",
    "rig.width=400",
    "rig.height=225",
    "town.extent_m=320",
    "town.texture_m_per_px=0.2",
)
TINY_SEED = 7


def tiny_config():
    from coperception_uavs.core import config

    return config.resolve("tiny", overrides=TINY_OVERRIDES)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """DATAROOT of a freshly generated reduced-tiny dataset (read-only for tests!)."""
    from generator.run import pipeline

    root = tmp_path_factory.mktemp("tiny") / "dataroot"
    pipeline.generate(tiny_config(), seed=TINY_SEED, out=root, workers=1)
    return root


@pytest.fixture()
def tiny_copy(tiny_dataset: Path, tmp_path: Path) -> Path:
    """A private copy of the tiny dataset that a test may corrupt."""
    import shutil

    dst = tmp_path / "copy"
    shutil.copytree(tiny_dataset, dst)
    return dst
