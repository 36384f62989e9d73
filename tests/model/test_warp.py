"""model.encoding.warp: torch BEV frames, relative poses, warping maps between agents' grids, distances."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coperception_uavs.core import geometry
from devkit.targets import TargetConfig, boxes_to_bev, build_targets
from model.encoding.warp import (
    MIN_COVERAGE,
    bev_relative_transforms,
    bev_to_global,
    normalised_to_bev,
    sensor_distances,
    transport_pairs,
    warp_pairs,
    warp_to_ego,
)

GRID = geometry.Grid(96.0, 1.0)
TARGETS = TargetConfig(num_classes=1)
BOX_WLH = np.array([[2.0, 4.5, 1.6]])


def body_pose(x: float, y: float, yaw_deg: float, roll_deg=2.0, pitch_deg=-3.0, z=60.0):
    rotation = geometry.rpy_to_matrix(*np.radians([roll_deg, pitch_deg, yaw_deg]))
    return geometry.make_transform(rotation, [x, y, z])


def heatmap_of(point: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The ego's own CenterNet target heatmap <1, S, S> of one car at global ``point``."""
    boxes = boxes_to_bev(np.array([[*point, 0.8]]), BOX_WLH, np.array([0.4]), pose)
    return build_targets(boxes, np.array([0]), GRID, TARGETS)["heatmap"]


def argmax_cell(heatmap: torch.Tensor) -> tuple[int, int]:
    flat = int(torch.argmax(heatmap.reshape(-1)))
    return divmod(flat, heatmap.shape[-1])


def test_bev_to_global_matches_numpy_core() -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        pose = body_pose(*rng.uniform(-300, 300, 2), rng.uniform(-180, 180), *rng.uniform(-5, 5, 2))
        got = bev_to_global(torch.from_numpy(pose)).numpy()
        np.testing.assert_allclose(got, geometry.bev_to_global(pose), atol=1e-12)


def test_relative_transforms_map_j_points_into_i_frame() -> None:
    rng = np.random.default_rng(1)
    poses = np.stack([body_pose(*rng.uniform(-100, 100, 2), rng.uniform(-180, 180)) for _ in "abc"])
    transforms = bev_relative_transforms(torch.from_numpy(poses)).numpy()  # [A, A, 3, 3]
    points = rng.uniform(-48, 48, (7, 2))
    for i in range(3):
        for j in range(3):
            expected = geometry.global_to_bev_points(
                poses[i], geometry.bev_points_to_global(poses[j], points)
            )
            got = points @ transforms[i, j, :2, :2].T + transforms[i, j, :2, 2]
            np.testing.assert_allclose(got, expected, atol=1e-9)
    np.testing.assert_allclose(transforms[[0, 1, 2], [0, 1, 2]], np.tile(np.eye(3), (3, 1, 1)))


@pytest.mark.parametrize("layout", ["forward_left", "north_up"])
def test_normalised_coordinates_of_cell_centres(layout: str) -> None:
    grid = geometry.Grid(20.0, 2.5, layout)
    size = grid.size
    rows, cols = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    # align_corners=False: column c's centre is at x_n = 2(c + 0.5)/S - 1 (x_n runs along columns).
    normalised = np.stack(
        [2 * (cols + 0.5) / size - 1, 2 * (rows + 0.5) / size - 1, 1 + 0 * rows], -1
    )
    xy = normalised @ normalised_to_bev(grid).numpy().T
    np.testing.assert_allclose(xy[..., :2], grid.cell_centres(), atol=1e-12)


def test_diagonal_is_the_input_and_single_agent() -> None:
    poses = torch.from_numpy(np.stack([body_pose(0, 0, 10), body_pose(7.3, -2.1, 50)]))
    features = torch.randn(2, 3, GRID.size, GRID.size)
    out = warp_to_ego(features, bev_relative_transforms(poses), GRID)
    assert out.shape == (2, 2, 3, GRID.size, GRID.size)
    assert torch.equal(out[0, 0], features[0]) and torch.equal(out[1, 1], features[1])
    assert not torch.allclose(out[0, 1], features[1])
    alone = warp_to_ego(features[:1], bev_relative_transforms(poses[:1]), GRID)
    assert torch.equal(alone[0, 0], features[0])
    features.requires_grad_(True)
    warp_to_ego(features, bev_relative_transforms(poses), GRID)[0].sum().backward()
    assert (features.grad[0] == 1).all() and features.grad[1].abs().sum() > 0  # both paths


def test_exact_pose_moves_target_peak_to_ego_target_cell() -> None:
    """A quarter turn and a whole-cell shift map j's cells onto i's exactly: j's own target
    heatmap warped into i's grid is i's own target heatmap."""
    pose_i = body_pose(5.0, 3.0, 30.0)
    shift = geometry.rot_z(np.radians(30.0))[:2, :2] @ np.array([10.0, -6.0])
    pose_j = body_pose(5.0 + shift[0], 3.0 + shift[1], 120.0, roll_deg=-4.0, pitch_deg=1.0, z=80)
    point = geometry.bev_points_to_global(pose_j, GRID.to_xy(np.array([[30.5, 50.5]])))[0]
    maps = torch.from_numpy(np.stack([heatmap_of(point, pose_i), heatmap_of(point, pose_j)]))
    out = warp_to_ego(
        maps, bev_relative_transforms(torch.from_numpy(np.stack([pose_i, pose_j]))), GRID
    )
    rows, cols = GRID.cell_of(geometry.global_to_bev_points(pose_i, point[None]))
    assert argmax_cell(out[0, 1]) == argmax_cell(maps[0]) == (rows[0], cols[0])
    torch.testing.assert_close(out[0, 1], maps[0], atol=1e-4, rtol=0)


def test_random_poses_move_peak_within_one_cell_and_blob_exactly() -> None:
    rng = np.random.default_rng(3)
    poses = np.stack(
        [
            body_pose(*rng.uniform(-15, 15, 2), rng.uniform(-180, 180), z=rng.uniform(40, 80))
            for _ in "abc"
        ]
    )
    point = np.array([2.0, -4.0])
    cells = np.stack(
        [GRID.to_cells(geometry.global_to_bev_points(p, point[None]))[0] for p in poses]
    )
    transforms = bev_relative_transforms(torch.from_numpy(poses))
    targets = torch.from_numpy(np.stack([heatmap_of(point, p) for p in poses]))  # [A, 1, S, S]
    peaks = warp_to_ego(targets, transforms, GRID)
    # A wide blob at the exact continuous position: its warped centroid lands at sub-cell accuracy.
    centre_grid = (
        np.stack(np.meshgrid(np.arange(GRID.size), np.arange(GRID.size), indexing="ij"), -1) + 0.5
    )
    blobs = np.exp(-((centre_grid[None] - cells[:, None, None]) ** 2).sum(-1) / (2 * 3.0**2))
    warped = warp_to_ego(torch.from_numpy(blobs[:, None]).float(), transforms, GRID)
    for i in range(3):
        for j in range(3):
            got = np.array(argmax_cell(peaks[i, j]))
            assert np.abs(got - np.array(argmax_cell(targets[i]))).max() <= 1, (i, j)
            weights = warped[i, j, 0].double().numpy()
            centroid = (weights[..., None] * centre_grid).sum((0, 1)) / weights.sum()
            np.testing.assert_allclose(centroid, cells[i], atol=0.02)


def test_warp_pairs_resamples_each_pair_from_the_second_agents_grid() -> None:
    rng = np.random.default_rng(4)
    poses = np.stack([body_pose(*rng.uniform(-10, 10, 2), rng.uniform(-180, 180)) for _ in "abc"])
    transforms = bev_relative_transforms(torch.from_numpy(poses))
    maps = torch.rand(3, 3, 2, GRID.size, GRID.size, generator=torch.Generator().manual_seed(0))
    out = warp_pairs(maps, transforms, GRID)
    for i in range(3):
        for j in range(3):  # warp_to_ego of the maps i received: row i is theirs, seen by i
            expected = maps[i, j] if i == j else warp_to_ego(maps[i], transforms, GRID)[i, j]
            torch.testing.assert_close(out[i, j], expected, atol=0, rtol=0)
    assert not torch.allclose(out[0, 1], maps[0, 1])


def test_warp_pairs_resamples_only_the_active_pairs() -> None:
    rng = np.random.default_rng(6)
    poses = np.stack([body_pose(*rng.uniform(-10, 10, 2), rng.uniform(-180, 180)) for _ in "abc"])
    transforms = bev_relative_transforms(torch.from_numpy(poses))
    maps = torch.rand(3, 3, 2, GRID.size, GRID.size, generator=torch.Generator().manual_seed(1))
    active = torch.tensor([[False, True, False], [False, False, False], [True, True, False]])
    every = warp_pairs(maps, transforms, GRID)
    out = warp_pairs(maps, transforms, GRID, active)
    for i in range(3):
        for j in range(3):
            expected = every[i, j] if i == j or active[i, j] else torch.zeros_like(every[i, j])
            torch.testing.assert_close(out[i, j], expected, atol=0, rtol=0)
    none = warp_pairs(maps, transforms, GRID, torch.zeros(3, 3, dtype=torch.bool))
    diagonal = torch.arange(3)
    assert torch.equal(none[diagonal, diagonal], maps[diagonal, diagonal])
    assert none.sum() == maps[diagonal, diagonal].sum()


def test_sensor_distances_against_numpy() -> None:
    poses = np.stack(
        [body_pose(0, 0, 10, z=40), body_pose(30, -20, -70, z=80), body_pose(-9, 4, 170)]
    )
    got = sensor_distances(torch.from_numpy(poses), GRID).numpy()
    assert got.shape == (3, 3, GRID.size, GRID.size)
    centres = GRID.cell_centres().reshape(-1, 2)
    for i in range(3):
        ground = np.concatenate(
            [geometry.bev_points_to_global(poses[i], centres), np.zeros((len(centres), 1))], 1
        )
        for j in range(3):
            expected = np.linalg.norm(ground - poses[j][:3, 3], axis=1).reshape(
                GRID.size, GRID.size
            )
            np.testing.assert_allclose(got[i, j], expected, rtol=1e-12)
    # Right below its own UAV (the grid centre corner cells) an agent is ~its altitude away.
    assert abs(got[0, 0, 47:49, 47:49].mean() - 40.0) < 0.1


@pytest.mark.parametrize("seed", range(4))
def test_an_isolated_sent_cell_arrives_intact_at_a_non_integer_pose(seed: int) -> None:
    """One sent cell at a time, at poses a non-integer number of cells apart and turned: it
    arrives (at 1 to 4 cells within a cell of where its centre lands) with its value; plain
    bilinear warping of the same sparse map, thresholded at half a cell, loses some of them."""
    rng = np.random.default_rng(seed)
    offset, yaw = rng.uniform(-9.0, 9.0, 2) + 0.37, rng.uniform(5.0, 85.0)
    poses = np.stack([body_pose(0, 0, 0), body_pose(*offset, yaw)])
    transforms = bev_relative_transforms(torch.from_numpy(poses).float())
    rows, cols = GRID.shape
    lost = 0
    for r, c in rng.integers(30, 66, (12, 2)):
        maps = torch.zeros(2, 2, 3, rows, cols)
        selected = torch.zeros(2, 2, 1, rows, cols)
        value = torch.from_numpy(rng.normal(size=3)).float()
        maps[0, 1, :, r, c], selected[0, 1, :, r, c] = value, 1.0
        values, arrived = transport_pairs(maps, selected, transforms, GRID)
        where = arrived[0, 1, 0].nonzero()
        assert 1 <= len(where) <= 4
        for cell in where:
            torch.testing.assert_close(values[0, 1, :, cell[0], cell[1]], value)
        centre = GRID.cell_centres()[r, c]  # metres in agent 1's frame → agent 0's cell
        landed = transforms[0, 1].double().numpy() @ np.array([*centre, 1.0])
        target = GRID.to_cells(landed[None, :2])[0]
        assert np.abs(where.numpy() + 0.5 - target).max() <= 1.0 + 1e-6
        lost += float(warp_pairs(selected, transforms, GRID)[0, 1].max()) <= 0.5
    assert lost > 0  # what bilinear warping did to sparse messages


def test_transport_without_an_active_pair_is_the_general_path_on_the_diagonal() -> None:
    # No collaboration (nothing sent): the shortcut gives the general path's values, arrivals
    # and gradients bit for bit.
    torch.manual_seed(0)
    agents, channels, size = 3, 4, 16
    grid = geometry.Grid(32.0, 2.0)
    maps = torch.randn(agents, agents, channels, size, size, requires_grad=True)
    selected = (torch.rand(agents, agents, 1, size, size) > 0.5).float()
    transforms = torch.eye(3, dtype=torch.float64).repeat(agents, agents, 1, 1)
    idle = torch.zeros(agents, agents, dtype=torch.bool)
    values, arrived = transport_pairs(maps, selected, transforms, grid, idle)
    warped = warp_pairs(torch.cat([maps * selected, selected], dim=2), transforms, grid, idle)
    coverage = warped[:, :, channels:]
    expected_arrived = coverage >= MIN_COVERAGE
    expected = warped[:, :, :channels] / coverage.clamp(min=MIN_COVERAGE) * expected_arrived
    assert torch.equal(values, expected) and torch.equal(arrived, expected_arrived)
    (grad,) = torch.autograd.grad(values.sum(), maps)
    (expected_grad,) = torch.autograd.grad(expected.sum(), maps)
    assert torch.equal(grad, expected_grad)
