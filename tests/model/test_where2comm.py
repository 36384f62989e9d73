"""model.methods.where2comm: Algorithm 1's rounds, budgets, zero-budget equivalence, accounting."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from model.communication.messages import round_shares, split_cells
from model.encoding.inputs import AgentInputs, CommPlan
from model.encoding.warp import bev_relative_transforms, warp_pairs
from model.fusion.attention import received_cells
from model.methods.registry import build_detector, plan_for_budget
from tests.model.conftest import random_inputs, small_model_config


def _pair(seed: int = 0):
    torch.manual_seed(seed)
    where2comm = build_detector(small_model_config("where2comm")).eval()
    no_collab = build_detector(small_model_config("no_collab")).eval()
    no_collab.load_state_dict(where2comm.state_dict())
    return where2comm, no_collab


def _with_neighbour_images(inputs: AgentInputs, seed: int) -> AgentInputs:
    images = inputs.images.clone()
    images[1:] = torch.rand(images[1:].shape, generator=torch.Generator().manual_seed(seed))
    return dataclasses.replace(inputs, images=images)


def test_zero_budget_equals_no_collaboration(inputs: AgentInputs) -> None:
    where2comm, no_collab = _pair()
    with torch.no_grad():
        silent = where2comm(inputs, plan_for_budget(where2comm, 0.0, 2)).final
        alone = no_collab(inputs, plan_for_budget(no_collab, 1.0, 2)).final
    for a, b in zip(silent, alone, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)


def test_neighbours_matter_only_when_something_is_sent(inputs: AgentInputs) -> None:
    where2comm, _ = _pair()
    changed = _with_neighbour_images(inputs, seed=5)
    with torch.no_grad():
        for budget, should_differ in ((0.0, False), (1.0, True)):
            plan = plan_for_budget(where2comm, budget, 1)
            ego = where2comm(inputs, plan).final.heatmap[0]
            ego_changed = where2comm(changed, plan).final.heatmap[0]
            assert (not torch.equal(ego, ego_changed)) == should_differ, budget


@pytest.mark.parametrize("budget", [0.0, 0.05, 1.0])
def test_skipping_silent_pairs_changes_nothing(
    inputs: AgentInputs, budget: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    where2comm, _ = _pair()
    plan = plan_for_budget(where2comm, budget, 2)
    with torch.no_grad():
        skipped = where2comm(inputs, plan)
        monkeypatch.setattr(  # resample every pair, as if each had sent something
            "model.methods.where2comm.warp_pairs",
            lambda maps, t, grid, active=None: warp_pairs(maps, t, grid),
        )
        every = where2comm(inputs, plan)
    for a, b in zip(skipped.final, every.final, strict=True):
        assert torch.equal(a, b)
    for a, b in zip(skipped.rounds, every.rounds, strict=True):
        assert torch.equal(a.attention, b.attention)


@pytest.mark.parametrize("rounds", [1, 2, 3])
def test_rounds_spend_their_share_of_the_budget(inputs: AgentInputs, rounds: int) -> None:
    where2comm, _ = _pair()
    budget = 0.25
    plan = plan_for_budget(where2comm, budget, rounds)
    total = int(budget * where2comm.num_cells)
    assert plan.cells_per_round == split_cells(total, round_shares(rounds))
    assert sum(plan.cells_per_round) == total
    with torch.no_grad():
        out = where2comm(inputs, plan)
    a, d, cells = inputs.num_agents, where2comm.channels, where2comm.num_cells
    assert len(out.rounds) == rounds
    for k, (round_out, planned) in enumerate(zip(out.rounds, plan.cells_per_round, strict=True)):
        assert round_out.masks.shape == (a, a, 1, 16, 16)
        assert round_out.attention.shape[:3] == (a, 2, a)
        assert len(round_out.comm) == a * (a - 1)  # every edge sends: no request travels alone
        for stat in round_out.comm:
            assert stat.num_cells == planned and stat.round == k
            assert stat.paper_bytes == planned * d * 4
            index_bytes = min(4 * planned, -(-cells // 8))
            # the sender's dense confidence map (the request R = 1 - C) where the next round
            # selects by it, else its confidence at the sent cells only (Eq. 3's C_j)
            confidence = cells * 4 if k + 1 < rounds else planned * 4
            assert stat.honest_bytes == planned * d * 4 + index_bytes + confidence
        # the ego's own map is never masked; neighbours get exactly the planned cells
        eye = torch.eye(a, dtype=torch.bool)
        assert torch.all(round_out.masks[eye] == 1)
        assert torch.all(round_out.masks[~eye].flatten(1).sum(1) == planned)


def test_threshold_plan_builds_the_graph_from_the_masks(inputs: AgentInputs) -> None:
    where2comm, _ = _pair()
    with torch.no_grad():
        out = where2comm(inputs, CommPlan((0, 0), threshold=1.0))  # nothing beats C = 1
    assert torch.all(out.rounds[0].graph)  # fully connected at round 0
    assert torch.equal(out.rounds[1].graph, torch.eye(inputs.num_agents, dtype=torch.bool))
    assert out.comm == []  # nothing selected, nothing sent, no request needed


def test_single_agent_and_gradients() -> None:
    where2comm, _ = _pair()
    where2comm.train()
    single = random_inputs(agents=1, seed=3)
    out = where2comm(single, plan_for_budget(where2comm, 0.5, 2))
    loss = sum(sum(t.mean() for t in m) for m, _ in out.loss_terms(1.0))
    loss.backward()
    grads = [p.grad for p in where2comm.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert out.comm == []


def test_the_comm_config_decides_the_selection(inputs: AgentInputs) -> None:
    torch.manual_seed(0)
    cfg = small_model_config("where2comm")
    topk = build_detector(cfg).eval()
    strict = dataclasses.replace(cfg.comm, selection="threshold", threshold=0.6)
    threshold = build_detector(dataclasses.replace(cfg, comm=strict)).eval()
    threshold.load_state_dict(topk.state_dict())
    plan = plan_for_budget(threshold, 1.0, 1)  # as training plans it: the config's rule
    assert plan.threshold == 0.6 and plan_for_budget(topk, 1.0, 1).threshold is None
    assert plan_for_budget(threshold, 1.0, 1, selection="topk").threshold is None  # a flag wins
    with torch.no_grad():
        sent = threshold(inputs, plan).rounds[0]
        every = topk(inputs, plan_for_budget(topk, 1.0, 1)).rounds[0]
    conf = sent.confidence  # smoothed scores above 0.6 only, never more than the budget
    smoothed = threshold.smoothing(conf)
    # [sender, receiver]: the sender's cells inside the receiver's square (receiver-aware)
    landing = received_cells(bev_relative_transforms(inputs.ego2global), topk.grid, conf)
    for stats in sent.comm:
        above = (smoothed[stats.sender] > 0.6) & landing[stats.sender, stats.receiver]
        assert stats.num_cells == int(above.sum()) < 16 * 16
    for stats in every.comm:
        assert stats.num_cells == int(landing[stats.sender, stats.receiver].sum())


def test_budgets_and_rounds_are_not_model_settings() -> None:
    from coperception_uavs.core.errors import ConfigError
    from model.config import resolve_run_config

    for key in ("model.comm.rounds=2", "model.comm.budget=0.5", "model.comm.budget_bytes=10"):
        with pytest.raises(ConfigError, match="model.comm"):
            resolve_run_config(overrides=[key])
    cfg = resolve_run_config(overrides=["model.comm.smoothing=false", "model.comm.sigma=2.0"])
    detector = build_detector(cfg.model)
    assert not detector.smoothing.enabled and detector.smoothing.sigma == 2.0


def test_only_cells_that_land_in_the_receivers_square_are_sent() -> None:
    """Two UAVs 8 m apart on x in 32 m squares of 2 m cells: 4 of 16 columns of each square lie
    outside the other's, so at the full budget each message carries 16 × 12 cells."""
    cfg = small_model_config("where2comm")
    detector = build_detector(cfg).eval()
    size, channels = detector.grid.size, detector.channels
    poses = torch.eye(4).repeat(2, 1, 1)
    poses[:, 2, 3] = 40.0
    poses[1, 0, 3] = 8.0
    features = torch.randn(2, channels, size, size, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        output = detector.collaborate(features, poses, plan_for_budget(detector, 1.0, 1))
        later = detector.collaborate(features, poses, plan_for_budget(detector, 1.0, 2))
    landed = size * (size - round(8.0 / cfg.grid.m_per_cell))
    first = [c for c in output.comm if c.round == 0]
    assert sorted((c.sender, c.receiver) for c in first) == [(0, 1), (1, 0)]
    for stats in first:
        assert stats.num_cells == landed
        assert stats.paper_bytes == landed * channels * 4
        # values, a bitmask, the confidence at the sent cells (no map: no next round)
        assert stats.honest_bytes == landed * channels * 4 + size * size // 8 + landed * 4
    # 2 rounds: 20 % then 80 % of 256 cells, 51 then 205 > 192: the second round is capped too
    assert sorted(c.num_cells for c in later.comm if c.round == 1) == [landed, landed]


@pytest.mark.parametrize("method", ["where2comm", "no_collab", "v2vnet"])
def test_scoring_decodes_the_single_maps_only_for_their_class_logits(
    inputs: AgentInputs, method: str
) -> None:
    """A pass that reads only the final maps runs the regression branches once per round (none
    for the single-agent maps, whose class logits alone feed the confidence); the single maps,
    read later, equal the head's on F⁽⁰⁾."""
    torch.manual_seed(0)
    det = build_detector(small_model_config(method)).eval()
    calls = []
    det.head.regression["offset"].register_forward_hook(lambda *_: calls.append(1))
    with torch.no_grad():
        features = det.encode(inputs)
        output = det.collaborate(features, inputs.ego2global, plan_for_budget(det, 1.0, 1))
        assert output.final is output.rounds[-1].maps
        assert len(calls) == len(output.rounds)
        expected = det.head(features)
        for a, b in zip(output.single, expected, strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_single_maps_read_later_decode_in_the_autograd_mode_of_their_pass(
    inputs: AgentInputs,
) -> None:
    """Single maps first read outside the pass's ``inference_mode`` (or inside one, for a
    training pass) come out as the pass would have made them."""
    torch.manual_seed(0)
    det = build_detector(small_model_config("where2comm"))
    plan = plan_for_budget(det, 1.0, 1)
    with torch.inference_mode():
        scored = det(inputs, plan)
    assert scored.single.heatmap.is_inference() and not scored.single.offset.requires_grad
    trained = det(inputs, plan)
    with torch.inference_mode():
        maps = trained.single
    assert maps.offset.requires_grad and not maps.offset.is_inference()
    maps.offset.sum().backward()
    assert det.head.regression["offset"][0].weight.grad is not None


@pytest.mark.parametrize("rounds", [1, 2])
def test_a_receiver_cap_keeps_each_receivers_cells_and_bytes_as_the_swarm_grows(rounds: int):
    """UAVs stacked over one point (every cell lands everywhere): with ``receiver_topk`` each
    receiver gets exactly its round's cells from all its senders together, at N = 2, 3 and 5,
    while the per-message top-k gives it N − 1 times as many."""
    cfg = small_model_config("where2comm")
    capped_cfg = dataclasses.replace(
        cfg, comm=dataclasses.replace(cfg.comm, selection="receiver_topk")
    )
    detector = build_detector(capped_cfg).eval()
    plan = plan_for_budget(detector, 0.1, rounds)
    assert plan.per_receiver and plan.cells_per_round == split_cells(25, round_shares(rounds))
    assert not plan_for_budget(detector, 0.1, rounds, selection="topk").per_receiver
    size, channels = detector.grid.size, detector.channels
    gen = torch.Generator().manual_seed(3)
    for agents in (2, 3, 5):
        poses = torch.eye(4).repeat(agents, 1, 1)
        poses[:, 2, 3] = 40.0
        features = torch.randn(agents, channels, size, size, generator=gen)
        with torch.no_grad():
            output = detector.collaborate(features, poses, plan)
            per_message = detector.collaborate(
                features, poses, plan_for_budget(detector, 0.1, rounds, selection="topk")
            )
        for k, cells in enumerate(plan.cells_per_round):
            for receiver in range(agents):
                into = [c for c in output.comm if c.round == k and c.receiver == receiver]
                assert sum(c.num_cells for c in into) == cells
                assert sum(c.paper_bytes for c in into) == cells * channels * 4
                uncapped = [c for c in per_message.comm if c.round == k and c.receiver == receiver]
                assert sum(c.num_cells for c in uncapped) == cells * (agents - 1)
