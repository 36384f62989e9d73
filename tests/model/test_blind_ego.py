"""Blind-ego mode: an ego whose own cameras are dropped (its F⁽⁰⁾ 0) detects only what its
neighbours' messages carry (``cpuav evaluate --blind-ego``, ``train.blind_ego_share``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from benchmarks import paper_benchmark
from devkit.evaluate import evaluate_frames
from model.config import GridConfig, HeadConfig, TrainConfig
from model.methods.baselines import FULL_MAP_BASELINES
from model.methods.registry import build_detector, plan_for_budget
from model.runtime.data import blinded
from model.scoring import evaluation
from model.scoring.infer import Setting, detect, detect_blind, load_detector, predict
from model.training import train
from model.training.objective import blind_agents
from tests.model.conftest import random_inputs, small_model_config, small_run_config

A = 3
#: The slow test's single-agent network's steps (Where2comm's fine-tuning: the benchmark's).
BLIND_SINGLE_STEPS = 200


def _every_peak(detector: torch.nn.Module) -> HeadConfig:
    """An untrained head scores below the default threshold: keep its 20 best peaks."""
    return replace(detector.cfg.head, score_threshold=0.0, max_detections=20)


def _features(name: str, seed: int = 0) -> tuple[torch.nn.Module, torch.Tensor, torch.Tensor]:
    torch.manual_seed(0)
    detector = build_detector(small_model_config(name)).eval()
    inputs = random_inputs(agents=A, seed=seed)
    with torch.no_grad():
        return detector, detector.encode(inputs), inputs.ego2global


def test_blinded_zeroes_one_agent_only() -> None:
    features = torch.randn(A, 4, 5, 5)
    out = blinded(features, 1)
    assert bool((out[1] == 0).all()) and torch.equal(out[[0, 2]], features[[0, 2]])
    assert bool((features[1] != 0).any())  # the input is left as it was


@pytest.mark.parametrize("name", ["no_collab", "where2comm", "late_fusion", "v2xvit"])
def test_a_blind_ego_sees_nothing_of_its_own(name: str) -> None:
    """Each ego's boxes come from a pass with its own features 0: changing them changes
    nothing; and every directed edge's message is counted once."""
    detector, features, poses = _features(name)
    plan = plan_for_budget(detector, 1.0, 1)
    head = _every_peak(detector)
    with torch.no_grad():
        boxes, comm = detect_blind(detector, features, poses, plan, head)
        other = features.clone()
        other[0] = torch.randn_like(other[0])
        again, _ = detect_blind(detector, other, poses, plan, head)
        (sighted, sighted_comm) = detect(detector, features, poses, plan, head)
        own, _ = detect(detector, blinded(features, 0), poses, plan, head)
    for field, want in own[0]._asdict().items():
        # fused for the blind ego alone: its boxes to float rounding of the whole pass's
        torch.testing.assert_close(getattr(boxes[0], field), want, atol=1e-5, rtol=0, msg=field)
        assert torch.equal(getattr(again[0], field), getattr(boxes[0], field)), field
    assert sorted((c.sender, c.receiver) for c in comm) == sorted(
        (c.sender, c.receiver) for c in sighted_comm
    )
    assert not torch.equal(sighted[0].scores, boxes[0].scores)  # its own view did count


def test_a_blind_where2comm_ego_hears_its_neighbours_and_no_collab_does_not() -> None:
    detector, features, poses = _features("where2comm")
    no_collab = build_detector(small_model_config("no_collab")).eval()
    no_collab.load_state_dict(detector.state_dict())
    with torch.no_grad():
        detector.fusion.neighbour_logit.zero_()  # Eq. 3: the neighbours weigh in fully
        other = features.clone()
        other[1:] = torch.randn_like(other[1:])
        results = {}
        for label, model in (("w2c", detector), ("none", no_collab)):
            plan = plan_for_budget(model, 1.0, 1)
            run = [
                detect_blind(model, f, poses, plan, _every_peak(model))[0][0]
                for f in (features, other)
            ]
            results[label] = not torch.equal(run[0].scores, run[1].scores)
    assert results == {"w2c": True, "none": False}


def test_blind_agents_are_drawn_per_sample_from_the_seed_and_step() -> None:
    never = TrainConfig(blind_ego_share=0.0)
    always = TrainConfig(blind_ego_share=1.0, seed=3)
    half = TrainConfig(blind_ego_share=0.5, seed=3)
    assert blind_agents(5, never, [3, 3]) == [None, None]
    drawn = [blind_agents(step, always, [3, 4]) for step in range(40)]
    assert all(a is not None and 0 <= a < 3 and 0 <= b < 4 for a, b in drawn)
    assert {a for a, _ in drawn} == {0, 1, 2}
    assert drawn == [blind_agents(step, always, [3, 4]) for step in range(40)]
    share = sum(a is not None for step in range(400) for a in blind_agents(step, half, [3]))
    assert 140 < share < 260


def _blind_recall(run_dir: Path, data: Path) -> tuple[float, int]:
    """(recall at IoU 0.3 of every ego's GT, number of GT) with every ego blind in turn."""
    detector, cfg = load_detector(run_dir, torch.device("cpu"))
    tags = evaluation.flight_tags(data, None)
    setting = Setting(1.0, 1, blind_ego=True)
    frames = []
    for prediction in predict(detector, cfg, data, "train", setting, device=torch.device("cpu")):
        frames += evaluation.frames_of(prediction, tags[prediction.sample_token])
    bins = evaluate_frames(frames)["by_visibility"].values()
    hits = sum(b["recall30"] * b["num_gt"] for b in bins if b["num_gt"])
    return hits / max(1, sum(b["num_gt"] for b in bins)), sum(b["num_gt"] for b in bins)


#: The slow test's grid and head: the discipline UAVs' squares overlap at 64 m.
BLIND_GRID = GridConfig(range_m=64.0, m_per_cell=4.0)
BLIND_HEAD = HeadConfig(head_channels=16, score_threshold=0.05)
BLIND_OPTIONS = {"shuffle_agents": False, "checkpoint_every": 1000}
#: The recall a blind ego must reach through its neighbours (no_collab's is 0). The tiny set has
#: 35 GT, so a hit is 2.9 points: measured 3/35 (Where2comm) and 4/35 (each baseline).
BLIND_RECALL = 0.05


@pytest.fixture(scope="module")
def blind_single_run(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run directory of the single-agent network every blind fine-tuning starts from."""
    single = small_run_config("no_collab", steps=BLIND_SINGLE_STEPS, lr=3e-3, **BLIND_OPTIONS)
    single = replace(single, model=replace(single.model, head=BLIND_HEAD, grid=BLIND_GRID))
    out = tmp_path_factory.mktemp("blind") / "single"
    return train.train(tiny_dataset, out, single, device="cpu").run_dir


@pytest.mark.slow
@pytest.mark.parametrize("name", ["where2comm", *FULL_MAP_BASELINES])
def test_a_blind_ego_recalls_what_its_neighbour_sees(
    name: str, blind_single_run: Path, tiny_dataset: Path, tmp_path: Path
) -> None:
    """The test that cannot pass without collaboration: a single-agent network, then each
    learned fusion fine-tuned from it at the paper benchmark's steps, rate and warm-up (a fair
    start that cannot learn in them fails here), every sample with one agent blind; both
    evaluated with every ego blind."""
    plan = paper_benchmark.FULL
    collab = small_run_config(
        name,
        steps=plan.collab_steps,
        lr=plan.collab_lr,
        warmup_steps=plan.collab_warmup,
        blind_ego_share=1.0,
        frozen_encoder=str(blind_single_run),
        **BLIND_OPTIONS,
    )
    single_model = load_detector(blind_single_run, torch.device("cpu"))[1].model
    collab = replace(collab, model=replace(single_model, method=name))
    summary = train.train(tiny_dataset, tmp_path / name, collab, device="cpu")
    alone, num_gt = _blind_recall(blind_single_run, tiny_dataset)
    together, _ = _blind_recall(summary.run_dir, tiny_dataset)
    assert num_gt > 20
    assert alone == 0.0, alone
    assert together >= BLIND_RECALL, together
    (trust,) = summary.detector.trust_parameters()  # it moved most of its way from -8
    assert bool((trust > -4).all()), trust
