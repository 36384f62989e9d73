"""Confidence, selection, graph, messages and byte counts of Where2comm's communication."""

from __future__ import annotations

import math

import pytest
import torch

from model.communication.messages import (
    CommStats,
    GaussianSmoothing,
    Message,
    budget_to_cells,
    communication_graph,
    confidence_map,
    full_map_stats,
    index_bytes,
    late_fusion_bytes,
    late_fusion_paper_bytes,
    log2_bytes,
    pack_messages,
    received_confidence,
    request_map,
    round_shares,
    select_cells,
    select_messages,
    select_threshold,
    split_cells,
    unpack_messages,
)

IDENTITY = GaussianSmoothing(3, 1.0, enabled=False)


def _ones_count(mask: torch.Tensor) -> list[int]:
    return mask.reshape(mask.shape[0], -1).sum(dim=1).long().tolist()


def test_confidence_is_sigmoid_max_over_classes_and_request_its_complement():
    logits = torch.tensor([[[[0.0, -2.0]], [[1.0, -3.0]]]])  # [1, 2, 1, 2]
    conf = confidence_map(logits)
    expected = torch.tensor([[[[1 / (1 + math.exp(-1.0)), 1 / (1 + math.exp(2.0))]]]])
    assert conf.shape == (1, 1, 1, 2)
    torch.testing.assert_close(conf, expected)
    torch.testing.assert_close(request_map(conf), 1 - expected)


def test_gaussian_smoothing_has_no_weights_and_matches_the_kernel():
    smooth = GaussianSmoothing(kernel_size=3, sigma=1.0)
    assert len(smooth.state_dict()) == 0
    assert list(smooth.parameters()) == []
    impulse = torch.zeros(1, 1, 7, 7)
    impulse[0, 0, 3, 3] = 1.0
    out = smooth(impulse)[0, 0]
    g = [math.exp(-0.5), 1.0, math.exp(-0.5)]
    norm = sum(g) ** 2
    expected = torch.tensor([[a * b / norm for b in g] for a in g], dtype=torch.float32)
    torch.testing.assert_close(out[2:5, 2:5], expected)
    assert float(out.sum()) == pytest.approx(1.0)
    constant = torch.full((2, 1, 6, 6), 0.3)
    torch.testing.assert_close(smooth(constant), constant)  # replicated borders keep the level
    score = torch.rand(2, 1, 6, 6, generator=torch.Generator().manual_seed(0))
    assert torch.equal(GaussianSmoothing(3, 1.0, enabled=False)(score), score)


@pytest.mark.parametrize(("kernel_size", "sigma"), [(0, 1.0), (4, 1.0), (3, 0.0)])
def test_gaussian_smoothing_rejects_bad_parameters(kernel_size, sigma):
    with pytest.raises(ValueError):
        GaussianSmoothing(kernel_size, sigma)


def test_select_cells_returns_exactly_k_top_cells():
    gen = torch.Generator().manual_seed(1)
    score = torch.rand(4, 1, 8, 8, generator=gen)
    for k in (0, 1, 7, 64):
        mask = select_cells(score, k)
        assert _ones_count(mask) == [k] * 4
        assert set(mask.unique().tolist()) <= {0.0, 1.0}
        for n in range(4):
            top = torch.argsort(score[n].reshape(-1), descending=True)[:k]
            assert set(torch.nonzero(mask[n].reshape(-1)).reshape(-1).tolist()) == set(top.tolist())
    per_map = select_cells(score, torch.tensor([0, 3, 10, 64]))
    assert _ones_count(per_map) == [0, 3, 10, 64]


def test_select_cells_breaks_ties_by_lower_flat_index():
    score = torch.tensor([3.0, 1.0, 3.0, 3.0, 2.0, 3.0]).reshape(1, 1, 2, 3)
    mask = select_cells(score, 2).reshape(-1)
    assert mask.tolist() == [1, 0, 1, 0, 0, 0]
    flat = select_cells(torch.zeros(1, 1, 4, 4), 5).reshape(-1)
    assert flat.tolist() == [1.0] * 5 + [0.0] * 11


@pytest.mark.parametrize("num_cells", [-1, 17, torch.tensor([1, 2, 3])])
def test_select_cells_rejects_bad_counts(num_cells):
    with pytest.raises(ValueError):
        select_cells(torch.zeros(2, 1, 4, 4), num_cells)


def test_select_threshold_is_strict():
    score = torch.tensor([0.1, 0.5, 0.7]).reshape(1, 1, 1, 3)
    assert select_threshold(score, 0.5).reshape(-1).tolist() == [0.0, 0.0, 1.0]


def test_budget_to_cells_from_a_fraction():
    assert budget_to_cells(0.1, 9216) == 921
    assert budget_to_cells(0.29, 100) == 29  # 0.29 * 100 = 28.999999999999996 in floats
    assert budget_to_cells(0.0, 100) == 0
    assert budget_to_cells(1.0, 100) == 100
    with pytest.raises(ValueError):
        budget_to_cells(1.5, 100)


def test_round_shares_follow_the_paper_and_sum_to_one():
    assert round_shares(1) == (1.0,)
    assert round_shares(2) == pytest.approx((0.2, 0.8))
    assert round_shares(3) == pytest.approx((0.2, 0.6, 0.2))
    assert round_shares(4) == pytest.approx((0.2, 0.6, 0.2 * 2 / 3, 0.2 / 3))
    five = round_shares(5)
    assert sum(five) == pytest.approx(1.0)
    assert five[2] > five[3] > five[4]
    assert five[3] == pytest.approx(five[2] / 2)
    with pytest.raises(ValueError):
        round_shares(0)


def test_split_cells_sums_exactly():
    assert split_cells(10, (0.2, 0.6, 0.2)) == (2, 6, 2)
    assert split_cells(7, (0.2, 0.6, 0.2)) == (2, 4, 1)  # 1.4, 4.2, 1.4: the tie goes first
    assert split_cells(0, (0.2, 0.8)) == (0, 0)
    for total in range(50):
        assert sum(split_cells(total, round_shares(4))) == total


def test_round_zero_selection_is_top_k_of_smoothed_confidence_for_every_receiver():
    gen = torch.Generator().manual_seed(2)
    conf = torch.rand(3, 1, 8, 8, generator=gen)
    smooth = GaussianSmoothing(3, 1.0)
    masks = select_messages(conf, None, smooth, num_cells=5)
    assert masks.shape == (3, 3, 1, 8, 8)
    expected = select_cells(smooth(conf), 5)
    for i in range(3):
        assert torch.equal(masks[i, i], torch.ones(1, 8, 8))  # the ego is never masked
        for j in range(3):
            if i != j:
                assert torch.equal(masks[i, j], expected[i])
                assert int(masks[i, j].sum()) == 5


def test_requested_cell_wins_over_an_equally_confident_unrequested_one():
    conf = torch.full((3, 1, 4, 4), 0.1)
    conf[0, 0, 0, 0] = conf[0, 0, 3, 3] = 0.9  # two equally confident cells of sender 0
    requests = torch.zeros(3, 3, 1, 4, 4)
    requests[0, 1, 0, 3, 3] = 1.0  # receiver 1 asks for the later cell (loses the index tie)
    requests[0, 2, 0, 0, 0] = 1.0  # receiver 2 asks for the earlier one
    masks = select_messages(conf, requests, IDENTITY, num_cells=1)
    assert torch.nonzero(masks[0, 1].reshape(-1)).reshape(-1).tolist() == [15]
    assert torch.nonzero(masks[0, 2].reshape(-1)).reshape(-1).tolist() == [0]
    round_zero = select_messages(conf, None, IDENTITY, num_cells=1)
    assert torch.nonzero(round_zero[0, 1].reshape(-1)).reshape(-1).tolist() == [0]
    smoothed = select_messages(conf, requests, GaussianSmoothing(3, 1.0), num_cells=1)
    assert torch.nonzero(smoothed[0, 1].reshape(-1)).reshape(-1).tolist() == [15]


def test_select_messages_per_sender_budgets_and_threshold_mode():
    gen = torch.Generator().manual_seed(4)
    conf = torch.rand(3, 1, 6, 6, generator=gen)
    requests = torch.rand(3, 3, 1, 6, 6, generator=gen)
    masks = select_messages(conf, requests, IDENTITY, num_cells=torch.tensor([0, 2, 9]))
    counts = masks.reshape(3, 3, -1).sum(dim=2).long()
    assert counts.tolist() == [[36, 0, 0], [2, 36, 2], [9, 9, 36]]
    by_threshold = select_messages(conf, requests, IDENTITY, 36, threshold=0.3)
    expected = (conf[:, None] * requests > 0.3).float()
    off_diagonal = ~torch.eye(3, dtype=torch.bool)
    assert torch.equal(by_threshold[off_diagonal], expected[off_diagonal])
    assert torch.equal(by_threshold[~off_diagonal], torch.ones(3, 1, 6, 6))


def _joint_top_cells(score: torch.Tensor, receiver: int, cells: int) -> set[tuple[int, int]]:
    """(sender, flat cell) of the ``cells`` best scores in [A(i), A(j), 1, H, W] that reach
    ``receiver`` from its senders, by a plain Python sort (ties: lower sender, lower cell)."""
    pool = [
        (-float(value), sender, cell)
        for sender in range(score.shape[0])
        if sender != receiver
        for cell, value in enumerate(score[sender, receiver].reshape(-1).tolist())
    ]
    return {(sender, cell) for _, sender, cell in sorted(pool)[:cells]}


@pytest.mark.parametrize("with_requests", [False, True])
def test_receiver_cap_takes_the_best_cells_over_all_senders(with_requests: bool):
    gen = torch.Generator().manual_seed(11)
    a, side, cells = 4, 6, 7
    conf = torch.rand(a, 1, side, side, generator=gen)
    requests = torch.rand(a, a, 1, side, side, generator=gen) if with_requests else None
    masks = select_messages(conf, requests, IDENTITY, cells, per_receiver=True)
    score = conf[:, None] * requests if with_requests else conf[:, None].expand(a, a, 1, side, side)
    for j in range(a):
        assert torch.equal(masks[j, j], torch.ones(1, side, side))
        taken = {
            (i, int(c)) for i in range(a) if i != j for c in torch.nonzero(masks[i, j].reshape(-1))
        }
        assert taken == _joint_top_cells(score, j, cells)  # exactly `cells`, over all senders
    per_receiver = select_messages(
        conf, requests, IDENTITY, torch.tensor([0, 3, 5, 36]), per_receiver=True
    )
    received = per_receiver.reshape(a, a, -1).sum(dim=2).long()
    off_diagonal = ~torch.eye(a, dtype=torch.bool)
    assert (received * off_diagonal).sum(dim=0).tolist() == [0, 3, 5, 36]


def test_receiver_cap_of_two_agents_is_the_per_message_selection():
    gen = torch.Generator().manual_seed(12)
    conf = torch.rand(2, 1, 8, 8, generator=gen)
    requests = torch.rand(2, 2, 1, 8, 8, generator=gen)
    landing = torch.rand(2, 2, 1, 8, 8, generator=gen) > 0.3
    for reqs in (None, requests):
        for cells in (0, 5, 64):
            for lands in (None, landing):
                capped = select_messages(
                    conf, reqs, IDENTITY, cells, None, lands, per_receiver=True
                )
                assert torch.equal(
                    capped, select_messages(conf, reqs, IDENTITY, cells, None, lands)
                )


def test_receiver_cap_sends_only_landing_cells_and_those_first():
    conf = torch.rand(3, 1, 4, 4, generator=torch.Generator().manual_seed(13))
    conf[1, 0, 2, 2] = conf[2, 0, 0, 0] = 1.0  # each sender's best cell lies outside
    landing = torch.zeros(3, 3, 1, 4, 4, dtype=torch.bool)
    landing[1, 0, 0, 0, :2] = True  # sender 1 has 2 cells in receiver 0's square, sender 2 one
    landing[2, 0, 0, 3, 3] = True
    masks = select_messages(conf, None, IDENTITY, 5, landing=landing, per_receiver=True)
    assert torch.equal(masks[1:, 0], landing[1:, 0].float())  # all 3 that land, nothing else
    one = select_messages(conf, None, IDENTITY, 1, landing=landing, per_receiver=True)
    landed = {(1, 0): conf[1, 0, 0, 0], (1, 1): conf[1, 0, 0, 1], (2, 15): conf[2, 0, 3, 3]}
    best = max(landed, key=lambda key: float(landed[key]))
    sent = {(i, int(c)) for i in (1, 2) for c in torch.nonzero(one[i, 0].reshape(-1))}
    assert sent == {best}  # the best cell that lands, not the best cell


def test_threshold_selection_is_capped_by_the_budget():
    gen = torch.Generator().manual_seed(7)
    conf = torch.rand(2, 1, 6, 6, generator=gen)
    above = int((conf[0] > 0.5).sum())
    assert above > 4
    capped = select_messages(conf, None, IDENTITY, 4, threshold=0.5)
    assert int(capped[0, 1].sum()) == 4  # the 4 best of the cells above the threshold
    assert torch.equal(capped[0, 1], select_cells(conf, 4)[0])
    loose = select_messages(conf, None, IDENTITY, 36, threshold=0.5)
    assert int(loose[0, 1].sum()) == above
    high = select_messages(conf, None, IDENTITY, 36, threshold=float(conf[0].max()))
    assert int(high[0, 1].sum()) == 0  # strictly above: the maximum itself is not sent


def test_graph_is_full_at_round_zero_and_follows_the_masks_after():
    masks = torch.zeros(3, 3, 1, 4, 4)
    masks[0, 1, 0, 2, 2] = 1.0
    masks[2, 0, 0, 0, 1] = 1.0
    assert communication_graph(masks, 0).all()
    graph = communication_graph(masks, 1)
    expected = torch.tensor([[True, True, False], [False, True, False], [True, False, True]])
    assert torch.equal(graph, expected)
    random_masks = torch.rand(4, 4, 1, 5, 5, generator=torch.Generator().manual_seed(5)) > 0.97
    graph = communication_graph(random_masks.float(), 2)
    for i in range(4):
        for j in range(4):
            assert bool(graph[i, j]) == (i == j or bool(random_masks[i, j].any()))


def test_pack_unpack_round_trip():
    gen = torch.Generator().manual_seed(6)
    features = torch.randn(2, 8, 5, 5, generator=gen)
    features[1, :, 1, 1] = 0.0  # a selected cell whose features are all zero still travels
    confidence = torch.rand(2, 1, 5, 5, generator=gen)
    sent = torch.zeros(2, 2, 1, 5, 5)
    for r, c in [(0, 3), (1, 1), (4, 0), (2, 2)]:
        sent[1, 0, 0, r, c] = 1.0
    pairs = torch.tensor([[False, False], [True, False]])
    (message,) = pack_messages(sent, features, confidence, 2, pairs, with_map=True)
    assert (message.sender, message.receiver, message.round) == (1, 0, 2)
    assert message.indices.dtype == torch.int64 and message.values.dtype == torch.float32
    assert message.indices.tolist() == [3, 6, 12, 20]  # row-major, ascending
    assert message.values.shape == (4, 8) and message.num_cells == 4
    assert torch.equal(message.values[0], features[1, :, 0, 3])
    assert torch.equal(message.confidence_map, confidence[1].flatten())
    assert torch.equal(message.cell_confidence, confidence[1].flatten()[[3, 6, 12, 20]])
    (no_map,) = pack_messages(sent, features, confidence, 2, pairs, with_map=False)
    assert no_map.confidence_map is None and torch.equal(no_map.values, message.values)
    held = unpack_messages([no_map], features, confidence)  # [A(receiver), A(sender), D + 2]
    assert torch.equal(held, unpack_messages([message], features, confidence))
    assert torch.equal(held[0, 1, :8], features[1] * sent[1, 0])
    assert torch.equal(held[0, 1, 8:9], sent[1, 0])
    assert torch.equal(held[0, 1, 9:], confidence[1] * sent[1, 0])  # read at the sent cells
    assert torch.equal(held[1, 0], torch.zeros(10, 5, 5))  # nothing went 0 -> 1
    for i in range(2):
        assert torch.equal(held[i, i], torch.cat([features[i], torch.ones(1, 5, 5), confidence[i]]))
    conf = received_confidence([message], confidence)
    assert torch.equal(conf[0, 1], confidence[1]) and torch.equal(conf[1, 0], torch.zeros(1, 5, 5))


def test_message_bytes_by_hand():
    def message(cells: int, with_map: bool, channels: int = 64, size: int = 96 * 96) -> Message:
        dense = torch.zeros(size) if with_map else None
        values, at_cells = torch.zeros(cells, channels), torch.zeros(cells)
        return Message(0, 1, 0, size, torch.arange(cells), values, at_cells, dense)

    dense = 9216 * 4  # the whole confidence map, where a next round selects by it
    assert message(10, True).stats() == CommStats(0, 0, 1, 10, 2560, 2560 + 40 + dense)
    assert message(10, False).stats() == CommStats(0, 0, 1, 10, 2560, 2560 + 40 + 40)
    # bitmask cheaper than 1000 int32 indices
    assert message(1000, True).stats().honest_bytes == 256000 + 1152 + dense
    assert message(0, True).stats() == CommStats(0, 0, 1, 0, 0, dense)  # a request alone
    # budget 0.001 of the default 96 x 176 grid at 64 channels: 16 cells. The dense map was
    # 94 % of such a message's 71,744 bytes; without it the message takes 4,224.
    cells = budget_to_cells(0.001, 96 * 176)
    small, with_map = message(cells, False, size=96 * 176), message(cells, True, size=96 * 176)
    assert cells == 16 and small.stats().honest_bytes == 16 * 64 * 4 + 64 + 64 == 4224
    assert with_map.stats().honest_bytes == 4160 + 96 * 176 * 4 == 71744
    assert index_bytes(0, 9216) == 0 and index_bytes(3, 16) == 2


def test_log2_bytes_and_late_fusion_bytes():
    assert log2_bytes(256) == 8.0  # 1 cell × 64 channels × 32 / 8
    assert log2_bytes(100 * 64 * 4) == pytest.approx(math.log2(25600))
    assert log2_bytes(0) == 0.0
    with pytest.raises(ValueError):
        log2_bytes(-1)
    assert late_fusion_bytes(5) == 5 * 9 * 4 and late_fusion_bytes(0) == 0
    assert late_fusion_paper_bytes(100) == 100 * 7 * 4 and late_fusion_paper_bytes(0) == 0
    # the paper's late-fusion volume: 20 edges x 100 boxes x 7 floats x 4 bytes = 15.77 log2
    assert log2_bytes(20 * 100 * 7 * 4) == pytest.approx(15.77, abs=0.01)


def test_full_map_stats_count_every_directed_edge():
    graph = torch.tensor([[True, False, True], [True, True, True], [False, True, True]])
    stats = full_map_stats(graph, channels=8, total_cells=16, control_floats=3)
    assert [(s.sender, s.receiver) for s in stats] == [
        (0, 1),
        (0, 2),
        (1, 0),
        (1, 2),
        (2, 0),
        (2, 1),
    ]
    by_edge = {(s.sender, s.receiver): s for s in stats}
    assert by_edge[0, 2] == CommStats(0, 0, 2, 16, 16 * 8 * 4, 16 * 8 * 4 + 2 + 12)
    assert by_edge[0, 1] == CommStats(0, 0, 1, 0, 0, 12)  # no map, the handshake still travels
