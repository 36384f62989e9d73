"""The fair start: every intermediate-fusion method loaded from a trained ``no_collab``
checkpoint gives exactly ``no_collab``'s outputs at step 0, with messages flowing, and its
neighbour gate gets a gradient."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from model.encoding.inputs import CommPlan
from model.methods.registry import METHODS, build_detector, plan_for_budget
from model.runtime import checkpoint
from model.training import train
from tests.model.conftest import random_inputs, small_model_config, small_run_config

#: Every method that fuses neighbours' features (the registry says which).
INTERMEDIATE = tuple(name for name, spec in METHODS.items() if spec.fuses == "features")


def _trained_no_collab(tmp_path: Path) -> tuple[torch.nn.Module, Path]:
    """A no_collab detector whose weights are not an initialisation, saved as a checkpoint."""
    torch.manual_seed(0)
    source = build_detector(small_model_config("no_collab"))
    with torch.no_grad():
        for param in source.parameters():
            param.add_(0.05 * torch.randn_like(param))
    path = tmp_path / "no_collab.pt"
    checkpoint.save(path, small_run_config("no_collab"), 1, source.state_dict(), {})
    return source.eval(), path


def _gate_gradient(detector: torch.nn.Module) -> torch.Tensor:
    if detector.cfg.method == "where2comm":
        return detector.fusion.gate.weight.grad
    return detector.collab_gate.weight.grad


@pytest.mark.parametrize("name", INTERMEDIATE)
def test_a_method_loaded_from_no_collab_starts_at_its_outputs(tmp_path: Path, name: str) -> None:
    source, path = _trained_no_collab(tmp_path)
    run = small_run_config(name)
    run = replace(run, train=replace(run.train, frozen_encoder=str(path)))
    torch.manual_seed(1)
    detector = build_detector(run.model)
    checkpoint.load_backbone(detector, train.starting_checkpoint(run))
    detector.eval()
    inputs = random_inputs()
    with torch.no_grad():
        expected = source(inputs, CommPlan.silent(1)).final
    output = detector(inputs, plan_for_budget(detector, 1.0, 1))
    assert sum(c.num_cells for c in output.comm) > 0  # messages flow
    for field, want in expected._asdict().items():
        assert torch.equal(getattr(output.final, field), want), field
    output.final.heatmap.sigmoid().sum().backward()
    gradient = _gate_gradient(detector)
    assert gradient is not None and bool(gradient.abs().sum() > 0)


def test_the_neighbour_gate_is_not_carried(tmp_path: Path) -> None:
    source, path = _trained_no_collab(tmp_path)
    assert bool(source.fusion.gate.weight.abs().sum() > 0)  # perturbed with every weight above
    detector = build_detector(small_model_config("where2comm"))
    checkpoint.load_backbone(detector, checkpoint.load(path))
    assert torch.equal(detector.fusion.gate.weight, torch.zeros_like(detector.fusion.gate.weight))
    assert torch.equal(detector.fusion.query.weight, source.fusion.query.weight)
