"""DiscoNet's distillation from an early-fusion teacher (model/training/distill.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from coperception_uavs.core.errors import ConfigError, UserError
from model.config import TrainConfig
from model.methods.registry import build_detector, plan_for_budget
from model.runtime import checkpoint
from model.training import train
from model.training.distill import feature_kd_loss, load_distillation
from tests.model.conftest import random_inputs, small_run_config


def _teacher(tmp_path: Path, method: str = "early_fusion") -> Path:
    cfg = small_run_config(method)
    torch.manual_seed(3)
    path = tmp_path / f"{method}.pt"
    checkpoint.save(path, cfg, 0, build_detector(cfg.model).state_dict(), {})
    return path


def test_the_kd_loss_is_zero_only_where_the_maps_agree() -> None:
    maps = torch.randn(2, 8, 4, 4, generator=torch.Generator().manual_seed(0))
    assert float(feature_kd_loss(maps, maps)) == pytest.approx(0.0, abs=1e-6)
    assert float(feature_kd_loss(maps, maps + 5.0)) == pytest.approx(0.0, abs=1e-6)  # softmax
    assert float(feature_kd_loss(maps, maps.flip(1))) > 0.1


def test_the_student_learns_from_the_teacher_which_gets_no_gradient(tmp_path: Path) -> None:
    cfg = small_run_config("disconet", distill_from=str(_teacher(tmp_path)))
    distillation = load_distillation(cfg.train.distill_from, cfg, torch.device("cpu"))
    student = build_detector(cfg.model).train()
    inputs = random_inputs(agents=3, seed=1)
    batch = {k: getattr(inputs, k)[None] for k in ("images", "intrinsics", "cam2ego", "ego2global")}
    output = student(inputs, plan_for_budget(student, 1.0, 1))
    loss = distillation.loss(output, batch, 0, torch.device("cpu"))
    assert torch.isfinite(loss) and float(loss.detach()) > 0
    loss.backward()
    assert all(p.grad is None for p in distillation.teacher.parameters())
    assert not any(p.requires_grad for p in distillation.teacher.parameters())
    collab = [p.grad for p in student.collab.parameters()]
    assert collab and all(g is not None and float(g.norm()) > 0 for g in collab)


def test_a_teacher_must_be_an_early_fusion_run(tmp_path: Path) -> None:
    cfg = small_run_config("disconet")
    with pytest.raises(UserError, match="must be an early_fusion run, not disconet"):
        load_distillation(_teacher(tmp_path, "disconet"), cfg, torch.device("cpu"))
    with pytest.raises(ConfigError, match="train.distill_from"):
        TrainConfig(distill_from="run", frozen_encoder="run", cache_features=True)


def test_disconet_trains_two_steps_with_its_teacher(tiny_dataset: Path, tmp_path: Path) -> None:
    cfg = small_run_config("disconet", steps=2, distill_from=str(_teacher(tmp_path)))
    train.train(tiny_dataset, tmp_path / "run", cfg, device="cpu")
    rows = [
        json.loads(line) for line in (tmp_path / "run" / train.METRICS).read_text().splitlines()
    ]
    taught = [r["distill"] for r in rows if "distill" in r]
    assert len(taught) == 2 and all(v > 0 for v in taught)
    saved = checkpoint.load(tmp_path / "run")
    assert not any(k.startswith("teacher") or "distill" in k for k in saved.model)
