"""BEV metrics (devkit.evaluate), against shapely and hand-worked AP."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from devkit.evaluate import (
    FrameDetections,
    average_precision,
    bev_corners,
    bev_iou,
    evaluate_frames,
    greedy_assign,
    json_safe,
)


def _box(x: float, y: float, w: float, l: float, yaw: float) -> list[float]:  # noqa: E741
    return [x, y, 0.0, w, l, 1.5, yaw]


def _shapely_iou(a: np.ndarray, b: np.ndarray, pairwise: bool = False) -> np.ndarray:
    """<float64: n, m> IoU by shapely polygons of the same corners (0 for an empty union), or
    <float64: n> of the pairs ``a[i]``, ``b[i]`` when ``pairwise``."""
    pa = shapely.polygons(bev_corners(a))
    pb = shapely.polygons(bev_corners(b))
    if not pairwise:
        pa, pb = pa[:, None], pb[None, :]
    inter = shapely.area(shapely.intersection(pa, pb))
    union = shapely.area(pa) + shapely.area(pb) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _random_pairs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random box pairs <n, 7> x 2 mixing overlap regimes: general, same centre (containment),
    90° turns, identical, and disjoint or touching axis-aligned pairs."""
    a = np.zeros((n, 7))
    a[:, :2] = rng.uniform(-50, 50, (n, 2))
    a[:, 2] = rng.uniform(-1, 1, n)
    a[:, 3:6] = rng.uniform(0.5, 12, (n, 3))
    a[:, 6] = rng.uniform(-np.pi, np.pi, n)
    b = a.copy()
    kind = np.arange(n) % 6
    general = kind == 0
    b[general, :2] += rng.uniform(-6, 6, (general.sum(), 2))
    b[general, 3:5] = rng.uniform(0.5, 12, (general.sum(), 2))
    b[general, 6] = rng.uniform(-np.pi, np.pi, general.sum())
    same_centre = kind == 1
    b[same_centre, 3:5] *= rng.uniform(0.2, 1.0, (same_centre.sum(), 1))  # contained
    b[same_centre, 6] += rng.choice([0.0, np.pi, 0.01], same_centre.sum())
    quarter = kind == 2
    b[quarter, 6] += np.pi / 2
    b[quarter, :2] += rng.uniform(-2, 2, (quarter.sum(), 2))
    # kind 3: identical boxes
    axis_aligned = kind >= 4
    a[axis_aligned, 6] = 0.0
    b[axis_aligned, 6] = rng.choice([0.0, np.pi / 2, np.pi], axis_aligned.sum())
    b[axis_aligned, 3:5] = a[axis_aligned, 3:5]
    flip = b[axis_aligned, 6] == np.pi / 2
    along = a[axis_aligned, 4] / 2 + np.where(flip, b[axis_aligned, 3], b[axis_aligned, 4]) / 2
    gap = np.where(kind[axis_aligned] == 4, 0.0, rng.uniform(0.01, 3, axis_aligned.sum()))
    b[axis_aligned, 0] = a[axis_aligned, 0] + along + gap  # touching (kind 4) or disjoint (5)
    b[axis_aligned, 1] = a[axis_aligned, 1] + rng.uniform(-1, 1, axis_aligned.sum())
    return a, b


def test_bev_iou_matches_shapely_on_random_pairs() -> None:
    a, b = _random_pairs(np.random.default_rng(0), 1800)
    ours = np.diag(bev_iou(a, b))
    oracle = _shapely_iou(a, b, pairwise=True)
    np.testing.assert_allclose(ours, oracle, rtol=0, atol=1e-9)
    kind = np.arange(len(a)) % 6
    np.testing.assert_allclose(ours[kind == 3], 1.0, atol=1e-12)
    assert np.all(ours[kind >= 4] < 1e-9)
    turn = np.mod(b[:, 6] - a[:, 6] + 0.1, np.pi) - 0.1
    contained = (kind == 1) & (np.abs(turn) < 1e-9)  # same centre and axes, b scaled down
    assert contained.sum() > 100
    ratio = b[contained, 3] * b[contained, 4] / (a[contained, 3] * a[contained, 4])
    np.testing.assert_allclose(ours[contained], ratio, atol=1e-12)
    assert np.mean(ours[kind <= 2] > 0.05) > 0.5  # most general pairs really overlap


def test_bev_iou_full_matrix_matches_shapely() -> None:
    rng = np.random.default_rng(1)
    a = np.column_stack(
        [
            rng.uniform(-8, 8, (40, 2)),
            np.zeros(40),
            rng.uniform(1, 6, (40, 3)),
            rng.uniform(-4, 4, 40),
        ]
    )
    b = np.column_stack(
        [
            rng.uniform(-8, 8, (30, 2)),
            np.zeros(30),
            rng.uniform(1, 6, (30, 3)),
            rng.uniform(-4, 4, 30),
        ]
    )
    iou = bev_iou(a, b)
    assert iou.shape == (40, 30) and iou.dtype == np.float64
    np.testing.assert_allclose(iou, _shapely_iou(a, b), rtol=0, atol=1e-9)
    assert (iou > 0).sum() > 50  # the test exercised real overlaps
    np.testing.assert_allclose(bev_iou(b, a), iou.T, atol=1e-12)


def test_bev_iou_hand_values() -> None:
    unit = np.array([_box(0, 0, 2, 2, 0)])
    shifted = np.array([_box(1, 0, 2, 2, 0)])  # half overlap: 2 / (4 + 4 - 2)
    turned = np.array([_box(0, 0, 2, 2, np.pi / 4)])  # octagon: 8(sqrt2 - 1) / (8 - 8(sqrt2 - 1))
    np.testing.assert_allclose(bev_iou(unit, shifted), [[1 / 3]], atol=1e-12)
    octagon = 8 * (np.sqrt(2) - 1)
    np.testing.assert_allclose(bev_iou(unit, turned), [[octagon / (8 - octagon)]], atol=1e-12)
    long_box = np.array([_box(0, 0, 1, 4, 0)])
    np.testing.assert_allclose(bev_iou(long_box, long_box[:, [0, 1, 2, 3, 4, 5, 6]]), [[1]])
    cross = np.array([_box(0, 0, 1, 4, np.pi / 2)])  # 1x4 vs 4x1: 1 / 7
    np.testing.assert_allclose(bev_iou(long_box, cross), [[1 / 7]], atol=1e-12)


def test_bev_iou_empty_and_degenerate() -> None:
    boxes = np.array([_box(0, 0, 2, 2, 0), _box(0, 0, 0, 2, 0), _box(0, 0, 0, 0, 0.3)])
    assert bev_iou(np.zeros((0, 7)), boxes).shape == (0, 3)
    assert bev_iou(boxes, np.zeros((0, 7))).shape == (3, 0)
    iou = bev_iou(boxes, boxes)
    np.testing.assert_array_equal(iou, [[1, 0, 0], [0, 0, 0], [0, 0, 0]])


def test_bev_iou_rejects_malformed_boxes() -> None:
    with pytest.raises(ValueError, match="n, 7"):
        bev_iou(np.zeros((2, 5)), np.zeros((1, 7)))
    with pytest.raises(ValueError, match="negative"):
        bev_iou(np.array([_box(0, 0, -1, 2, 0)]), np.zeros((1, 7)))
    with pytest.raises(ValueError, match="non-finite"):
        bev_iou(np.array([_box(0, np.nan, 1, 2, 0)]), np.zeros((1, 7)))


# --------------------------------------------------------------------------- matching and AP


def _voc_ap(tp_in_rank_order: np.ndarray, num_gt: int) -> float:
    """The PASCAL VOC 2010+ reference (``voc_ap`` of the VOC devkit) on an already ranked list."""
    tp = np.asarray(tp_in_rank_order, dtype=float)
    rec = np.cumsum(tp) / num_gt
    prec = np.cumsum(tp) / np.arange(1, len(tp) + 1)
    mrec, mpre = np.concatenate([[0.0], rec, [1.0]]), np.concatenate([[0.0], prec, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    i = np.nonzero(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


def _threshold_sweep_ap(scores: np.ndarray, tp: np.ndarray, num_gt: int) -> float:
    """AP from first principles with distinct scores: one global score threshold at a time, the
    detector keeps every box at or above it; area under the monotone precision envelope."""
    points = []
    for s in np.unique(scores):
        kept = scores >= s
        points.append((tp[kept].sum() / num_gt, tp[kept].sum() / kept.sum()))
    area, previous = 0.0, 0.0
    for recall in sorted({r for r, _ in points}):
        area += (recall - previous) * max(p for r, p in points if r >= recall)
        previous = recall
    return area


def _frame(
    preds: list[list[float]],
    scores: list[float],
    gts: list[list[float]],
    visibility: list[str] | None = None,
    pred_classes: list[int] | None = None,
    gt_classes: list[int] | None = None,
    altitude_m: float = 40.0,
    formation: str = "discipline",
    town: str = "downtown",
) -> FrameDetections:
    return FrameDetections(
        pred_boxes=np.array(preds, dtype=float).reshape(-1, 7),
        pred_scores=np.array(scores, dtype=float),
        pred_classes=np.array(pred_classes or [0] * len(preds), dtype=np.int64),
        gt_boxes=np.array(gts, dtype=float).reshape(-1, 7),
        gt_classes=np.array(gt_classes or [0] * len(gts), dtype=np.int64),
        gt_visibility=np.array(visibility or ["4"] * len(gts)),
        altitude_m=altitude_m,
        formation=formation,
        town=town,
    )


GT_A, GT_B, GT_C = _box(0, 0, 2, 4, 0.3), _box(10, 5, 2, 4, -1.0), _box(-12, 3, 2.5, 6, 2.0)
FAR = _box(30, 30, 2, 4, 0.0)  # a false positive: overlaps nothing


def test_perfect_detector_scores_one_at_every_threshold() -> None:
    frames = [_frame([GT_A, GT_B], [0.9, 0.4], [GT_A, GT_B]), _frame([GT_C], [0.7], [GT_C])]
    result = evaluate_frames(frames)
    assert result["ap30"] == result["ap50"] == result["ap70"] == 1.0
    assert (result["num_frames"], result["num_gt"], result["num_pred"]) == (2, 3, 3)


def test_false_positive_ranked_above_true_positive() -> None:
    # Ranked FP, TP on one GT: precision 1/2 at recall 1 -> AP 0.5.
    assert evaluate_frames([_frame([FAR, GT_A], [0.9, 0.8], [GT_A])])["ap50"] == 0.5
    # TP, FP, TP on two GT: 1/2 x 1 + 1/2 x 2/3.
    ap = evaluate_frames([_frame([GT_A, FAR, GT_B], [0.9, 0.8, 0.7], [GT_A, GT_B])])["ap50"]
    assert ap == pytest.approx(5 / 6, abs=1e-12)


def test_global_ranking_across_frames_not_frame_by_frame() -> None:
    # Frame 1: TP 0.9, FP 0.3; frame 2: FP 0.8, TP 0.6.
    # Global ranking TP .9, FP .8, TP .6, FP .3: AP = 1/2 x 1 + 1/2 x 2/3 = 5/6.
    # Concatenating the frames' own rankings (TP, FP, FP, TP) would give 1/2 x 1 + 1/2 x 1/2.
    frames = [_frame([GT_A, FAR], [0.9, 0.3], [GT_A]), _frame([FAR, GT_B], [0.8, 0.6], [GT_B])]
    assert evaluate_frames(frames)["ap50"] == pytest.approx(5 / 6, abs=1e-12)
    assert evaluate_frames(frames[::-1])["ap50"] == pytest.approx(5 / 6, abs=1e-12)
    assert _voc_ap(np.array([1, 0, 0, 1]), 2) == pytest.approx(0.75)
    # 5/6 is the AP of one detector swept over one score threshold for the whole data set.
    scores, tp = np.array([0.9, 0.3, 0.8, 0.6]), np.array([True, False, False, True])
    assert _threshold_sweep_ap(scores, tp, 2) == pytest.approx(5 / 6)


def test_missed_ground_truth_caps_recall() -> None:
    assert evaluate_frames([_frame([GT_A], [0.5], [GT_A, GT_B])])["ap50"] == 0.5
    assert evaluate_frames([_frame([], [], [GT_A, GT_B]), _frame([], [], [GT_C])])["ap50"] == 0.0


def test_duplicates_count_as_false_positives() -> None:
    shifted = _box(0.1, 0.0, 2, 4, 0.3)  # a second box on GT_A
    preds = np.array([GT_A, shifted, GT_B])
    matched = greedy_assign(bev_iou(preds, np.array([GT_A, GT_B])), np.array([0.9, 0.8, 0.7]), 0.5)
    assert matched.tolist() == [0, -1, 1]
    ap = evaluate_frames([_frame([GT_A, shifted, GT_B], [0.9, 0.8, 0.7], [GT_A, GT_B])])["ap50"]
    assert ap == pytest.approx(5 / 6, abs=1e-12)


def test_greedy_matching_by_score_then_iou() -> None:
    # 2 x 2 squares. GT at x = 0 and x = 1.2; P1 (x = 0.5, score 0.9) has IoU 0.6 with GT 0 and
    # 0.48 with GT 1; P2 (x = 0.1, score 0.8) has IoU 0.905 with GT 0 but comes second: it gets
    # GT 1 (IoU 1.8 / 6.2 = 0.29) at threshold 0.25 and nothing at 0.5.
    gts = np.array([_box(0, 0, 2, 2, 0), _box(1.2, 0, 2, 2, 0)])
    preds = np.array([_box(0.1, 0, 2, 2, 0), _box(0.5, 0, 2, 2, 0)])  # P2 listed first
    scores = np.array([0.8, 0.9])
    iou = bev_iou(preds, gts)
    np.testing.assert_allclose(iou, [[3.8 / 4.2, 1.8 / 6.2], [0.6, 2.6 / 5.4]], atol=1e-12)
    assert greedy_assign(iou, scores, 0.5).tolist() == [-1, 0]
    assert greedy_assign(iou, scores, 0.25).tolist() == [1, 0]
    assert greedy_assign(iou, scores, 0.95).tolist() == [-1, -1]
    assert greedy_assign(np.zeros((2, 0)), scores, 0.5).tolist() == [-1, -1]
    with pytest.raises(ValueError, match="iou_threshold"):
        greedy_assign(iou, scores, 0.0)


def test_iou_threshold_separates_ap30_ap50_ap70() -> None:
    # GT_A (w 2, l 4, yaw 0.3) shifted along its heading by 0.6: IoU 6.8 / 9.2
    pred = _box(0.6 * np.cos(0.3), 0.6 * np.sin(0.3), 2, 4, 0.3)
    iou = bev_iou(np.array([pred]), np.array([GT_A]))[0, 0]
    assert iou == pytest.approx(6.8 / 9.2, abs=1e-12)
    result = evaluate_frames([_frame([pred], [0.5], [GT_A])])
    assert (result["ap30"], result["ap50"], result["ap70"]) == (1.0, 1.0, 1.0)
    pred = _box(1.2 * np.cos(0.3), 1.2 * np.sin(0.3), 2, 4, 0.3)  # IoU 5.6 / 10.4 = 0.54
    result = evaluate_frames([_frame([pred], [0.5], [GT_A])])
    assert (result["ap30"], result["ap50"], result["ap70"]) == (1.0, 1.0, 0.0)


def test_average_precision_matches_voc_reference_on_random_lists() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 30))
        scores, tp = rng.permutation(n) / n, rng.random(n) < 0.5
        num_gt = int(tp.sum() + rng.integers(0, 5))
        if num_gt == 0:
            continue
        expected = _voc_ap(tp[np.argsort(-scores)], num_gt)
        assert average_precision(scores, tp, num_gt) == pytest.approx(expected, abs=1e-12)
        assert _threshold_sweep_ap(scores, tp, num_gt) == pytest.approx(expected, abs=1e-12)


def test_average_precision_edge_cases() -> None:
    assert math.isnan(average_precision(np.zeros(0), np.zeros(0, bool), 0))
    assert math.isnan(average_precision(np.array([0.5]), np.array([False]), 0))
    assert average_precision(np.zeros(0), np.zeros(0, bool), 3) == 0.0
    # Equal scores keep input order: TP before FP (AP 1) versus FP before TP (AP 1/2).
    assert average_precision(np.array([0.5, 0.5]), np.array([True, False]), 1) == 1.0
    assert average_precision(np.array([0.5, 0.5]), np.array([False, True]), 1) == 0.5
    with pytest.raises(ValueError, match="num_gt"):
        average_precision(np.array([0.5, 0.4]), np.array([True, True]), 1)
    with pytest.raises(ValueError, match="tp must be"):
        average_precision(np.array([0.5, 0.4]), np.array([True]), 1)
    with pytest.raises(ValueError, match="finite"):
        average_precision(np.array([np.nan]), np.array([True]), 1)


def test_empty_frames() -> None:
    result = evaluate_frames([])
    assert result["num_gt"] == result["num_pred"] == 0 and math.isnan(result["ap50"])
    assert result["by_town"] == {} and math.isnan(result["by_visibility"]["1"]["recall50"])
    only_fp = evaluate_frames([_frame([FAR], [0.9], [])])
    assert math.isnan(only_fp["ap50"]) and only_fp["num_pred"] == 1


# --------------------------------------------------------------------------- breakdowns


def test_visibility_breakdown_drops_predictions_of_other_bins() -> None:
    # GT_A in bin "1", GT_B in bin "4"; ranked: TP on GT_B (.9), FP (.8), TP on GT_A (.7).
    frame = _frame([GT_B, FAR, GT_A], [0.9, 0.8, 0.7], [GT_A, GT_B], visibility=["1", "4"])
    result = evaluate_frames([frame])
    assert result["ap50"] == pytest.approx(5 / 6)
    low, high = result["by_visibility"]["1"], result["by_visibility"]["4"]
    assert (low["num_gt"], low["ap50"], low["recall50"]) == (1, 0.5, 1.0)  # FP, TP
    assert (high["num_gt"], high["ap50"], high["recall50"]) == (1, 1.0, 1.0)  # TP, FP
    assert set(result["by_visibility"]) == {"1", "2", "3", "4"}
    assert result["by_visibility"]["2"]["num_gt"] == 0 and math.isnan(
        result["by_visibility"]["2"]["ap50"]
    )
    missed = evaluate_frames([_frame([GT_B], [0.9], [GT_A, GT_B], visibility=["1", "4"])])
    assert missed["by_visibility"]["1"]["recall50"] == 0.0
    assert missed["by_visibility"]["4"]["recall50"] == 1.0


def test_frame_tag_breakdowns() -> None:
    frames = [
        _frame([GT_A, FAR], [0.9, 0.8], [GT_A], altitude_m=40.0, town="downtown"),
        _frame([FAR, GT_B], [0.95, 0.1], [GT_B], altitude_m=80.0, town="suburb"),
        _frame([GT_C], [0.5], [GT_C], altitude_m=40.0, formation="dynamic", town="suburb"),
    ]
    result = evaluate_frames(frames)
    assert set(result["by_altitude"]) == {"40", "80"}
    # altitude 40 pools two frames: TP .9, FP .8, TP .5 -> 1/2 x 1 + 1/2 x 2/3
    assert result["by_altitude"]["40"]["ap50"] == pytest.approx(5 / 6)
    assert result["by_altitude"]["40"]["num_frames"] == 2
    assert result["by_altitude"]["80"]["ap50"] == 0.5  # FP, TP
    # suburb: FP .95, TP .5 (precision 1/2), TP .1 (2/3); the envelope lifts 1/2 to 2/3: AP 2/3
    assert result["by_town"]["suburb"]["ap50"] == pytest.approx(2 / 3)
    assert result["by_town"]["downtown"]["ap50"] == 1.0
    assert result["by_formation"]["dynamic"]["num_gt"] == 1
    assert result["by_formation"]["discipline"]["num_pred"] == 4


def test_class_agnostic_and_per_class() -> None:
    # A truck GT detected as a car: a hit class-agnostically, a miss (and an FP) per class.
    frame = _frame([GT_A, GT_B], [0.9, 0.8], [GT_A, GT_B], pred_classes=[0, 0], gt_classes=[0, 1])
    result = evaluate_frames([frame], class_names=["vehicle.car", "vehicle.truck"])
    assert result["class"] == "vehicle" and result["ap50"] == 1.0
    car, truck = result["per_class"]["vehicle.car"], result["per_class"]["vehicle.truck"]
    assert (car["ap50"], car["num_pred"], car["num_gt"]) == (1.0, 2, 1)
    assert (truck["ap50"], truck["num_pred"]) == (0.0, 0)
    assert "per_class" not in evaluate_frames([frame])


def test_frame_detections_rejects_inconsistent_fields() -> None:
    with pytest.raises(ValueError, match="pred_scores"):
        _frame([GT_A], [0.9, 0.8], [GT_A])
    with pytest.raises(ValueError, match="gt_visibility"):
        _frame([GT_A], [0.9], [GT_A], visibility=["5"])
    with pytest.raises(ValueError, match="gt_boxes"):
        FrameDetections(
            np.zeros((0, 7)),
            np.zeros(0),
            np.zeros(0),
            np.zeros((1, 6)),
            np.zeros(1),
            np.array(["1"]),
            40.0,
            "discipline",
            "downtown",
        )


def test_json_safe_writes_nan_as_null() -> None:
    value = {"a": float("nan"), 1: [np.float64(0.5), (math.inf, "x")], "b": np.int64(3)}
    assert json_safe(value) == {"a": None, "1": [0.5, [None, "x"]], "b": 3}
