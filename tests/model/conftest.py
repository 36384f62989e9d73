"""Small model configs and random collaborative samples for fast model tests."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coperception_uavs.core import geometry
from model.config import (
    CommConfig,
    EncoderConfig,
    FusionConfig,
    GridConfig,
    HeadConfig,
    ModelConfig,
    RunConfig,
    TrainConfig,
)
from model.encoding.inputs import AgentInputs

#: The rig's (yaw, pitch) mounts, BOTTOM FRONT BACK LEFT RIGHT.
MOUNTS = ((0, -90), (0, -45), (180, -45), (90, -45), (-90, -45))


def small_model_config(method: str = "where2comm", **fusion: bool) -> ModelConfig:
    """A model small enough for a CPU test in well under a second: 32×64 images, 16×16 cells."""
    return ModelConfig(
        method=method,
        grid=GridConfig(range_m=32.0, m_per_cell=2.0, width_m=0.0),  # a square
        encoder=EncoderConfig(image_size=(32, 64), image_channels=(8, 16), bev_channels=16),
        comm=CommConfig(kernel_size=3),
        fusion=FusionConfig(heads=2, ffn_dim=32, **fusion),
        head=HeadConfig(head_channels=16),
    )


def small_run_config(method: str = "where2comm", steps: int = 4, **train: object) -> RunConfig:
    options = {"steps": steps, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 2}
    options.update(train)
    return RunConfig(model=small_model_config(method), train=TrainConfig(**options))


def random_inputs(agents: int = 3, seed: int = 0, hw: tuple[int, int] = (32, 64)) -> AgentInputs:
    """Agents 8 m apart at 40 m with random headings and small tilts, random images."""
    rng = np.random.default_rng(seed)
    k = geometry.intrinsic_matrix(hw[1], hw[0], 90.0)
    cams = np.stack(
        [geometry.make_transform(geometry.camera_mount_rotation(*m), [0, 0, 0]) for m in MOUNTS]
    )
    poses = []
    for a in range(agents):
        rotation = geometry.rpy_to_matrix(*np.radians(rng.uniform([-2, -2, -180], [2, 2, 180])))
        poses.append(geometry.make_transform(rotation, [8.0 * a, 3.0 * a, 40.0]))
    generator = torch.Generator().manual_seed(seed)
    return AgentInputs(
        images=torch.rand(agents, len(MOUNTS), 3, *hw, generator=generator),
        intrinsics=torch.from_numpy(np.stack([[k] * len(MOUNTS)] * agents)).float(),
        cam2ego=torch.from_numpy(np.stack([cams] * agents)).float(),
        ego2global=torch.from_numpy(np.stack(poses)).float(),
    )


@pytest.fixture()
def inputs() -> AgentInputs:
    return random_inputs()
