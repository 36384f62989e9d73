"""configs/paper_resolution.yaml: the paper's resolution builds and runs one forward pass."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from model.config import resolve_run_config
from model.methods.registry import build_detector, plan_for_budget
from tests.model.conftest import random_inputs

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "paper_resolution.yaml"


def test_the_config_is_the_papers_resolution() -> None:
    cfg = resolve_run_config(CONFIG).model
    assert cfg.grid.grid().shape == (192, 352) and cfg.grid.m_per_cell == 1.0
    assert cfg.encoder.image_size == (450, 800) and cfg.encoder.bev_channels == 64


@pytest.mark.slow
def test_one_forward_pass_at_the_papers_resolution() -> None:
    cfg = resolve_run_config(CONFIG).model
    detector = build_detector(cfg).eval()
    inputs = random_inputs(agents=2, hw=cfg.encoder.image_size)
    with torch.inference_mode():
        features = detector.encode(inputs)
        output = detector.collaborate(
            features, inputs.ego2global, plan_for_budget(detector, 0.01, 2)
        )
    assert features.shape == (2, 64, 192, 352)
    channels = {"heatmap": len(cfg.classes), "offset": 2, "log_size": 3, "z": 1, "rot": 2}
    for maps in (output.single, *(r.maps for r in output.rounds)):
        for name, count in channels.items():
            assert getattr(maps, name).shape == (2, count, 192, 352), name
    assert len(output.rounds) == 2
    assert all(r.masks.shape == (2, 2, 1, 192, 352) for r in output.rounds)
