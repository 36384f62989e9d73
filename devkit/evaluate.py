"""BEV detection metrics: pure functions, plus a thin JSON writer.

Boxes are <float: n, 7> rows ``(x, y, z, w, l, h, yaw)`` in an ego's BEV frame (x forward, y left,
``l`` along the heading ``yaw``); only ``x, y, w, l, yaw`` enter the BEV IoU.

Average precision follows the PASCAL VOC 2010+ definition: predictions of *all* frames ranked by
score together (not frame by frame), each greedily matched within its frame, and the area under
the monotone precision envelope (all-point interpolation).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from coperception_uavs.core import schema

BOX_COLUMNS = 7
# Pairs per vectorised block of the intersection kernel: bounds memory at ~100 MB.
_PAIR_CHUNK = 32768
# Relative tolerance of the point-in-box and segment-parameter tests; far above float64 rounding
# (~1e-16) and far below any area that matters, so touching and shared edges count as inside.
_REL_TOL = 1e-12


def _check_boxes(boxes: np.ndarray, name: str) -> np.ndarray:
    """``boxes`` as <float64: n, 7>; ValueError on a bad shape, non-finite values or negative sizes."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != BOX_COLUMNS:
        raise ValueError(f"{name} must be <float: n, {BOX_COLUMNS}>, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} holds non-finite values")
    if np.any(arr[:, 3:5] < 0):
        raise ValueError(f"{name} holds negative sizes")
    return arr


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """<float64: n, 4, 2> BEV corners of <float: n, 7> boxes, counter-clockwise, front-left first."""
    arr = _check_boxes(boxes, "boxes")
    heading = np.stack([np.cos(arr[:, 6]), np.sin(arr[:, 6])], axis=1)  # [n, 2]
    normal = np.stack([-heading[:, 1], heading[:, 0]], axis=1)  # [n, 2], to the box's left
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)  # [4, 2] (along, left)
    half_l = 0.5 * arr[:, 4, None, None] * signs[None, :, :1] * heading[:, None, :]  # [n, 4, 2]
    half_w = 0.5 * arr[:, 3, None, None] * signs[None, :, 1:] * normal[:, None, :]  # [n, 4, 2]
    return arr[:, None, :2] + half_l + half_w


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z component of the cross product of [..., 2] vectors."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _inside(points: np.ndarray, boxes: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """<bool: k, q> whether points <k, q, 2> lie in (or within ``tol`` <k> of) boxes <k, 7>."""
    rel = points - boxes[:, None, :2]  # [k, q, 2]
    cos, sin = np.cos(boxes[:, 6, None]), np.sin(boxes[:, 6, None])  # [k, 1]
    along = rel[..., 0] * cos + rel[..., 1] * sin  # [k, q]
    left = -rel[..., 0] * sin + rel[..., 1] * cos  # [k, q]
    return (np.abs(along) <= 0.5 * boxes[:, 4, None] + tol[:, None]) & (
        np.abs(left) <= 0.5 * boxes[:, 3, None] + tol[:, None]
    )


def _edge_crossings(ca: np.ndarray, cb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crossings of every edge of quads ``ca`` with every edge of quads ``cb`` (<k, 4, 2> each):
    points <k, 16, 2> and validity <bool: k, 16>. Parallel edges give none: their overlaps end at
    corners, which the point-in-box tests supply."""
    p, r = ca[:, :, None, :], (np.roll(ca, -1, axis=1) - ca)[:, :, None, :]  # [k, 4, 1, 2]
    q, s = cb[:, None, :, :], (np.roll(cb, -1, axis=1) - cb)[:, None, :, :]  # [k, 1, 4, 2]
    denom = _cross(r, s)  # [k, 4, 4]
    scale = np.linalg.norm(r, axis=-1) * np.linalg.norm(s, axis=-1)  # [k, 4, 4]
    ok = np.abs(denom) > 1e-12 * scale
    safe = np.where(ok, denom, 1.0)
    qp = q - p  # [k, 4, 4, 2]
    t, u = _cross(qp, s) / safe, _cross(qp, r) / safe  # [k, 4, 4]
    lo, hi = -_REL_TOL, 1.0 + _REL_TOL
    ok &= (t >= lo) & (t <= hi) & (u >= lo) & (u <= hi)
    points = p + t[..., None] * r  # [k, 4, 4, 2]
    return points.reshape(len(ca), 16, 2), ok.reshape(len(ca), 16)


def _convex_area(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """<float64: k> area of the convex hull of the valid ``points`` <k, q, 2>, given that they are
    the vertices of a convex polygon (duplicates allowed): sort by angle about their mean, then the
    shoelace formula. Fewer than three valid points give 0."""
    count = valid.sum(axis=1)  # [k]
    weights = valid / np.maximum(count, 1)[:, None]  # [k, q]
    centre = np.einsum("kq,kqd->kd", weights, points)  # [k, 2]
    rel = points - centre[:, None, :]  # [k, q, 2]
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)  # [k, q]
    order = np.argsort(angle, axis=1, kind="stable")
    ring = np.take_along_axis(rel, order[..., None], axis=1)  # [k, q, 2]
    ring_valid = np.take_along_axis(valid, order, axis=1)  # [k, q]
    # Invalid slots (sorted last) repeat the first vertex: zero-length edges add no area.
    ring = np.where(ring_valid[..., None], ring, ring[:, :1, :])
    area = 0.5 * _cross(ring, np.roll(ring, -1, axis=1)).sum(axis=1)  # [k]
    return np.where(count >= 3, np.maximum(area, 0.0), 0.0)


def _pair_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """<float64: k> BEV intersection areas of the box pairs ``a[i]``, ``b[i]`` (<k, 7> each)."""
    origin = a[:, None, :2]  # [k, 1, 2]; work near the origin for precision
    a_loc, b_loc = a.copy(), b.copy()
    a_loc[:, :2] -= origin[:, 0]
    b_loc[:, :2] -= origin[:, 0]
    ca, cb = bev_corners(a_loc), bev_corners(b_loc)  # [k, 4, 2]
    tol = _REL_TOL * np.maximum(a[:, 3:5].max(axis=1), b[:, 3:5].max(axis=1))  # [k]
    crossings, crossing_ok = _edge_crossings(ca, cb)
    points = np.concatenate([ca, cb, crossings], axis=1)  # [k, 24, 2]
    valid = np.concatenate([_inside(ca, b_loc, tol), _inside(cb, a_loc, tol), crossing_ok], axis=1)
    return _convex_area(points, valid)


def bev_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact rotated-rectangle IoU in the BEV plane of every box in ``a`` with every box in ``b``.

    :param a: <float: n, 7> boxes ``(x, y, z, w, l, h, yaw)``.
    :param b: <float: m, 7> boxes, same format.
    :return: <float64: n, m> IoU in [0, 1]; 0 wherever the union has zero area (degenerate boxes).
    """
    a, b = _check_boxes(a, "a"), _check_boxes(b, "b")
    iou = np.zeros((len(a), len(b)), dtype=np.float64)
    if iou.size == 0:
        return iou
    area_a, area_b = a[:, 3] * a[:, 4], b[:, 3] * b[:, 4]  # [n], [m]
    radius_a, radius_b = 0.5 * np.hypot(a[:, 3], a[:, 4]), 0.5 * np.hypot(b[:, 3], b[:, 4])
    gap = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])  # [n, m]
    # Only pairs whose circumscribed circles meet, and both of positive area, can overlap.
    near = (gap <= radius_a[:, None] + radius_b[None, :]) & (area_a[:, None] > 0) & (area_b > 0)
    rows, cols = np.nonzero(near)
    for start in range(0, len(rows), _PAIR_CHUNK):
        i, j = rows[start : start + _PAIR_CHUNK], cols[start : start + _PAIR_CHUNK]
        inter = np.minimum(_pair_intersection(a[i], b[j]), np.minimum(area_a[i], area_b[j]))
        iou[i, j] = inter / (area_a[i] + area_b[j] - inter)
    return np.clip(iou, 0.0, 1.0)


# --------------------------------------------------------------------------- matching and AP

IOU_THRESHOLDS: tuple[float, ...] = (0.3, 0.5, 0.7)


def ap_key(iou_threshold: float, prefix: str = "ap") -> str:
    """Result key of a threshold: ``ap_key(0.5) == "ap50"``, ``ap_key(0.3, "recall") == "recall30"``."""
    return f"{prefix}{round(iou_threshold * 100):02d}"


def _descending(scores: np.ndarray) -> np.ndarray:
    """<int64: n> indices ranking ``scores`` high to low; equal scores keep their input order."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 1 or not np.all(np.isfinite(scores)):
        raise ValueError(f"scores must be finite <float: n>, got shape {scores.shape}")
    return np.argsort(-scores, kind="stable")


def greedy_assign(iou: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy matching of one frame's predictions to its ground truth.

    Predictions are visited by descending score (ties: input order); each takes the unmatched GT
    of highest IoU (ties: lowest index) if that IoU is ``>= iou_threshold``. Each GT is matched
    at most once, so a duplicate detection of a matched GT is a false positive.

    :param iou: <float: p, g> IoU of every prediction with every GT.
    :param scores: <float: p> prediction scores.
    :param iou_threshold: in (0, 1].
    :return: <int64: p> index of the GT each prediction matched, -1 where none.
    """
    if not 0 < iou_threshold <= 1:
        raise ValueError(f"iou_threshold must be in (0, 1], got {iou_threshold}")
    iou = np.asarray(iou, dtype=np.float64)
    order = _descending(scores)
    if iou.ndim != 2 or len(iou) != len(order):
        raise ValueError(f"iou must be <float: {len(order)}, g>, got shape {iou.shape}")
    matched = np.full(len(order), -1, dtype=np.int64)
    taken = np.zeros(iou.shape[1], dtype=bool)
    if iou.shape[1] == 0:
        return matched
    for k in order:  # sequential by nature: each match removes a GT for the next prediction
        candidates = np.where(taken, -1.0, iou[k])
        best = int(np.argmax(candidates))
        if candidates[best] >= iou_threshold:
            matched[k] = best
            taken[best] = True
    return matched


def average_precision(scores: np.ndarray, tp: np.ndarray, num_gt: int) -> float:
    """All-point interpolated AP of predictions pooled over every frame.

    Predictions are ranked by score globally (ties: input order); AP is the area under the
    precision-recall curve after replacing each precision by the highest precision at equal or
    higher recall (VOC 2010+).

    :param scores: <float: n> scores of all predictions of all frames.
    :param tp: <bool: n> whether each matched a GT (from :func:`greedy_assign`, frame by frame).
    :param num_gt: number of GT objects over all frames.
    :return: AP in [0, 1]; ``nan`` when ``num_gt == 0`` (recall, hence AP, is undefined), 0.0 when
        there are GT objects but no predictions.
    """
    order = _descending(scores)
    hits = np.asarray(tp, dtype=bool)
    if hits.shape != order.shape:
        raise ValueError(f"tp must be <bool: {len(order)}>, got shape {hits.shape}")
    if num_gt < 0 or hits.sum() > num_gt:
        raise ValueError(f"num_gt must be >= 0 and >= the true positives, got {num_gt}")
    if num_gt == 0:
        return math.nan
    hits = hits[order]
    true_pos = np.cumsum(hits)  # [n]
    precision = true_pos / np.arange(1, len(hits) + 1)  # [n]
    envelope = np.maximum.accumulate(precision[::-1])[::-1]  # [n]
    # Recall rises by 1 / num_gt at each true positive, and only there.
    return float(envelope[hits].sum() / num_gt)


# --------------------------------------------------------------------------- frames and breakdowns

AGNOSTIC_CLASS = "vehicle"


@dataclass(frozen=True, eq=False)
class FrameDetections:
    """One ego's predictions and ground truth in one sample, boxes in that ego's BEV frame.

    ``pred_boxes`` <float: p, 7>, ``pred_scores`` <float: p>, ``pred_classes`` <int: p> and
    ``gt_classes`` <int: g> (indices into the detection classes), ``gt_boxes`` <float: g, 7>,
    ``gt_visibility`` <str: g> nuScenes visibility tokens ("1".."4"); frame tags ``altitude_m``,
    ``formation`` and ``town`` for the breakdowns.
    """

    pred_boxes: np.ndarray
    pred_scores: np.ndarray
    pred_classes: np.ndarray
    gt_boxes: np.ndarray
    gt_classes: np.ndarray
    gt_visibility: np.ndarray
    altitude_m: float
    formation: str
    town: str

    def __post_init__(self) -> None:
        num_pred = len(_check_boxes(self.pred_boxes, "pred_boxes"))
        num_gt = len(_check_boxes(self.gt_boxes, "gt_boxes"))
        lengths = {"pred_scores": num_pred, "pred_classes": num_pred}
        lengths.update(gt_classes=num_gt, gt_visibility=num_gt)
        for name, length in lengths.items():
            if np.shape(getattr(self, name)) != (length,):
                shape = np.shape(getattr(self, name))
                raise ValueError(f"{name} must have shape ({length},), got {shape}")
        unknown = set(np.asarray(self.gt_visibility, dtype=str).tolist()) - set(
            schema.VISIBILITY_BINS
        )
        if unknown:
            raise ValueError(f"gt_visibility holds unknown tokens {sorted(unknown)}")


def _only_class(frame: FrameDetections, class_id: int) -> FrameDetections:
    """``frame`` restricted to the predictions and GT of one class."""
    pred, gt = np.asarray(frame.pred_classes) == class_id, np.asarray(frame.gt_classes) == class_id
    return replace(
        frame,
        pred_boxes=np.asarray(frame.pred_boxes)[pred],
        pred_scores=np.asarray(frame.pred_scores)[pred],
        pred_classes=np.asarray(frame.pred_classes)[pred],
        gt_boxes=np.asarray(frame.gt_boxes)[gt],
        gt_classes=np.asarray(frame.gt_classes)[gt],
        gt_visibility=np.asarray(frame.gt_visibility)[gt],
    )


Matches = dict[float, list[np.ndarray]]  # threshold -> per frame <int64: p> matched GT index or -1


def _match_frames(frames: Sequence[FrameDetections], thresholds: Sequence[float]) -> Matches:
    """Class-agnostic greedy matches of every frame at every threshold (IoU computed once)."""
    matches: Matches = {t: [] for t in thresholds}
    for frame in frames:
        iou = bev_iou(frame.pred_boxes, frame.gt_boxes)  # [p, g]
        for t in thresholds:
            matches[t].append(greedy_assign(iou, frame.pred_scores, t))
    return matches


def _pooled(frames: Sequence[FrameDetections], matches: Matches) -> dict[str, Any]:
    """Counts and AP at each threshold of the predictions and GT of ``frames`` pooled."""
    num_gt = sum(len(f.gt_boxes) for f in frames)
    scores = np.concatenate([np.asarray(f.pred_scores, np.float64) for f in frames] + [np.zeros(0)])
    out: dict[str, Any] = {"num_frames": len(frames), "num_gt": num_gt, "num_pred": len(scores)}
    for t, per_frame in matches.items():
        tp = np.concatenate([m >= 0 for m in per_frame] + [np.zeros(0, bool)])
        out[ap_key(t)] = average_precision(scores, tp, num_gt)
    return out


def _visibility_bin(frames: Sequence[FrameDetections], matches: Matches, token: str) -> dict:
    """AP and recall on the GT of one visibility bin, KITTI "don't care" style: a prediction
    matched to a GT of another bin is dropped (neither TP nor FP); an unmatched prediction stays a
    false positive. Matches come from the matching against *all* GT of the frame, so a bin's AP
    never rewards boxes that found another bin's objects, nor punishes them."""
    in_bin = [np.asarray(f.gt_visibility, dtype=str) == token for f in frames]
    num_gt = int(sum(b.sum() for b in in_bin))
    out: dict[str, Any] = {"num_gt": num_gt}
    for t, per_frame in matches.items():
        scores, tp = [np.zeros(0)], [np.zeros(0, bool)]
        for frame, matched, mine in zip(frames, per_frame, in_bin, strict=True):
            hit_mine = np.zeros(len(matched), bool)
            hit_mine[matched >= 0] = mine[matched[matched >= 0]]
            keep = (matched < 0) | hit_mine
            scores.append(np.asarray(frame.pred_scores, np.float64)[keep])
            tp.append(hit_mine[keep])
        hits = np.concatenate(tp)
        out[ap_key(t)] = average_precision(np.concatenate(scores), hits, num_gt)
        out[ap_key(t, "recall")] = float(hits.sum() / num_gt) if num_gt else math.nan
    return out


def _by_tag(frames: Sequence[FrameDetections], matches: Matches, tag: str) -> dict:
    """:func:`_pooled` over the frames of each value of a frame tag, keyed by that value."""
    groups: dict[str, list[int]] = {}
    for i, frame in enumerate(frames):
        value = getattr(frame, tag)
        groups.setdefault(f"{value:g}" if isinstance(value, float) else str(value), []).append(i)
    return {
        key: _pooled([frames[i] for i in idx], {t: [m[i] for i in idx] for t, m in matches.items()})
        for key, idx in sorted(groups.items())
    }


def evaluate_frames(
    frames: Sequence[FrameDetections],
    thresholds: Sequence[float] = IOU_THRESHOLDS,
    class_names: Sequence[str] | None = None,
) -> dict[str, Any]:
    """BEV AP of a set of frames, class-agnostic (every vehicle class as one ``"vehicle"``).

    :param frames: one entry per (sample, ego); predictions of all frames are ranked together.
    :param thresholds: IoU thresholds; each gives a key ``ap_key(t)`` (``"ap50"`` for 0.5).
    :param class_names: when given, ``"per_class"`` adds the same AP per class, class ``i`` (of
        ``pred_classes`` / ``gt_classes``) keyed by ``class_names[i]``.
    :return: ``{"num_frames", "num_gt", "num_pred", "ap30", ...}`` overall, plus breakdowns
        ``"by_visibility"`` (every bin of :data:`schema.VISIBILITY_BINS`; see
        :func:`_visibility_bin`: AP, ``"recall30"``..., ``"num_gt"``), ``"by_altitude"`` (keys
        like ``"40"``), ``"by_formation"`` and ``"by_town"`` (AP over those frames only). AP is
        ``nan`` where there is no GT.
    """
    matches = _match_frames(frames, thresholds)
    out = {"class": AGNOSTIC_CLASS, **_pooled(frames, matches)}
    out["by_visibility"] = {
        token: _visibility_bin(frames, matches, token) for token in schema.VISIBILITY_BINS
    }
    for tag, key in [
        ("altitude_m", "by_altitude"),
        ("formation", "by_formation"),
        ("town", "by_town"),
    ]:
        out[key] = _by_tag(frames, matches, tag)
    if class_names is not None:
        out["per_class"] = {}
        for class_id, name in enumerate(class_names):
            own = [_only_class(f, class_id) for f in frames]
            out["per_class"][name] = _pooled(own, _match_frames(own, thresholds))
    return out


# --------------------------------------------------------------------------- writing


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON null), numpy scalars as
    Python, mappings' keys as strings: what ``results.json`` and the metrics files hold."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
