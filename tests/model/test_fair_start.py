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
    assert build_detector(small_model_config("no_collab")).trust_parameters() == []
    for name in INTERMEDIATE:
        trust = build_detector(small_model_config(name)).trust_parameters()
        assert trust, name
        for param in trust:
            assert bool((param == small_model_config(name).fusion.neighbour_logit_init).all())


@pytest.mark.parametrize("name", ["no_collab", *INTERMEDIATE])
def test_the_trust_trains_at_its_own_rate_and_every_other_parameter_at_lr(name: str) -> None:
    """AdamW steps a parameter by about its rate: the trust group's rate is ``train.trust_lr``,
    without weight decay; every trainable parameter is in exactly one group."""
    cfg = small_run_config(name, lr=1e-3, trust_lr=0.25, warmup_steps=0)
    state = train.build_state(cfg, torch.device("cpu"), train.feature_source(cfg.train))
    rest, *trust = state.optimizer.param_groups
    want = state.objective.detector.trust_parameters()
    assert len(trust) == bool(want) and rest["lr"] == 1e-3  # no_collab: one group, as before
    for group in trust:
        assert [id(p) for p in group["params"]] == [id(p) for p in want]
        assert (group["lr"], group["weight_decay"]) == (0.25, 0.0)
    grouped = sorted(id(p) for g in state.optimizer.param_groups for p in g["params"])
    assert grouped == sorted(id(p) for p in state.objective.parameters() if p.requires_grad)
    if want:  # one step with every gradient 1 moves the trust by its rate
        for param in state.objective.parameters():
            param.grad = torch.ones_like(param)
        before = [p.detach().clone() for p in want]
        state.optimizer.step()
        for old, param in zip(before, want, strict=True):
            assert torch.allclose(old - param, torch.full_like(param, 0.25), atol=1e-4)
