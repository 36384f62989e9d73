"""model.encoding.encoder: ground-plane grids (tilted bodies, annotated boxes), depth bins, the encoder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from nuscenes.utils.geometry_utils import view_points

from coperception_uavs.core import geometry
from devkit.dataset import CoUAVs
from devkit.torch_dataset import CollabDatasetConfig, CollabDetectionDataset
from model.encoding.encoder import (
    LIFTINGS,
    CameraBevEncoder,
    DepthLifting,
    GroundPlaneLifting,
    ImageBackbone,
    depth_bin_centres,
    depth_bin_weights,
    ground_plane_grid,
    project_cells,
)

GRID = geometry.Grid(96.0, 1.0)
HW = (112, 200)
#: The default rig: BOTTOM, FRONT, BACK, LEFT, RIGHT as (yaw, pitch) degrees.
MOUNTS = ((0, -90), (0, -45), (180, -45), (90, -45), (-90, -45))


def rig(roll_deg=0.0, pitch_deg=0.0, yaw_deg=40.0, altitude=80.0, hw=HW):
    """K <V, 3, 3>, cam2ego <V, 4, 4>, ego2global <4, 4> (float64 numpy) of one tilted UAV."""
    k = geometry.intrinsic_matrix(hw[1], hw[0], 90.0)
    cams = [
        geometry.make_transform(geometry.camera_mount_rotation(*m), [0.1, 0, -0.2]) for m in MOUNTS
    ]
    body = geometry.rpy_to_matrix(*np.radians([roll_deg, pitch_deg, yaw_deg]))
    return (
        np.stack([k] * len(cams)),
        np.stack(cams),
        geometry.make_transform(body, [12, -7, altitude]),
    )


def grids_of(k, cams, pose, grid=GRID, hw=HW):
    t = torch.from_numpy
    poses = t(np.stack([pose] * len(cams)))
    return ground_plane_grid(t(k), t(cams), poses, grid, hw)


def pixels(sample_grid: torch.Tensor, hw=HW) -> np.ndarray:
    """Continuous pixel (u, v) of normalised grid_sample positions (align_corners=False)."""
    g = sample_grid.double().numpy()
    return np.stack([(g[..., 0] + 1) * hw[1] / 2, (g[..., 1] + 1) * hw[0] / 2], -1)


def ray_ground_cells(k, cam_to_global, pose, uv: np.ndarray) -> np.ndarray:
    """Independent oracle: continuous BEV cells <n, 2> where the pixel rays meet z = 0."""
    rays = np.concatenate([uv, np.ones((len(uv), 1))], 1) @ np.linalg.inv(k).T
    rays = rays @ cam_to_global[:3, :3].T
    origin = cam_to_global[:3, 3]
    ground = origin + rays * (-origin[2] / rays[:, 2:3])
    return GRID.to_cells(geometry.global_to_bev_points(pose, ground[:, :2]))


def project_centres(k, cam_to_ego, pose) -> tuple[np.ndarray, np.ndarray]:
    """Independent numpy forward projection of the ground cell centres: pixels <S, S, 2> and
    whether each is in front of the camera and inside the image <S, S>."""
    ground = geometry.bev_points_to_global(pose, GRID.cell_centres().reshape(-1, 2))
    cam = geometry.transform_points(
        np.linalg.inv(pose @ cam_to_ego), np.c_[ground, 0 * ground[:, 0]]
    )
    front = cam[:, 2] > 1e-2
    uv = geometry.project_points(k, np.where(front[:, None], cam, 1.0))
    inside = front & np.all((uv >= 0) & (uv < np.array(HW[::-1])), axis=1)
    return uv.reshape(GRID.size, GRID.size, 2), inside.reshape(GRID.size, GRID.size)


@pytest.mark.parametrize("roll, pitch", [(0.0, 0.0), (1.0, 0.0), (0.0, -3.0), (5.0, 2.0)])
def test_ground_grid_inverts_ray_ground_intersection_on_tilted_body(roll, pitch) -> None:
    k, cams, pose = rig(roll, pitch)
    sample_grid, valid = grids_of(k, cams, pose)
    centres = np.stack(np.meshgrid(*[np.arange(GRID.size)] * 2, indexing="ij"), -1) + 0.5
    for v in range(len(cams)):
        assert valid[v].sum() > 200, MOUNTS[v]
        found = ray_ground_cells(k[v], pose @ cams[v], pose, pixels(sample_grid[v])[valid[v]])
        np.testing.assert_allclose(found, centres[valid[v].numpy()], atol=2e-3)
        assert (sample_grid[v][~valid[v]] == -4.0).all()
        # Validity is "in front and inside the image", recomputed by numpy forward projection.
        np.testing.assert_array_equal(valid[v].numpy(), project_centres(k[v], cams[v], pose)[1])


def test_one_degree_of_tilt_at_80_m_moves_the_ground_by_more_than_a_metre() -> None:
    """Ignoring the body tilt (the level grid) would misplace the bottom camera's ground."""
    k, cams, tilted = rig(1.0, 0.0)
    level_grid, level_valid = grids_of(k, cams, rig(0.0, 0.0)[2])
    both = level_valid[0] & grids_of(k, cams, tilted)[1][0]
    found = ray_ground_cells(k[0], tilted @ cams[0], tilted, pixels(level_grid[0])[both])
    centres = (
        np.stack(np.meshgrid(*[np.arange(GRID.size)] * 2, indexing="ij"), -1)[both.numpy()] + 0.5
    )
    shift_m = np.linalg.norm(found - centres, axis=1) * GRID.m_per_cell
    assert shift_m.min() > 1.3 and shift_m.max() < 2.5  # 80 m · tan(1°) = 1.40 m below the UAV


def test_annotated_box_centres_project_to_their_bev_cell(tiny_dataset: Path) -> None:
    """On generated data: each visible box's ground-contact centre, projected with the devkit,
    is where the grid of its BEV cell samples the camera (within one cell)."""
    ds = CollabDetectionDataset(tiny_dataset, None, CollabDatasetConfig(image_size=HW))
    db = CoUAVs(tiny_dataset)
    item = ds[0]
    scale = np.array([HW[1] / ds.native_size[1], HW[0] / ds.native_size[0]])
    checked = 0
    for a, agent in enumerate(db.agents(item["sample_token"])):
        poses = item["ego2global"][a].expand(len(agent.cameras), 4, 4)
        sample_grid, valid = ground_plane_grid(
            item["intrinsics"][a], item["cam2ego"][a], poses, ds.grid, HW
        )
        boxes = item["gt_boxes"][a].double().numpy()
        ground = geometry.bev_points_to_global(
            item["ego2global_true"][a].double().numpy(), boxes[:, :2]
        )
        rows, cols = ds.grid.cell_of(boxes[:, :2])
        for v, view in enumerate(agent.cameras.values()):
            cam = geometry.transform_points(
                np.linalg.inv(view.cam_to_global), np.c_[ground, np.zeros(len(ground))]
            )
            uv = view_points(cam.T, view.intrinsic, normalize=True)[:2].T * scale
            seen = (cam[:, 2] > 1) & np.all((uv >= 1) & (uv < np.array(HW[::-1]) - 1), axis=1)
            uv_grid = pixels(sample_grid[v])
            for n in np.flatnonzero(seen):
                r, c = rows[n], cols[n]
                assert valid[v, r, c], (a, v, n)
                near = uv_grid[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2].reshape(-1, 2)
                cell_px = np.linalg.norm(near - uv_grid[r, c], axis=1).max()
                assert np.linalg.norm(uv_grid[r, c] - uv[n]) <= cell_px
                # Conversely, the cell whose ground point is nearest the pixel is within one cell.
                dist = np.where(valid[v].numpy(), np.linalg.norm(uv_grid - uv[n], axis=-1), np.inf)
                best = np.unravel_index(np.argmin(dist), dist.shape)
                assert max(abs(best[0] - r), abs(best[1] - c)) <= 1
                checked += 1
    assert checked >= 5


def test_ground_lifting_samples_the_projected_pixel_at_any_feature_stride() -> None:
    """Features that hold their own pixel-centre coordinates read back the projected pixel:
    the feature-stride convention (u + 0.5)·s is exact."""
    k, cams, pose = rig(2.0, -1.0)
    sample_grid, valid = grids_of(k, cams, pose)
    lifting = GroundPlaneLifting(GRID)
    for stride in (1, 4, 8):
        h, w = HW[0] // stride, HW[1] // stride
        v_coord, u_coord = torch.meshgrid(
            (torch.arange(h) + 0.5) * stride, (torch.arange(w) + 0.5) * stride, indexing="ij"
        )
        features = torch.stack([u_coord, v_coord]).expand(1, len(cams), 2, h, w).double()
        t = torch.from_numpy
        bev, coverage = lifting(features, t(k)[None], t(cams)[None], t(pose)[None], HW)
        # Cells seen by exactly one camera, half a feature pixel away from its borders.
        uv = np.stack([project_centres(k[v], cams[v], pose)[0] for v in range(len(cams))])
        margin = (uv > stride / 2) & (uv < np.array(HW[::-1]) - stride / 2)
        inner = valid.numpy() & margin.all(-1)
        only_one = valid.sum(0).numpy() == 1
        for v in range(len(cams)):
            cells = inner[v] & only_one
            np.testing.assert_allclose(
                bev[0].permute(1, 2, 0).numpy()[cells], uv[v][cells], atol=1e-6
            )
        np.testing.assert_allclose(coverage[0, 0].numpy(), valid.sum(0).numpy() / len(cams))


def test_depth_bins_and_interpolation_weights_by_hand() -> None:
    centres = depth_bin_centres(4, (2.0, 14.0))  # k(k+1)/12 of 12 m: 0, 2, 6, 12
    np.testing.assert_allclose(centres.numpy(), [2.0, 4.0, 8.0, 14.0])
    weights = depth_bin_weights(torch.tensor([6.0, 14.0, 2.0, 5.0, 1.0, 15.0]), centres)
    expected = [
        [0.0, 0.5, 0.5, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.75, 0.25, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
    ]
    np.testing.assert_allclose(weights.T.numpy(), expected)


def test_depth_lifting_weights_features_by_the_point_depth_probability() -> None:
    k, cams, pose = rig(1.0, 1.0, altitude=60.0)
    t = torch.from_numpy
    lifting = DepthLifting(
        GRID, channels=2, depth_bins=8, depth_range_m=(5.0, 200.0), height_bins_m=(1.0,)
    )
    features = torch.ones(1, len(cams), 2, HW[0] // 4, HW[1] // 4)
    with torch.no_grad():
        lifting.depth_head.weight.zero_()
        lifting.depth_head.bias.copy_(torch.tensor([0.0, 0, 0, 40.0, 0, 0, 0, 0]))  # ~one-hot bin 3
        per_camera = t(np.stack([pose] * len(cams))).float()
        points = project_cells(t(k).float(), t(cams).float(), per_camera, GRID, HW, height_m=1.0)
        views = len(cams)
        probs = lifting.depth_head(features.flatten(0, 1)).softmax(1).unflatten(0, (1, views))
        layer, coverage = lifting._lift_height(features, probs, points, views)
    hats = depth_bin_weights(points.depth, lifting.centres)  # [D, V, S, S]
    seen = points.valid & (hats.sum(0) > 0)
    expected = (hats[3] * seen).sum(0) / seen.sum(0).clamp(min=1)
    # Away from the image borders (where zero padding dims the bilinear samples).
    uv = pixels(points.grid)
    interior = ((uv > 2) & (uv < np.array(HW[::-1]) - 2)).all(-1) | ~seen.numpy()
    cells = interior.all(0)
    np.testing.assert_allclose(layer[0, 0].numpy()[cells], expected.numpy()[cells], atol=1e-5)
    assert layer.max() > 0.5 and layer.min() < 1e-6  # a band of depths around bin 3 only
    np.testing.assert_allclose(coverage[0, 0].numpy(), (seen.sum(0) / views).numpy())


def test_image_backbone_stride_and_channels() -> None:
    out = ImageBackbone((8, 16, 24, 32), out_channels=12)(torch.randn(2, 3, *HW))
    assert out.shape == (2, 12, HW[0] // 4, HW[1] // 4)
    with pytest.raises(ValueError, match="2 stage widths"):
        ImageBackbone((8,))


@pytest.mark.parametrize("lifting", sorted(LIFTINGS))
def test_encoder_shapes_and_gradients(lifting: str) -> None:
    grid, hw = geometry.Grid(32.0, 1.0), (64, 96)
    k, cams, pose = rig(2.0, 1.0, altitude=40.0, hw=hw)
    agents = 2
    poses = np.stack([pose, pose @ geometry.make_transform(geometry.rot_z(0.5), [5, 2, 3])])
    t = torch.from_numpy
    inputs = (
        torch.rand(agents, len(cams), 3, *hw, generator=torch.Generator().manual_seed(0)),
        t(np.stack([k] * agents)).float(),
        t(np.stack([cams] * agents)).float(),
        t(poses).float(),
    )
    torch.manual_seed(0)
    encoder = CameraBevEncoder(
        grid,
        image_channels=(8, 16, 16),
        bev_channels=16,
        bev_blocks=1,
        lifting=lifting,
        depth_bins=6,
    )
    out = encoder(*inputs)
    assert out.shape == (agents, 16, grid.size, grid.size) and torch.isfinite(out).all()
    out.square().mean().backward()
    for name, p in encoder.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert encoder.image_backbone.stem[0].weight.grad.abs().sum() > 0
    if lifting == "depth":
        assert encoder.lifting.depth_head.weight.grad.abs().sum() > 0


def test_unknown_lifting_names_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match="ground, depth"):
        CameraBevEncoder(GRID, lifting="lss")
