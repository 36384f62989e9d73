"""CenterNet head, rotated NMS (against shapely) and post-processing."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

from coperception_uavs.core import geometry
from model.heads.decoder import CenterNetHead, DetectionMaps, postprocess, rotated_nms

GRID = geometry.Grid(range_m=16.0, m_per_cell=0.5)  # 32 x 32 cells


def test_head_maps_have_the_documented_shapes_and_prior() -> None:
    head = CenterNetHead(in_channels=8, num_classes=3, head_channels=16, prior_prob=0.01)
    features = torch.randn(2, 8, 12, 12, generator=torch.Generator().manual_seed(0))
    maps = head(features)
    assert isinstance(maps, DetectionMaps)
    shapes = {name: tuple(t.shape) for name, t in maps._asdict().items()}
    assert shapes == {
        "heatmap": (2, 3, 12, 12),
        "offset": (2, 2, 12, 12),
        "log_size": (2, 3, 12, 12),
        "z": (2, 1, 12, 12),
        "rot": (2, 2, 12, 12),
    }
    # the heatmap's bias is the prior's logit, log(0.01 / 0.99)
    bias = head.heatmap[-1].bias
    torch.testing.assert_close(bias, torch.full((3,), -np.log(99.0), dtype=torch.float32))


def test_head_rejects_malformed_features_and_arguments() -> None:
    head = CenterNetHead(in_channels=8, num_classes=2)
    with pytest.raises(ValueError, match="features"):
        head(torch.zeros(1, 7, 4, 4))
    with pytest.raises(ValueError, match="features"):
        head(torch.zeros(8, 4, 4))
    with pytest.raises(ValueError, match="prior_prob"):
        CenterNetHead(in_channels=8, num_classes=2, prior_prob=1.0)


def _reference_nms(boxes: np.ndarray, scores: np.ndarray, threshold: float, classes=None) -> list:
    """Textbook greedy NMS with shapely polygons."""
    polygons = [Polygon(geometry.bev_box_polygon(b[:2], b[4], b[3], b[6])) for b in boxes]
    kept: list[int] = []
    for i in np.argsort(-scores, kind="stable"):
        overlapping = (
            (classes is None or classes[i] == classes[j])
            and polygons[i].intersection(polygons[j]).area / polygons[i].union(polygons[j]).area
            > threshold
            for j in kept
        )
        if not any(overlapping):
            kept.append(int(i))
    return kept


def _clustered_boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random boxes crowded into a 12 m square, half of them jittered copies of the others (as a
    detector's duplicates), so that overlaps span every IoU."""
    half = n // 2
    base = np.concatenate(
        [
            rng.uniform(-6, 6, (half, 2)),
            rng.uniform(0, 2, (half, 1)),
            rng.uniform(0.5, 5.0, (half, 3)),
            rng.uniform(-np.pi, np.pi, (half, 1)),
        ],
        axis=1,
    )
    copies = base[rng.integers(0, half, n - half)].copy()
    copies[:, :2] += rng.normal(0, 0.3, (n - half, 2))
    copies[:, 3:6] *= rng.uniform(0.8, 1.2, (n - half, 3))
    copies[:, 6] += rng.normal(0, 0.2, n - half)
    return np.concatenate([base, copies])


@pytest.mark.parametrize("threshold", [0.05, 0.2, 0.5, 0.7])
def test_rotated_nms_matches_a_shapely_greedy_loop(threshold: float) -> None:
    rng = np.random.default_rng(int(threshold * 100))
    for _ in range(5):
        boxes, scores = _clustered_boxes(rng, 60), rng.uniform(0, 1, 60)
        classes = rng.integers(0, 3, 60)
        keep = rotated_nms(torch.from_numpy(boxes).float(), torch.from_numpy(scores), threshold)
        expected = _reference_nms(boxes.astype(np.float32).astype(np.float64), scores, threshold)
        assert keep.tolist() == expected
        assert 1 < len(expected) < 60  # the case is not trivial
        aware = rotated_nms(
            torch.from_numpy(boxes), torch.from_numpy(scores), threshold, torch.from_numpy(classes)
        )
        assert aware.tolist() == _reference_nms(boxes, scores, threshold, classes)


def test_rotated_nms_handles_empty_input_and_rejects_bad_shapes() -> None:
    keep = rotated_nms(torch.zeros(0, 7), torch.zeros(0), 0.5)
    assert keep.dtype == torch.int64 and keep.shape == (0,)
    with pytest.raises(ValueError, match="boxes"):
        rotated_nms(torch.zeros(3, 5), torch.zeros(3), 0.5)
    with pytest.raises(ValueError, match="scores"):
        rotated_nms(torch.zeros(3, 7), torch.zeros(4), 0.5)


def _two_peak_maps(second_class: int) -> DetectionMaps:
    """Two peaks two cells (1 m) apart, 4 m x 4 m boxes: their IoU is 0.6."""
    s = GRID.size
    heatmap = torch.full((1, 2, s, s), -10.0)
    heatmap[0, 0, 10, 10] = 3.0
    heatmap[0, second_class, 10, 12] = 2.0
    rot = torch.zeros(1, 2, s, s)
    rot[:, 0] = 1.0
    return DetectionMaps(
        heatmap=heatmap,
        offset=torch.full((1, 2, s, s), 0.5),
        log_size=torch.full((1, 3, s, s), float(np.log(4.0))),
        z=torch.zeros(1, 1, s, s),
        rot=rot,
    )


def test_postprocess_suppresses_overlaps_within_a_class_only() -> None:
    (same,) = postprocess(_two_peak_maps(0), GRID, 100, 0.1, nms_iou=0.5)
    np.testing.assert_allclose(same.scores.numpy(), [torch.tensor(3.0).sigmoid().item()])
    np.testing.assert_allclose(same.boxes[0, :2].numpy(), GRID.to_xy([[10.5, 10.5]])[0])
    (other,) = postprocess(_two_peak_maps(1), GRID, 100, 0.1, nms_iou=0.5)
    assert other.classes.tolist() == [0, 1]
    (agnostic,) = postprocess(_two_peak_maps(1), GRID, 100, 0.1, nms_iou=0.5, class_agnostic=True)
    assert agnostic.classes.tolist() == [0]
    (loose,) = postprocess(_two_peak_maps(0), GRID, 100, 0.1, nms_iou=0.7)
    (none,) = postprocess(_two_peak_maps(0), GRID, 100, 0.1, nms_iou=None)
    assert len(loose.boxes) == len(none.boxes) == 2
