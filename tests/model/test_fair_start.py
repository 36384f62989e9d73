"""The fair start: every intermediate-fusion method loaded from a trained ``no_collab``
checkpoint gives ``no_collab``'s outputs at step 0 (to about e^-8), with messages flowing, and
every parameter of its neighbour path gets a gradient at step 0 (no zero factor in front of
it)."""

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
#: Heatmap logits at step 0 may differ from no_collab's by this much (measured about 3e-4).
START_TOLERANCE = 2e-3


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


def _started_from(path: Path, name: str) -> torch.nn.Module:
    run = small_run_config(name)
    run = replace(run, train=replace(run.train, frozen_encoder=str(path)))
    torch.manual_seed(1)
    detector = build_detector(run.model)
    checkpoint.load_backbone(detector, train.starting_checkpoint(run))
    return detector


def _neighbour_path(detector: torch.nn.Module) -> dict[str, torch.nn.Parameter]:
    """The parameters that act on what neighbours send: Where2comm's whole fusion block, a
    full-map baseline's collaboration module and its blend."""
    prefixes = ("fusion.",) if detector.cfg.method == "where2comm" else ("collab",)
    return {n: p for n, p in detector.named_parameters() if n.startswith(prefixes)}


@pytest.mark.parametrize("name", INTERMEDIATE)
def test_a_method_loaded_from_no_collab_starts_at_its_outputs(tmp_path: Path, name: str) -> None:
    source, path = _trained_no_collab(tmp_path)
    detector = _started_from(path, name).eval()
    inputs = random_inputs()
    with torch.no_grad():
        expected = source(inputs, CommPlan.silent(1)).final
        output = detector(inputs, plan_for_budget(detector, 1.0, 1))
    assert sum(c.num_cells for c in output.comm) > 0  # messages flow
    for field, want in expected._asdict().items():
        torch.testing.assert_close(
            getattr(output.final, field), want, rtol=0, atol=START_TOLERANCE, msg=field
        )


@pytest.mark.parametrize("name", INTERMEDIATE)
def test_every_neighbour_path_parameter_gets_a_gradient_at_step_0(
    tmp_path: Path, name: str
) -> None:
    _, path = _trained_no_collab(tmp_path)
    detector = _started_from(path, name).train()
    output = detector(random_inputs(seed=3), plan_for_budget(detector, 1.0, 1))
    output.final.heatmap.sigmoid().sum().backward()
    parameters = _neighbour_path(detector)
    assert parameters
    for param_name, param in parameters.items():
        assert param.grad is not None and float(param.grad.norm()) > 0, param_name


def test_the_neighbour_trust_starts_low_in_every_method() -> None:
    for name in INTERMEDIATE:
        detector = build_detector(small_model_config(name))
        if name == "where2comm":
            trust = detector.fusion.neighbour_logit
        else:
            trust = detector.collab_share.bias
        assert bool((trust == detector.cfg.fusion.neighbour_logit_init).all()), name
