"""The paper's baselines: every registered detector runs, the full-map fusions' mechanisms and
byte counts, and late fusion's box exchange (devkit frame conversions as the oracle)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from coperception_uavs.core import geometry
from devkit.targets import Detections, bev_boxes_to_global, boxes_to_bev
from model.communication.messages import confidence_map
from model.config import (
    EncoderConfig,
    FusionConfig,
    GridConfig,
    HeadConfig,
    ModelConfig,
)
from model.encoding.inputs import AgentInputs, CommPlan
from model.encoding.warp import bev_relative_transforms
from model.fusion.attention import received_cells
from model.heads.decoder import postprocess
from model.methods.baselines import FULL_MAP_BASELINES, FullMapDetector
from model.methods.late_fusion import BoxMessage, LateFusion, exchange_boxes, transform_boxes
from model.methods.registry import METHODS, build_detector, plan_for_budget

HW = (32, 64)
S, D = 16, 16  # cells per side of the 32 m square at 2 m and the BEV channels
FULL_MAP_BYTES = S * S * D * 4
BITMASK_BYTES = S * S // 8  # honest index cost of a full map (cheaper than int32 indices)
#: The default rig: BOTTOM, FRONT, BACK, LEFT, RIGHT as (yaw, pitch) degrees.
MOUNTS = ((0, -90), (0, -45), (180, -45), (90, -45), (-90, -45))
#: (x, y, yaw) of the UAVs: overlapping 32 m squares, different headings.
PLACES = ((0.0, 0.0, 0.3), (10.0, -4.0, 1.2), (-6.0, 8.0, -2.0))


def tiny_config(method: str) -> ModelConfig:
    return ModelConfig(
        method=method,
        grid=GridConfig(range_m=32.0, m_per_cell=2.0, width_m=0.0),  # a square
        encoder=EncoderConfig(image_size=HW, image_channels=(8, 16), bev_channels=D, bev_blocks=1),
        fusion=FusionConfig(heads=4, ffn_dim=32),
        head=HeadConfig(head_channels=8),
    )


def pose(x: float, y: float, yaw: float, altitude: float = 40.0) -> np.ndarray:
    return geometry.make_transform(geometry.rpy_to_matrix(0.0, 0.0, yaw), [x, y, altitude])


def agent_inputs(places=PLACES, seed: int = 0) -> AgentInputs:
    count = len(places)
    k = geometry.intrinsic_matrix(HW[1], HW[0], 90.0)
    cams = np.stack(
        [
            geometry.make_transform(geometry.camera_mount_rotation(*m), [0.1, 0, -0.2])
            for m in MOUNTS
        ]
    )
    gen = torch.Generator().manual_seed(seed)
    return AgentInputs(
        images=torch.rand(count, len(MOUNTS), 3, *HW, generator=gen),
        intrinsics=torch.from_numpy(np.stack([np.stack([k] * len(MOUNTS))] * count)).float(),
        cam2ego=torch.from_numpy(np.stack([cams] * count)).float(),
        ego2global=torch.from_numpy(np.stack([pose(*p) for p in places])).float(),
    )


def permuted(inputs: AgentInputs, order: list[int]) -> AgentInputs:
    return AgentInputs(
        *(t[order] for t in (inputs.images, inputs.intrinsics, inputs.cam2ego, inputs.ego2global))
    )


def build(method: str, train: bool = False):
    torch.manual_seed(0)
    return build_detector(tiny_config(method)).train(train)


# --------------------------------------------------------------------------- every method
@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_registered_method_builds_runs_and_has_finite_gradients(method: str) -> None:
    detector = build(method, train=True)
    assert detector.grid.size == S and detector.num_cells == S * S and detector.channels == D
    inputs = agent_inputs()
    output = detector(inputs, plan_for_budget(detector, 1.0, 1))
    shapes = {"heatmap": len(detector.cfg.classes), "offset": 2, "log_size": 3, "z": 1, "rot": 2}
    for maps in (output.single, output.final):
        for name, channels in shapes.items():
            assert getattr(maps, name).shape == (3, channels, S, S), (method, name)
    loss = sum(w * sum(m.square().mean() for m in maps) for maps, w in output.loss_terms(1.0))
    loss.backward()
    grads = {n: p.grad for n, p in detector.named_parameters()}
    assert all(torch.isfinite(g).all() for g in grads.values() if g is not None), method
    assert grads["encoder.image_backbone.stem.0.weight"].abs().sum() > 0
    if method in FULL_MAP_BASELINES or method == "late_fusion":
        # the single-agent fusion on the ego alone: its query and trust act on neighbours only
        ego_alone = {"fusion.neighbour_logit", "fusion.query.weight", "fusion.query.bias"}
        missing = [n for n, g in grads.items() if (g is None or not g.abs().sum() > 0)]
        assert not set(missing) - ego_alone, (method, missing)


def test_baselines_share_the_where2comm_encoder_and_head() -> None:
    reference = build("where2comm").state_dict()
    for method in (*FULL_MAP_BASELINES, "late_fusion"):
        own = {k: v.shape for k, v in build(method).state_dict().items()}
        shared = {k: v.shape for k, v in reference.items() if k.startswith(("encoder.", "head."))}
        assert {k: own[k] for k in shared} == shared, method


# --------------------------------------------------------------------------- full-map fusion
@pytest.mark.parametrize("method", ["v2vnet", "disconet", "v2xvit"])
def test_dense_baselines_send_every_whole_map_once(method: str) -> None:
    with torch.no_grad():
        output = build(method)(agent_inputs(), CommPlan((5,)))  # no budget: the plan is ignored
    (round_,) = output.rounds
    assert round_.graph.all() and (round_.masks == 1).all()
    assert round_.masks.shape == (3, 3, 1, S, S)
    assert sorted((s.sender, s.receiver) for s in output.comm) == [
        (i, j) for i in range(3) for j in range(3) if i != j
    ]
    maps = 2 if method == "v2vnet" else 1  # the paper counts V2VNet's map per iteration
    for stats in output.comm:
        assert (stats.round, stats.num_cells) == (0, S * S)
        assert stats.paper_bytes == maps * FULL_MAP_BYTES
        assert stats.honest_bytes == FULL_MAP_BYTES + BITMASK_BYTES  # sent once


@pytest.mark.parametrize("method", sorted(FULL_MAP_BASELINES))
def test_permuting_neighbours_permutes_the_outputs_only(method: str) -> None:
    detector, inputs, order = build(method), agent_inputs(), [2, 0, 1]
    with torch.no_grad():
        plain = detector(inputs, CommPlan((0,))).final
        swapped = detector(permuted(inputs, order), CommPlan((0,))).final
    for name in plain._fields:
        torch.testing.assert_close(
            getattr(swapped, name), getattr(plain, name)[order], atol=1e-5, rtol=1e-4
        )


@pytest.mark.parametrize("method", sorted(FULL_MAP_BASELINES))
def test_a_single_agent_is_well_defined(method: str) -> None:
    detector = build(method)
    with torch.no_grad():
        output = detector(agent_inputs(PLACES[:1]), CommPlan((0,)))
    assert output.comm == []
    (round_,) = output.rounds
    assert round_.attention.shape[-3:] == (1, S, S) and round_.graph.tolist() == [[True]]
    assert all(torch.isfinite(m).all() and m.shape[0] == 1 for m in output.final)
    if method in ("when2com", "disconet"):  # a softmax over the ego alone: F' = F
        inputs = agent_inputs(PLACES[:1])
        with torch.no_grad():
            features = detector.encode(inputs)
            fused = detector.collab(features, bev_relative_transforms(inputs.ego2global))
        torch.testing.assert_close(fused.features, features)


#: How far from the ego's map a fresh module may start where every agent sends that map: its
#: learnt corrections' initial scale (measured: 2e-2 for V2VNet and V2X-ViT, 5e-7 for the others,
#: with map values in [0, 1]).
START_SPREAD = 0.05


@pytest.mark.parametrize("method", sorted(FULL_MAP_BASELINES))
def test_every_collaboration_module_starts_as_a_weighted_mean_of_the_maps(method: str) -> None:
    """The fair start's second half: a fresh module's map is a per-cell convex combination of
    the warped maps (up to its learnt corrections, which start small), a map the carried
    single-agent block reads. Where every agent sends the ego's own map (UAVs at one pose), any
    such combination gives that map back. (A module read through a fresh projection, a final
    layer norm or a GRU's tanh candidate does not.)"""
    detector = build(method, train=True)
    gen = torch.Generator().manual_seed(2)
    one_map = torch.rand(1, D, S, S, generator=gen).expand(3, -1, -1, -1).contiguous()
    same_pose = bev_relative_transforms(agent_inputs((PLACES[0],) * 3).ego2global)
    with torch.no_grad():
        fused = detector.collab(one_map, same_pose).features
    assert float((fused - one_map).abs().max()) <= START_SPREAD


@pytest.mark.parametrize("method", ["v2vnet", "disconet", "v2xvit"])
def test_a_neighbour_whose_square_does_not_overlap_changes_nothing(method: str) -> None:
    detector = build(method)
    far = ((500.0, 500.0, 0.7),)
    with torch.no_grad():
        pair = detector(agent_inputs(PLACES[:2]), CommPlan((0,))).final
        three = detector(agent_inputs(PLACES[:2] + far), CommPlan((0,))).final
    for name in pair._fields:
        torch.testing.assert_close(getattr(three, name)[:2], getattr(pair, name), atol=1e-5, rtol=0)


@pytest.mark.parametrize("method", ["v2vnet", "disconet", "v2xvit"])
def test_attention_weights_sum_to_one_over_the_agents_covering_a_cell(method: str) -> None:
    inputs = agent_inputs()
    with torch.no_grad():
        (round_,) = build(method)(inputs, CommPlan((0,))).rounds
    transforms = bev_relative_transforms(inputs.ego2global)
    covered = received_cells(transforms, geometry.Grid(32.0, 2.0), torch.zeros(3, 1, S, S))
    order = [[i, *(j for j in range(3) if j != i)] for i in range(3)]
    covered = torch.stack([covered[i, order[i]] for i in range(3)])[:, None, :, 0]  # [A,1,A,S,S]
    weights = round_.attention
    assert (weights[~covered.expand_as(weights)] == 0).all()
    if method == "v2vnet":  # the ego's own state (1) and the mean over covering neighbours
        assert (weights[:, :, 0] == 1).all()
        neighbours = weights[:, :, 1:].sum(2)
        assert torch.allclose(neighbours[covered[:, :, 1:].any(2)], torch.tensor(1.0))
    else:
        torch.testing.assert_close(weights.sum(2), torch.ones_like(weights.sum(2)))
    assert covered[:, :, 1:].any() and not covered.all()  # the places overlap, partly


# --------------------------------------------------------------------------- When2com
def _when2com_features(detector: FullMapDetector, inputs: AgentInputs) -> torch.Tensor:
    return detector.encoder(inputs.images, inputs.intrinsics, inputs.cam2ego, inputs.ego2global)


class FixedFeatures(nn.Module):
    """Stands in for the encoder: the given BEV features [A, D, S, S] whatever the cameras (a
    freshly initialised encoder gives nearly equal maps, hence uniform matching)."""

    def __init__(self, features: torch.Tensor):
        super().__init__()
        self.features = features

    def forward(self, *cameras: torch.Tensor) -> torch.Tensor:
        return self.features


def test_when2com_matching_is_a_general_attention_softmax() -> None:
    detector, inputs = build("when2com"), agent_inputs()
    fusion = detector.collab
    with torch.no_grad():
        code = fusion.trunk(_when2com_features(detector, inputs))
        q, k = fusion.query(code), fusion.key(code)  # [A, 32], [A, 1024]
        w = fusion.match.weight  # [1024, 32]
        scores = torch.stack([torch.stack([(w @ q[i]) @ k[j] for j in range(3)]) for i in range(3)])
        expected = torch.softmax(scores / math.sqrt(1024), dim=1)
        torch.testing.assert_close(fusion.matching(_when2com_features(detector, inputs)), expected)
    assert q.shape[1] < k.shape[1]  # the query that travels is the compact one


def _check_when2com_graph(detector: FullMapDetector, inputs: AgentInputs, threshold: float):
    with torch.no_grad():
        weights = detector.collab.matching(_when2com_features(detector, inputs))  # [recv, src]
        output = detector(inputs, CommPlan((0,)))
    kept = (weights > threshold) | torch.eye(3, dtype=torch.bool)
    (round_,) = output.rounds
    assert torch.equal(round_.graph, kept.T)  # graph[sender, receiver]
    for stats in output.comm:
        used = bool(kept[stats.receiver, stats.sender])
        assert stats.num_cells == (S * S if used else 0)
        assert stats.paper_bytes == (FULL_MAP_BYTES if used else 0)
        handshake = (32 + 1) * 4  # the receiver's query, the sender's score back
        assert stats.honest_bytes == stats.paper_bytes + (BITMASK_BYTES if used else 0) + handshake
    transforms = bev_relative_transforms(inputs.ego2global)
    covered = received_cells(transforms, geometry.Grid(32.0, 2.0), torch.zeros(3, 1, S, S))
    for i in range(3):
        order = [i, *(j for j in range(3) if j != i)]
        # renormalised per cell over the kept agents whose square covers it
        activated = (weights[i, order] * kept[i, order])[:, None, None] * covered[i, order, 0]
        want = activated / activated.sum(dim=0)  # [A, S, S]
        torch.testing.assert_close(round_.attention[i, 0], want)
    return kept


def test_when2com_keeps_edges_above_the_threshold_and_counts_handshake_bytes() -> None:
    detector, inputs = build("when2com"), agent_inputs()
    gen = torch.Generator().manual_seed(1)
    detector.encoder = FixedFeatures(torch.randn(3, D, S, S, generator=gen) * 10)
    kept = _check_when2com_graph(detector, inputs, 1 / 3)  # the default: 1/A
    assert 0 < int(kept.sum()) - 3 < 6
    with torch.no_grad():
        weights = detector.collab.matching(_when2com_features(detector, inputs))
    off_diagonal = weights[~torch.eye(3, dtype=torch.bool)]
    detector.collab.threshold = float(off_diagonal.median())  # the lower middle of six
    kept = _check_when2com_graph(detector, inputs, detector.collab.threshold)
    assert int(kept.sum()) - 3 == 3  # a sparse graph: three of the six edges


def test_when2com_with_no_neighbour_kept_is_the_single_agent_path() -> None:
    """Every score 0: a_ij = 1/3, none strictly above 1/A. The ego's own map is not scaled by
    a_ii (the activated graph is renormalised), so the fused map is F_i exactly, the single-agent
    block reads it as the ego's own, and the detector gives no_collab's outputs whatever the
    share."""
    detector, inputs = build("when2com"), agent_inputs()
    with torch.no_grad():
        detector.collab.match.weight.zero_()
        features = _when2com_features(detector, inputs)
        fused = detector.collab(features, bev_relative_transforms(inputs.ego2global))
        output = detector(inputs, CommPlan((0,)))
        single = detector.single_agent(
            features, confidence_map(output.single.heatmap), inputs.ego2global
        )
        expected = detector.head(single)
    assert torch.equal(fused.features, features)
    assert torch.equal(output.rounds[0].graph, torch.eye(3, dtype=torch.bool))
    assert sum(s.paper_bytes for s in output.comm) == 0
    assert sum(s.honest_bytes for s in output.comm) == 6 * 33 * 4
    torch.testing.assert_close(output.final.heatmap, expected.heatmap, atol=1e-5, rtol=0)


def test_when2com_trains_on_the_dense_graph() -> None:
    with torch.no_grad():
        output = build("when2com", train=True)(agent_inputs(), CommPlan((0,)))
    assert output.rounds[0].graph.all()
    assert all(s.num_cells == S * S for s in output.comm)


# --------------------------------------------------------------------------- late fusion
def test_transform_boxes_matches_the_devkit_frame_conversions() -> None:
    rng = np.random.default_rng(3)
    boxes = np.concatenate(
        [
            rng.uniform(-16, 16, (6, 2)),
            rng.uniform(0, 2, (6, 1)),
            rng.uniform(1, 5, (6, 3)),
            rng.uniform(-np.pi, np.pi, (6, 1)),
        ],
        axis=1,
    )
    poses = np.stack([pose(*p) for p in PLACES])
    transforms = bev_relative_transforms(torch.from_numpy(poses))
    for i, j in ((0, 1), (2, 0), (1, 2)):
        centres, wlh, quats = bev_boxes_to_global(boxes, poses[j])
        yaw = 2 * np.arctan2(quats[:, 3], quats[:, 0])
        expected = boxes_to_bev(centres, wlh, yaw, poses[i])
        got = transform_boxes(torch.from_numpy(boxes), transforms[i, j]).numpy()
        np.testing.assert_allclose(got[:, :6], expected[:, :6], atol=1e-9)
        np.testing.assert_allclose(np.cos(got[:, 6] - expected[:, 6]), 1.0, atol=1e-12)
        assert (got[:, 6] >= -np.pi).all() and (got[:, 6] < np.pi).all()


def _bev_box(global_xy: tuple[float, float], yaw: float, ego2global: np.ndarray) -> np.ndarray:
    return boxes_to_bev(
        np.array([[*global_xy, 0.8]]), np.array([[1.8, 4.5, 1.5]]), np.array([yaw]), ego2global
    )[0]


@pytest.mark.parametrize("neighbour_score", [0.8, 0.6])
def test_late_fusion_keeps_the_ego_box_and_drops_a_duplicate(neighbour_score: float) -> None:
    poses = np.stack([pose(0.0, 0.0, 0.3), pose(8.0, 3.0, 1.4)])
    shared, unique, far = (4.0, 2.0), (10.0, -6.0), (20.0, 12.0)  # far: only in agent 1's square
    ego = Detections(
        torch.tensor(np.stack([_bev_box(shared, 0.5, poses[0])])).float(),
        torch.tensor([0.8]),
        torch.tensor([0]),
    )
    neighbour = Detections(
        torch.tensor(np.stack([_bev_box(p, 0.5, poses[1]) for p in (shared, unique, far)])).float(),
        torch.tensor([neighbour_score, 0.7, 0.9]),
        torch.tensor([0, 0, 0]),
    )
    fusion = LateFusion(tiny_config("late_fusion"))
    ego2global = torch.from_numpy(poses).float()
    merged, _ = fusion.fuse_detections([ego, neighbour], ego2global, fusion.cfg.head.nms_iou)
    mine = merged[0]
    assert len(mine.scores) == 2
    torch.testing.assert_close(mine.boxes[0], ego.boxes[0])  # the ego's own box, untouched
    np.testing.assert_allclose(mine.boxes[1].numpy(), _bev_box(unique, 0.5, poses[0]), atol=1e-4)
    assert mine.scores.tolist() == pytest.approx([0.8, 0.7])
    _, stats = exchange_boxes([ego, neighbour], ego2global, fusion.grid)
    assert stats == [BoxMessage(0, 0, 1, 1), BoxMessage(0, 1, 0, 2)]
    assert [s.paper_bytes for s in stats] == [28, 56]  # the paper's 7 floats per box
    assert [s.honest_bytes for s in stats] == [36, 72]  # with score and class
    theirs = merged[1]  # the ego's duplicate reaches agent 1 and loses (or ties) there
    assert len(theirs.scores) == 3
    if neighbour_score == 0.8:
        torch.testing.assert_close(theirs.boxes, neighbour.boxes[[2, 0, 1]])


def test_late_fusion_trains_single_agent_and_detects_by_exchanging_boxes() -> None:
    detector, inputs = build("late_fusion"), agent_inputs()
    head = HeadConfig(head_channels=8, max_detections=6, score_threshold=0.0, nms_iou=0.1)
    with torch.inference_mode():
        output = detector(inputs, CommPlan((0,)))
        merged, comm = detector.detect(detector.encode(inputs), inputs.ego2global, head)
    assert output.rounds == [] and output.final is output.single
    assert len(merged) == 3 and {(s.sender, s.receiver) for s in comm} == {
        (j, i) for j in range(3) for i in range(3) if i != j
    }
    poses = inputs.ego2global.double().numpy()
    own = postprocess(output.single, detector.grid, 6, 0.0, 0.1)
    for stats in comm:  # the sender's boxes whose centre is in the receiver's square
        centres, _, _ = bev_boxes_to_global(own[stats.sender].boxes.numpy(), poses[stats.sender])
        local = geometry.global_to_bev_points(poses[stats.receiver], centres)
        assert stats.num_boxes == int(detector.grid.contains(local[:, :2]).sum())
        assert stats.honest_bytes == stats.num_boxes * 9 * 4
        assert stats.paper_bytes == stats.num_boxes * 7 * 4
    assert sum(s.num_boxes for s in comm) > 0
    for i in range(3):
        assert len(merged[i].scores) <= len(own[i].scores) + sum(
            s.num_boxes for s in comm if s.receiver == i
        )
