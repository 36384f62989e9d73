"""model.methods.early_fusion: the ceiling lifts the whole swarm's cameras into each ego's grid."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.errors import UserError
from devkit.torch_dataset import CollabDetectionDataset
from model.communication.messages import image_honest_bytes, image_paper_bytes
from model.encoding.encoder import GroundPlaneLifting
from model.encoding.inputs import AgentInputs, CommPlan
from model.methods.early_fusion import (
    EarlyFusion,
    cameras_in_ego_frames,
    lift_all_cameras,
)
from model.methods.registry import build_detector
from model.methods.where2comm import Where2comm
from model.runtime.data import CachedFeatures, dataset_config
from model.scoring.infer import Setting, detect, load_detector, predict
from model.training import train
from tests.model.conftest import random_inputs, small_model_config, small_run_config

#: A 48 m square at 2 m per cell, 40 × 80 images, two cameras per agent (BOTTOM, FRONT).
GRID = geometry.Grid(48.0, 2.0)
HW = (40, 80)
MOUNTS = ((0, -90), (0, -45))


def _detectors() -> tuple[EarlyFusion, Where2comm]:
    """Early fusion and no_collab with the same encoder and head weights, in eval mode."""
    torch.manual_seed(0)
    single = Where2comm(small_model_config("no_collab"), collaborative=False).eval()
    early = EarlyFusion(small_model_config("where2comm")).eval()
    shared = {k: v for k, v in single.state_dict().items() if k.startswith(("encoder.", "head."))}
    early.load_state_dict(shared)  # strict: early fusion has no weights of its own
    return early, single


def test_shapes_and_the_images_it_counts_as_sent() -> None:
    early, _ = _detectors()
    inputs = random_inputs(agents=3)
    with torch.no_grad():
        features = early.encode(inputs)
        output = early.collaborate(features, inputs.ego2global, CommPlan((7,)))
    size, classes = early.grid.size, len(early.cfg.classes)
    assert features.shape == (3, early.channels, size, size)
    assert output.final is output.single and output.rounds == []
    assert output.final.heatmap.shape == (3, classes, size, size)
    assert [(m.sender, m.receiver) for m in output.comm] == [
        (j, i) for j in range(3) for i in range(3) if i != j
    ]
    assert all(
        m.num_images == len(schema.DIRECTIONS) == 5 and m.image_hw == (32, 64) for m in output.comm
    )
    # 5 images of 32 × 64: paper 5·3·32·64·4 bytes; honest 5·(3·32·64 + 25·4) + 16·4 bytes
    assert {m.paper_bytes for m in output.comm} == {122_880}
    assert {m.honest_bytes for m in output.comm} == {31_284}
    with torch.no_grad():
        _, comm = detect(early, features, inputs.ego2global, CommPlan((7,)), early.cfg.head)
    assert sum(m.paper_bytes for m in comm) == 6 * 122_880


def test_byte_counts_by_hand() -> None:
    assert image_paper_bytes(5, (450, 800)) == 5 * 3 * 450 * 800 * 4
    assert image_honest_bytes(5, (450, 800)) == 5 * (3 * 450 * 800 + 100) + 64
    assert image_honest_bytes(0, (450, 800)) == image_paper_bytes(0, (450, 800)) == 0


@pytest.mark.parametrize("train_mode", [False, True])
def test_one_agent_is_exactly_the_single_agent_path(train_mode: bool) -> None:
    early, single = _detectors()
    early.train(train_mode)
    single.train(train_mode)
    inputs = random_inputs(agents=1, seed=4)
    plan = CommPlan((0,))
    with torch.no_grad():
        fused = early.encode(inputs)
        own = single.encode(inputs)
        assert torch.equal(fused, own)
        ours, theirs = early(inputs, plan).final, single(inputs, plan).single
    for name, value in ours._asdict().items():
        assert torch.equal(value, getattr(theirs, name)), name


def _scene() -> tuple[AgentInputs, np.ndarray, np.ndarray]:
    """A low ego (12 m, sees a small patch) and a high neighbour 18 m away (30 m, turned by
    35°), two cameras each; the poses and camera mounts as numpy (float64) for the oracle."""
    k = geometry.intrinsic_matrix(HW[1], HW[0], 90.0)
    cams = np.stack(
        [
            geometry.make_transform(geometry.camera_mount_rotation(*m), [0.1, 0, -0.2])
            for m in MOUNTS
        ]
    )
    tilt = geometry.rpy_to_matrix(*np.radians([1.5, -2.0, 20.0]))
    turned = geometry.rpy_to_matrix(*np.radians([-1.0, 0.5, 55.0]))
    poses = np.stack(
        [geometry.make_transform(tilt, [5, -3, 12]), geometry.make_transform(turned, [20, 7, 30])]
    )
    inputs = AgentInputs(
        images=torch.zeros(2, len(MOUNTS), 3, *HW),
        intrinsics=torch.from_numpy(np.stack([[k] * len(MOUNTS)] * 2)).float(),
        cam2ego=torch.from_numpy(np.stack([cams] * 2)).float(),
        ego2global=torch.from_numpy(poses).float(),
    )
    return inputs, cams, poses


def _cameras_seeing(inputs: AgentInputs, ego: int, agent: int, margin_px: float) -> np.ndarray:
    """Oracle (coperception_uavs.core.geometry only): <int: S, S> how many of ``agent``'s cameras
    see the ground under each cell of ``ego``'s grid, and <bool: S, S> cells whose point lies
    within ``margin_px`` of an image edge in some camera (bilinear sampling blurs there)."""
    poses = inputs.ego2global.double().numpy()
    ground = geometry.bev_points_to_global(poses[ego], GRID.cell_centres().reshape(-1, 2))
    points = np.concatenate([ground, np.zeros((len(ground), 1))], axis=1)
    seen = np.zeros(len(points), dtype=int)
    near_edge = np.zeros(len(points), dtype=bool)
    for v in range(len(MOUNTS)):
        cam_to_global = poses[agent] @ inputs.cam2ego[agent, v].double().numpy()
        in_cam = geometry.transform_points(geometry.invert_transform(cam_to_global), points)
        front = in_cam[:, 2] > 1e-2
        uv = geometry.project_points(inputs.intrinsics[agent, v].double().numpy(), in_cam)
        u, v_ = uv[:, 0], uv[:, 1]
        inside = front & (u >= 0) & (u < HW[1]) & (v_ >= 0) & (v_ < HW[0])
        seen += inside
        distance = np.minimum.reduce([u, HW[1] - u, v_, HW[0] - v_])
        near_edge |= front & (np.abs(distance) < margin_px)
    size = GRID.size
    return seen.reshape(size, size), near_edge.reshape(size, size)


def test_cameras_in_ego_frames_compose_the_relative_pose() -> None:
    inputs, cams, poses = _scene()
    cameras = cameras_in_ego_frames(inputs.cam2ego, inputs.ego2global).numpy()
    pose32 = inputs.ego2global.double().numpy()
    expected = geometry.invert_transform(pose32[0]) @ pose32[1] @ cams[1]
    np.testing.assert_allclose(cameras[0, 1, 1], expected, atol=1e-9)
    assert np.array_equal(cameras[1, 1], inputs.cam2ego[1].double().numpy())  # bit for bit


def test_a_neighbour_camera_fills_the_cells_the_ego_cannot_see() -> None:
    inputs, _, _ = _scene()
    stride = 4  # constant feature maps at stride 4: ego cameras 1.0, neighbour cameras 3.0
    features = torch.ones(2, len(MOUNTS), 2, HW[0] // stride, HW[1] // stride)
    features[1] *= 3.0
    lifting = GroundPlaneLifting(GRID)
    bev, coverage = lift_all_cameras(
        lifting, features, inputs.intrinsics, inputs.cam2ego, inputs.ego2global, HW
    )
    own, own_coverage = lifting(
        features[:1], inputs.intrinsics[:1], inputs.cam2ego[:1], inputs.ego2global[:1], HW
    )
    ego_sees, ego_edge = _cameras_seeing(inputs, 0, 0, margin_px=stride)
    neighbour_sees, neighbour_edge = _cameras_seeing(inputs, 0, 1, margin_px=stride)
    clear = ~(ego_edge | neighbour_edge)
    only_neighbour = (ego_sees == 0) & (neighbour_sees > 0) & clear
    only_ego = (ego_sees > 0) & (neighbour_sees == 0) & clear
    both = (ego_sees > 0) & (neighbour_sees > 0) & clear
    assert min(only_neighbour.sum(), only_ego.sum(), both.sum()) >= 10  # the scene has all three
    value = bev[0, 0].numpy()
    expected = (1.0 * ego_sees + 3.0 * neighbour_sees) / np.maximum(ego_sees + neighbour_sees, 1)
    for cells in (only_neighbour, only_ego, both):
        np.testing.assert_allclose(value[cells], expected[cells], rtol=1e-6)
    assert (own[0, 0].numpy()[only_neighbour] == 0).all()  # the ego alone has nothing there
    counted = (ego_sees + neighbour_sees) / len(MOUNTS)
    np.testing.assert_allclose(coverage[0, 0].numpy()[clear], counted[clear], rtol=1e-6)
    # Where no neighbour camera looks, early fusion's lifting is the ego's own, bit for bit.
    unseen = torch.from_numpy(neighbour_sees == 0)
    assert torch.equal(bev[0][:, unseen], own[0][:, unseen])
    assert torch.equal(coverage[0][:, unseen], own_coverage[0][:, unseen])


def test_the_encoder_changes_the_ego_features_only_with_a_neighbour_in_view() -> None:
    early, single = _detectors()
    inputs = random_inputs(agents=2, seed=5)
    with torch.no_grad():
        fused = early.encode(inputs)
        own = single.encode(inputs)
        far = AgentInputs(
            inputs.images, inputs.intrinsics, inputs.cam2ego, inputs.ego2global.clone()
        )
        far.ego2global[1, :2, 3] += 1000.0  # the neighbour flies a kilometre away
        alone = early.encode(far)
    assert not torch.allclose(fused[0], own[0])
    assert torch.equal(alone[0], own[0])


def test_gradients_reach_the_image_backbone_through_the_neighbour_cameras() -> None:
    early, _ = _detectors()
    early.train()
    inputs = random_inputs(agents=2, seed=6)
    images = inputs.images.clone().requires_grad_(True)
    features = early.encode(
        AgentInputs(images, *(getattr(inputs, k) for k in ("intrinsics", "cam2ego", "ego2global")))
    )
    features[0].square().sum().backward()  # ego 0's fused features only
    assert images.grad[1].abs().sum() > 0  # the neighbour's pixels shaped them


def test_two_training_steps_on_the_tiny_set_then_the_predictor(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    cfg = small_run_config("early_fusion", steps=2)
    summary = train.train(tiny_dataset, tmp_path / "run", cfg, device="cpu")
    assert summary.steps == 2 and math.isfinite(summary.first_loss + summary.last_loss)
    detector, loaded = load_detector(tmp_path / "run", torch.device("cpu"))
    assert isinstance(detector, EarlyFusion)
    torch.manual_seed(cfg.train.seed)  # as the trainer seeds the weights
    start = EarlyFusion(cfg.model)
    moved = [
        k for k, v in start.state_dict().items() if not torch.equal(v, detector.state_dict()[k])
    ]
    assert any(k.startswith("encoder.image_backbone.") for k in moved)
    (prediction, *_) = predict(detector, loaded, tiny_dataset, None, Setting(), device="cpu")
    agents = len(prediction.agent_ids)
    assert len(prediction.comm) == agents * (agents - 1)
    pixels = 3 * cfg.model.encoder.image_size[0] * cfg.model.encoder.image_size[1]
    assert {m.paper_bytes for m in prediction.comm} == {len(schema.DIRECTIONS) * pixels * 4}


def test_a_feature_cache_is_refused(tiny_dataset: Path) -> None:
    # F⁽⁰⁾ of early fusion depends on the other agents and their poses: no cache may stand in.
    cfg = small_run_config("early_fusion")
    base = CollabDetectionDataset(tiny_dataset, "train", dataset_config(cfg))
    with pytest.raises(UserError, match="cannot be cached"):
        CachedFeatures().dataset(base, build_detector(cfg.model), torch.device("cpu"))
