"""Where2comm's forward pass sends real messages: it equals the dense masked-map computation it
replaced (outputs, attention, gradients) and its bytes are those of the packed tensors."""

from __future__ import annotations

import pytest
import torch

from model.communication.messages import (
    communication_graph,
    confidence_map,
    request_map,
    select_messages,
    unpack_messages,
)
from model.encoding.inputs import CommPlan
from model.encoding.warp import (
    bev_relative_transforms,
    sensor_distances,
    transport_pairs,
    warp_to_ego,
)
from model.fusion.attention import ego_first, received_cells
from model.methods.detector import CollabOutput
from model.methods.registry import build_detector, plan_for_budget
from tests.model.conftest import random_inputs, small_model_config


def dense_collaborate(det, features: torch.Tensor, ego2global: torch.Tensor, plan: CommPlan):
    """The dense path Where2comm ran before messages (at 1e0ad54): masked maps carried whole.
    Returns the CollabOutput's single maps, and (maps, masks, graph, attention) per round."""
    output = CollabOutput(det.head, features)
    transforms = bev_relative_transforms(ego2global)
    distance = ego_first(sensor_distances(ego2global, det.grid)).to(features.dtype)
    request, rounds, d = None, [], det.channels
    landing = received_cells(transforms, det.grid, features)  # receiver-aware selection
    for k, cells in enumerate(plan.cells_per_round):
        logits = output.single.heatmap if k == 0 else det.head(features).heatmap
        confidence = confidence_map(logits)
        requests = None if request is None else warp_to_ego(request, transforms, det.grid)
        masks = select_messages(
            confidence.detach(), requests, det.smoothing, cells, plan.threshold, landing
        )
        graph = communication_graph(masks, k)
        sent = masks * graph[:, :, None, None, None].to(masks.dtype)
        payload = torch.cat(
            [features[:, None] * sent, sent, confidence[:, None].expand_as(sent)], dim=2
        )
        active = sent.flatten(2).amax(dim=2).T > 0
        pairs = payload.transpose(0, 1)
        carried = torch.cat([pairs[:, :, :d], pairs[:, :, d + 1 :]], dim=2)
        values, arrived = transport_pairs(
            carried, pairs[:, :, d : d + 1], transforms, det.grid, active
        )
        values, received = ego_first(values), ego_first(arrived.to(features.dtype))
        fused = det.fusion(values[:, :, :d], received, values[:, :, d:], distance)
        features = fused.fused
        rounds.append((det.head(features), masks, graph, fused.attention))
        request = request_map(confidence.detach())
    return output.single, rounds


CASES = [(1.0, 1, None), (0.1, 2, None), (0.3, 3, None), (0.004, 2, None), (1.0, 2, 0.4)]


def _case(budget: float, rounds: int, threshold: float | None):
    """A 4-agent sample, a detector and its plan (threshold selection when one is given)."""
    torch.manual_seed(0)
    det = build_detector(small_model_config("where2comm"))
    inputs = random_inputs(agents=4, seed=2)
    selection = "topk" if threshold is None else "threshold"
    return det, inputs, plan_for_budget(det, budget, rounds, selection, threshold)


@pytest.mark.parametrize(("budget", "rounds", "threshold"), CASES)
def test_messages_equal_the_dense_path(budget: float, rounds: int, threshold) -> None:
    det, inputs, plan = _case(budget, rounds, threshold)
    det.train()
    # in float64: the two paths sum the same gradients in another order (the round's class
    # logits serve both its confidence and its maps), which float32 resolves only to ~1e-5
    features = det.encode(inputs).detach().double()
    det = det.double()
    ego2global = inputs.ego2global.double()
    grads = []
    outputs = []
    for run in (dense_collaborate, None):
        x = features.clone().requires_grad_(True)
        if run is None:
            out = det.collaborate(x, ego2global, plan)
            per_round = [(r.maps, r.masks, r.graph, r.attention) for r in out.rounds]
        else:
            _, per_round = run(det, x, ego2global, plan)
        loss = sum(m.heatmap.square().sum() + m.offset.sum() for m, *_ in per_round)
        det.zero_grad()
        loss.backward()
        grads.append([x.grad] + [p.grad.clone() for p in det.parameters() if p.grad is not None])
        outputs.append(per_round)
    for (maps_a, masks_a, graph_a, att_a), (maps_b, masks_b, graph_b, att_b) in zip(
        *outputs, strict=True
    ):
        assert torch.equal(masks_a, masks_b) and torch.equal(graph_a, graph_b)
        for a, b in zip(maps_a, maps_b, strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
        torch.testing.assert_close(att_a, att_b, rtol=0, atol=1e-6)
    assert len(grads[0]) == len(grads[1])
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(("budget", "rounds", "threshold"), CASES)
def test_bytes_are_those_of_the_packed_messages(budget: float, rounds: int, threshold) -> None:
    det, inputs, plan = _case(budget, rounds, threshold)
    det.eval()
    with torch.no_grad():
        out = det(inputs, plan)
        _, dense = dense_collaborate(det, det.encode(inputs), inputs.ego2global, plan)
    d, cells = det.channels, det.num_cells
    for k, (round_out, (_, masks, graph, _)) in enumerate(zip(out.rounds, dense, strict=True)):
        # the dense confidence map travels only where the next round selects by it
        dense_map = k + 1 < rounds and plan.cells_per_round[k + 1] > 0
        sent = (masks * graph[:, :, None, None, None]).flatten(2).sum(2).long()  # [A, A]
        sent.fill_diagonal_(0)
        by_edge = {(s.sender, s.receiver): s for s in round_out.comm}
        # the paper's bytes are the dense path's: |M| x D x 4 on every edge that sent cells
        assert sum(s.paper_bytes for s in round_out.comm) == int(sent.sum()) * d * 4
        for (i, j), count in {(i, j): int(sent[i, j]) for i in range(4) for j in range(4)}.items():
            if count:
                stats = by_edge[i, j]
                index = min(4 * count, -(-cells // 8))
                assert (stats.num_cells, stats.round) == (count, k)
                # values, indices, the map if it travels, else the confidence at the sent cells
                confidence = cells * 4 if dense_map else count * 4
                assert stats.honest_bytes == count * d * 4 + index + confidence
            elif (i, j) in by_edge:  # a request alone: j selects for i next round
                assert dense_map and by_edge[i, j].honest_bytes == cells * 4


def test_receiver_holds_exactly_what_was_packed() -> None:
    torch.manual_seed(1)
    det = build_detector(small_model_config("where2comm")).eval()
    inputs = random_inputs(agents=3, seed=4)
    plan = plan_for_budget(det, 0.05, 1)
    features = det.encode(inputs).detach()
    captured = {}

    def keep(messages, feats, conf):
        captured.update(messages=messages, features=feats, confidence=conf)
        return unpack_messages(messages, feats, conf)

    with torch.no_grad(), pytest.MonkeyPatch.context() as patch:
        patch.setattr("model.methods.where2comm.unpack_messages", keep)
        det.collaborate(features, inputs.ego2global, plan)
    messages = captured["messages"]
    assert len(messages) == 3 * 2
    held = unpack_messages(messages, features, captured["confidence"])
    s, d = det.grid.size, det.channels
    for m in messages:
        assert m.indices.dtype == torch.int64 and m.values.dtype == torch.float32
        assert m.values.shape == (plan.cells_per_round[0], d)
        assert torch.all(m.indices[1:] > m.indices[:-1])  # ascending, row-major
        assert torch.equal(m.values, features[m.sender].flatten(1)[:, m.indices].T)
        mask = torch.zeros(s * s)
        mask[m.indices] = 1.0
        slot = held[m.receiver, m.sender]
        assert torch.equal(slot[d].flatten(), mask)
        assert torch.equal(slot[:d].flatten(1), features[m.sender].flatten(1) * mask)
        assert m.stats().paper_bytes == m.values.numel() * 4
        # 1 round: the receiver reads the sender's confidence at the sent cells only (Eq. 3)
        conf = captured["confidence"][m.sender].flatten()
        assert m.confidence_map is None and torch.equal(m.cell_confidence, conf[m.indices])
        assert torch.equal(slot[d + 1].flatten(), conf * mask)
        k = m.num_cells
        assert m.stats().honest_bytes == k * d * 4 + min(4 * k, -(-s * s // 8)) + k * 4
    for i in range(3):
        assert torch.equal(held[i, i, :d], features[i])
