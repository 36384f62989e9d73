"""model.runtime.data's feature sources: cached frozen-encoder features are an option of the one
trainer and the one predictor, with the same losses, gradients and detections."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from devkit.torch_dataset import CollabDetectionDataset, collate
from model.config import RunConfig
from model.methods.registry import build_detector, plan_for_budget
from model.runtime import checkpoint
from model.runtime.data import CachedFeatures, EncoderFeatures, dataset_config
from model.scoring.infer import Setting, predict
from model.training import train
from tests.model.conftest import small_model_config, small_run_config

#: Noise and agent shuffling on, so the cache must serve every draw of them.
NOISY = {"loc_noise_std_m": 0.5, "loc_noise_std_deg": 3.0, "shuffle_agents": True}
CPU = torch.device("cpu")


@pytest.fixture(scope="module")
def backbone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A no_collab checkpoint with random weights (what a frozen encoder comes from)."""
    path = tmp_path_factory.mktemp("backbone") / checkpoint.LATEST
    torch.manual_seed(5)
    detector = build_detector(small_model_config("no_collab"))
    checkpoint.save(path, small_run_config("no_collab"), 1, detector.state_dict(), {})
    return path


def _frozen_config(backbone: Path, cached: bool, **train_options: object) -> RunConfig:
    cfg = small_run_config("where2comm", **{**NOISY, **train_options})
    return replace(
        cfg, train=replace(cfg.train, frozen_encoder=str(backbone), cache_features=cached)
    )


def _loss_and_gradients(cfg: RunConfig, data: Path, source) -> tuple[float, dict]:
    state = train.build_state(cfg, torch.device("cpu"), source)
    checkpoint.load_backbone(state.objective.detector, train.starting_checkpoint(cfg))
    base = CollabDetectionDataset(data, "train", dataset_config(cfg))
    items = source.dataset(base, state.objective.detector, torch.device("cpu"))
    batch = collate([items[0], items[1]])
    plans = [plan_for_budget(state.objective.detector, 0.3, 2)] * 2
    state.objective.train()
    loss, _ = state.objective(batch, plans)
    names = [n for n, p in state.objective.named_parameters() if p.requires_grad]
    grads = torch.autograd.grad(loss, [p for p in state.objective.parameters() if p.requires_grad])
    return float(loss.detach()), dict(zip(names, grads, strict=True))


@pytest.mark.parametrize("max_agents", [0, 1])  # 1: the cache holds agents an item leaves out
def test_a_cached_step_equals_an_end_to_end_step_on_a_frozen_encoder(
    tiny_dataset: Path, backbone: Path, max_agents: int
) -> None:
    end_to_end = _loss_and_gradients(
        _frozen_config(backbone, cached=False, max_agents=max_agents),
        tiny_dataset,
        EncoderFeatures(frozen=True),
    )
    cfg = _frozen_config(backbone, cached=True, max_agents=max_agents)
    source = CachedFeatures()  # filled under other draws of noise and agents: it serves them all
    other = dataset_config(replace(cfg, train=replace(cfg.train, seed=cfg.train.seed + 1)))
    detector = build_detector(cfg.model)
    checkpoint.load_backbone(detector, checkpoint.load(backbone))
    source.dataset(CollabDetectionDataset(tiny_dataset, "train", other), detector, CPU)
    cached = _loss_and_gradients(cfg, tiny_dataset, source)
    assert end_to_end[0] == pytest.approx(cached[0], rel=1e-5)
    assert end_to_end[1].keys() == cached[1].keys()
    assert not any(name.startswith("encoder.") for name in cached[1])  # the encoder is frozen
    for name, grad in end_to_end[1].items():
        torch.testing.assert_close(cached[1][name], grad, rtol=1e-4, atol=1e-6, msg=name)
    assert any(g.abs().sum() > 0 for g in cached[1].values())


def test_cached_training_equals_end_to_end_training_in_batches_and_workers(
    tiny_dataset: Path, backbone: Path, tmp_path: Path
) -> None:
    runs = {}
    for cached in (False, True):
        cfg = _frozen_config(backbone, cached, steps=2, batch_size=2, workers=1)
        runs[cached] = train.train(tiny_dataset, tmp_path / f"run{cached}", cfg, device="cpu")
    a, b = (checkpoint.load(runs[c].run_dir) for c in (False, True))
    assert a.step == b.step == 2
    frozen = torch.load(backbone, weights_only=True)["model"]
    for key in a.model:
        torch.testing.assert_close(b.model[key], a.model[key], rtol=1e-4, atol=1e-5, msg=key)
        if key.startswith("encoder."):
            assert torch.equal(b.model[key], frozen[key]), key
    assert runs[True].last_loss == pytest.approx(runs[False].last_loss, rel=1e-4)


def test_a_frozen_source_needs_a_frozen_encoder(tiny_dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(train.TrainingError, match="frozen"):
        train.train(tiny_dataset, tmp_path / "r", small_run_config(), features=CachedFeatures())


def test_the_predictor_on_cached_features_gives_the_same_detections(
    tiny_dataset: Path, backbone: Path
) -> None:
    cfg = small_run_config("where2comm")
    detector = build_detector(cfg.model).eval()
    checkpoint.load_backbone(detector, checkpoint.load(backbone))
    setting = Setting(budget=0.2, rounds=2, loc_noise_m=0.4)
    cache = CachedFeatures()
    common = {"device": torch.device("cpu")}
    plain = list(predict(detector, cfg, tiny_dataset, "val", setting, **common))
    for _ in range(2):  # the second pass reuses the cache
        cached = list(
            predict(detector, cfg, tiny_dataset, "val", setting, features=cache, **common)
        )
        assert [p.sample_token for p in cached] == [p.sample_token for p in plain]
        for p, q in zip(plain, cached, strict=True):
            assert [s.paper_bytes for s in p.comm] == [s.paper_bytes for s in q.comm]
            for d, e in zip(p.detections, q.detections, strict=True):
                torch.testing.assert_close(e.boxes, d.boxes, rtol=1e-4, atol=1e-4)
                torch.testing.assert_close(e.scores, d.scores, rtol=1e-4, atol=1e-5)


def test_a_non_finite_loss_on_cached_features_is_the_training_error(
    tiny_dataset: Path, backbone: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from model.training import objective

    forward = objective.TrainingObjective.forward

    def poisoned(self, batch, plans, blind=None, late=None):
        loss, parts = forward(self, batch, plans, blind, late)
        return loss * float("nan"), parts

    monkeypatch.setattr(objective.TrainingObjective, "forward", poisoned)
    with pytest.raises(train.TrainingError, match="non-finite at step 1"):
        train.train(tiny_dataset, tmp_path / "run", _frozen_config(backbone, True), device="cpu")
    assert not (tmp_path / "run" / checkpoint.LATEST).exists()


def test_init_from_starts_from_the_backbone_and_trains_the_encoder(
    tiny_dataset: Path, backbone: Path, tmp_path: Path
) -> None:
    cfg = small_run_config("early_fusion", steps=1)
    cfg = replace(cfg, train=replace(cfg.train, init_from=str(backbone)))
    summary = train.train(tiny_dataset, tmp_path / "run", cfg, device="cpu")
    start = checkpoint.load(backbone).model
    trained = summary.detector.state_dict()
    encoder = [k for k in trained if k.startswith("encoder.") and trained[k].is_floating_point()]
    assert encoder and all(k in start for k in encoder)
    # one step moved the encoder away from the backbone it started from (end to end) ...
    assert any(not torch.equal(trained[k], start[k]) for k in encoder)
    # ... by one small step from the backbone, not from fresh random weights
    torch.manual_seed(99)
    fresh = build_detector(cfg.model).state_dict()
    moved = sum(float((trained[k] - start[k]).abs().sum()) for k in encoder)
    assert moved < 0.1 * sum(float((trained[k] - fresh[k]).abs().sum()) for k in encoder)


def test_init_from_and_frozen_encoder_together_are_refused(backbone: Path) -> None:
    from coperception_uavs.core.errors import ConfigError

    with pytest.raises(ConfigError, match="train.init_from"):
        replace(
            small_run_config("no_collab").train,
            init_from=str(backbone),
            frozen_encoder=str(backbone),
        )
