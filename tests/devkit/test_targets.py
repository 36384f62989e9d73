"""CenterNet target encoding (and decoding) in the BEV grid."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coperception_uavs.core import geometry
from devkit.targets import (
    TargetConfig,
    bev_boxes_to_global,
    boxes_to_bev,
    build_targets,
    decode_detections,
    draw_gaussian,
    gaussian_radius,
)

GRID = geometry.Grid(range_m=32.0, m_per_cell=0.5)  # 64 x 64 cells
_REGRESSION = ("offset", "log_size", "z", "rot")


def test_gaussian_peak_is_one_even_at_the_border() -> None:
    heatmap = np.zeros((10, 12), np.float32)
    for row, col in [(0, 0), (9, 11), (4, 5)]:
        draw_gaussian(heatmap, row, col, radius=3)
        assert heatmap[row, col] == 1.0
    assert int((heatmap == 1).sum()) == 3 and heatmap.max() == 1.0
    assert gaussian_radius(9.0, 3.6, 0.7) > 0


def _random_bev_boxes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` boxes on GRID, centres in distinct cells of a 4-cell lattice (so no two peaks merge),
    including cells on the grid's border rows and columns; classes in {0, 1, 2}."""
    lattice = np.stack(np.meshgrid(np.arange(0, 64, 4), np.arange(0, 64, 4), indexing="ij"), -1)
    lattice = np.concatenate([lattice.reshape(-1, 2), [[63, 63], [0, 63], [63, 0]]])
    cells = lattice[rng.choice(len(lattice), n, replace=False)] + rng.uniform(0.01, 0.99, (n, 2))
    xy = GRID.to_xy(cells)
    boxes = np.concatenate(
        [
            xy,
            rng.uniform(0.0, 3.0, (n, 1)),  # z
            rng.uniform(1.0, 5.0, (n, 3)),  # w, l, h
            rng.uniform(-np.pi, np.pi, (n, 1)),  # yaw
        ],
        axis=1,
    )
    return boxes, rng.integers(0, 3, n)


def _perfect_maps(targets: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Maps [1, Ch, H, W] holding the targets' heatmap and their regression values at the
    centre cells (zero elsewhere)."""
    _, h, w = targets["heatmap"].shape
    maps = {"heatmap_probs": torch.from_numpy(targets["heatmap"])[None]}
    for key in _REGRESSION:
        values = targets[key][targets["mask"]]  # [n, Ch]
        flat = np.zeros((values.shape[1], h * w), np.float32)
        flat[:, targets["indices"][targets["mask"]]] = values.T
        maps[key] = torch.from_numpy(flat.reshape(1, -1, h, w))
    return maps


def test_decoding_perfect_maps_recovers_the_encoded_boxes() -> None:
    rng = np.random.default_rng(0)
    boxes, classes = _random_bev_boxes(rng, 40)
    targets = build_targets(boxes, classes, GRID, TargetConfig(num_classes=3, max_objects=64))
    (decoded,) = decode_detections(**_perfect_maps(targets), grid=GRID, max_detections=100)

    assert len(decoded.boxes) == len(boxes)
    assert decoded.boxes.dtype == torch.float32 and decoded.classes.dtype == torch.int64
    np.testing.assert_array_equal(decoded.scores.numpy(), 1.0)
    # match each encoded box to its decoded one by centre (decoded order is by score, all ties)
    found = decoded.boxes.double().numpy()
    match = np.linalg.norm(boxes[:, None, :2] - found[None, :, :2], axis=-1).argmin(axis=1)
    assert len(set(match.tolist())) == len(boxes)
    found = found[match]
    np.testing.assert_allclose(found[:, :6], boxes[:, :6], atol=1e-5)
    np.testing.assert_allclose(geometry.wrap_angle(found[:, 6] - boxes[:, 6]), 0.0, atol=1e-5)
    assert np.all((found[:, 6] >= -np.pi) & (found[:, 6] < np.pi))
    np.testing.assert_array_equal(decoded.classes.numpy()[match], classes)


def test_decoding_takes_the_top_peaks_over_classes_above_the_threshold() -> None:
    s = GRID.size
    probs = torch.zeros(2, 2, s, s)
    probs[0, 0, 10, 10] = 0.9  # a peak
    probs[0, 0, 10, 11] = 0.8  # its neighbour: suppressed by the 3x3 max-pool
    probs[0, 1, 10, 11] = 0.7  # same cell, other class: a peak of its own
    probs[0, 1, 40, 3] = 0.5
    probs[0, 0, 50, 50] = 0.05  # a peak below the score threshold
    zeros = {k: torch.zeros(2, ch, s, s) for k, ch in [("offset", 2), ("log_size", 3), ("z", 1)]}
    rot = torch.zeros(2, 2, s, s)
    rot[:, 0] = 1.0  # yaw 0
    first, second = decode_detections(probs, **zeros, rot=rot, grid=GRID, max_detections=2)

    np.testing.assert_allclose(first.scores.numpy(), [0.9, 0.7])
    np.testing.assert_array_equal(first.classes.numpy(), [0, 1])
    cell_corners = GRID.to_xy(np.array([[10.0, 10.0], [10.0, 11.0]]))
    np.testing.assert_allclose(first.boxes[:, :2].numpy(), cell_corners, atol=1e-6)
    np.testing.assert_allclose(first.boxes[:, 3:6].numpy(), 1.0)  # exp(0)
    assert second.boxes.shape == (0, 7) and second.scores.shape == (0,)


def test_decoding_rejects_malformed_maps() -> None:
    s = GRID.size
    good = {
        "heatmap_probs": torch.zeros(1, 3, s, s),
        "offset": torch.zeros(1, 2, s, s),
        "log_size": torch.zeros(1, 3, s, s),
        "z": torch.zeros(1, 1, s, s),
        "rot": torch.zeros(1, 2, s, s),
    }
    for key, bad in [
        ("offset", torch.zeros(1, 3, s, s)),
        ("rot", torch.zeros(2, 2, s, s)),
        ("heatmap_probs", torch.zeros(3, s, s)),
    ]:
        with pytest.raises(ValueError, match=key):
            decode_detections(**{**good, key: bad}, grid=GRID)
    with pytest.raises(ValueError, match="grid"):
        decode_detections(**good, grid=geometry.Grid(range_m=16.0, m_per_cell=0.5))
    with pytest.raises(ValueError, match="pool_kernel"):
        decode_detections(**good, grid=GRID, pool_kernel=2)


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    """A tilted UAV body pose (roll, pitch up to 10 degrees) at 40-80 m."""
    roll, pitch = rng.uniform(-0.17, 0.17, 2)
    rotation = geometry.rpy_to_matrix(roll, pitch, rng.uniform(-np.pi, np.pi))
    return geometry.make_transform(rotation, [*rng.uniform(-100, 100, 2), rng.uniform(40, 80)])


def test_bev_boxes_to_global_inverts_boxes_to_bev() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose = _random_pose(rng)
        centres = np.concatenate([rng.uniform(-150, 150, (6, 2)), rng.uniform(0, 3, (6, 1))], 1)
        wlh, yaw = rng.uniform(1, 5, (6, 3)), rng.uniform(-3 * np.pi, 3 * np.pi, 6)
        bev = boxes_to_bev(centres, wlh, yaw, pose)

        back_centres, back_wlh, quats = bev_boxes_to_global(bev, pose)
        np.testing.assert_allclose(back_centres, centres, atol=1e-9)
        np.testing.assert_allclose(back_wlh, wlh, atol=1e-12)
        expected = geometry.quat_normalize(np.stack([geometry.yaw_quat(a) for a in yaw]))
        np.testing.assert_allclose(quats, expected, atol=1e-9)
        # and the other way round: global -> BEV of the decoded boxes gives the BEV boxes back
        yaws = np.array([geometry.quat_yaw(q) for q in quats])
        np.testing.assert_allclose(boxes_to_bev(back_centres, back_wlh, yaws, pose), bev, atol=1e-9)


def test_bev_boxes_to_global_takes_tensors_and_rejects_bad_shapes() -> None:
    pose = _random_pose(np.random.default_rng(2))
    centres, wlh, quats = bev_boxes_to_global(torch.zeros(0, 7), pose)
    assert centres.shape == (0, 3) and wlh.shape == (0, 3) and quats.shape == (0, 4)
    with pytest.raises(ValueError, match="n, 7"):
        bev_boxes_to_global(np.zeros((3, 6)), pose)


def test_dataset_targets_decode_to_its_boxes_in_both_frames(tiny_dataset) -> None:
    from devkit.torch_dataset import CollabDatasetConfig, CollabDetectionDataset

    # the default extent at 1 m cells, so that no two boxes of a class share a cell
    dataset = CollabDetectionDataset(tiny_dataset, None, CollabDatasetConfig(grid_m_per_cell=1.0))
    checked = 0
    for index in range(len(dataset)):
        item, entry = dataset[index], dataset.entries[index]
        for agent in range(len(item["agent_ids"])):
            targets = {k: item[k][agent].numpy() for k in ("heatmap", *_REGRESSION, "mask")}
            targets["indices"] = item["indices"][agent].numpy()
            (decoded,) = decode_detections(
                **_perfect_maps(targets), grid=dataset.grid, max_detections=500
            )
            gt = item["gt_boxes"][agent].double().numpy()
            if len(gt) == 0:
                continue
            # every GT box comes back (no two of a class share a cell at 1 m)
            found = decoded.boxes.double().numpy()
            gap = np.linalg.norm(gt[:, None, :2] - found[None, :, :2], axis=-1)  # [n, m]
            match = found[gap.argmin(axis=1)]
            np.testing.assert_allclose(match[:, :6], gt[:, :6], atol=1e-4)
            np.testing.assert_allclose(geometry.wrap_angle(match[:, 6] - gt[:, 6]), 0, atol=1e-5)
            assert len(found) == len(gt)
            # and the decoded boxes are the sample's global annotations seen from this UAV
            centres, wlh, _ = bev_boxes_to_global(found, item["ego2global_true"][agent].numpy())
            to_global = np.linalg.norm(centres[:, None] - entry.box_centers[None], axis=-1)
            np.testing.assert_allclose(to_global.min(axis=1), 0.0, atol=1e-3)
            np.testing.assert_allclose(wlh, entry.box_wlh[to_global.argmin(axis=1)], atol=1e-4)
            checked += len(gt)
    assert checked > 0
