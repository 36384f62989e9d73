"""Bootstrap confidence intervals over test frames, and the rule that decides a claim.

A frame is one ego in one sample (:class:`devkit.evaluate.FrameDetections`). Frames, not boxes,
are the resampling unit: the boxes of one frame share its scene, altitude and occlusions, so
resampling boxes would treat correlated errors as independent and give intervals that are too
narrow. Every resample draws as many frames as the test set holds, with replacement, and
recomputes the AP with the project's AP maths (:func:`devkit.evaluate.average_precision` over
the frames' :func:`devkit.evaluate.greedy_assign` matches), so the estimate of an interval is
exactly ``evaluate_frames(frames)[ap_key(t)]``. Matches are made within a frame, so they are
computed once and a resample only re-pools them; a frame drawn twice counts its predictions and
its ground truth twice, and the pooled predictions keep frame order (the order
``evaluate_frames`` ranks ties in).

Paired comparisons (two methods, or a method against no collaboration and the ceiling) score
both on the *same* resampled frames, which removes the frames' shared difficulty from the
difference. Intervals are percentile intervals; a resample whose AP is undefined (it drew no
ground truth) is left out and counted in :attr:`Interval.undefined`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from devkit.evaluate import FrameDetections, average_precision, bev_iou, greedy_assign

#: Resamples of an interval unless told otherwise.
DEFAULT_RESAMPLES = 1000
#: Coverage of an interval unless told otherwise.
DEFAULT_LEVEL = 0.95
#: What :func:`decide` answers.
HOLDS, DOES_NOT_HOLD, NOT_ESTABLISHED = "holds", "does not hold", "not established"
#: The directions a claim can take: the statistic is above (``greater``) or below the margin.
DIRECTIONS = ("greater", "less")


@dataclass(frozen=True)
class Interval:
    """A bootstrap interval: the ``estimate`` on the frames as given and the percentile
    interval [``low``, ``high``] at ``level`` over ``resamples`` draws, ``undefined`` of which
    had no ground truth (left out). Values are AP fractions (or differences, or shares)."""

    estimate: float
    low: float
    high: float
    level: float
    resamples: int
    undefined: int = 0

    @property
    def width(self) -> float:
        return self.high - self.low

    def as_dict(self) -> dict[str, float | int]:
        """The fields as plain numbers (for results.json)."""
        return {
            "estimate": self.estimate,
            "low": self.low,
            "high": self.high,
            "level": self.level,
            "resamples": self.resamples,
            "undefined": self.undefined,
        }


@dataclass(frozen=True)
class ScoredFrames:
    """Frames matched once at one IoU threshold, ready to be re-pooled by frame counts.

    ``scores`` <float: P> and ``hits`` <bool: P> of every prediction of every frame in frame
    order; ``frame_of`` <int: P> the frame each prediction belongs to; ``num_gt`` <int: N> the
    ground truth of each frame; ``gt_key`` a fingerprint of each frame's ground truth, so that
    paired comparisons can check that both methods were scored on the same frames.
    """

    scores: np.ndarray
    hits: np.ndarray
    frame_of: np.ndarray
    num_gt: np.ndarray
    gt_key: tuple[bytes, ...]

    @property
    def num_frames(self) -> int:
        return len(self.num_gt)

    @cached_property
    def _ranked(self) -> tuple[np.ndarray, np.ndarray]:
        """(hits, frames) of the predictions ranked as :func:`average_precision` ranks them."""
        order = np.argsort(-self.scores, kind="stable")
        return self.hits[order], self.frame_of[order]

    def ap(self, counts: np.ndarray | None = None) -> float:
        """AP of the frames, frame f counted ``counts[f]`` times (default once each).

        Exactly :func:`average_precision` of the predictions repeated ``counts`` times, without
        ranking them again: the stable ranking of the repeated predictions is the ranking of
        the predictions, each repeated in place, so the predictions are ranked once.
        """
        if counts is None:
            return average_precision(self.scores, self.hits, int(self.num_gt.sum()))
        num_gt = int(counts @ self.num_gt)
        if num_gt == 0:
            return math.nan
        ranked_hits, ranked_frames = self._ranked
        hits = np.repeat(ranked_hits, counts[ranked_frames])
        precision = np.cumsum(hits) / np.arange(1, len(hits) + 1)
        envelope = np.maximum.accumulate(precision[::-1])[::-1]
        return float(envelope[hits].sum() / num_gt)


def score_frames(frames: Sequence[FrameDetections], iou_threshold: float = 0.5) -> ScoredFrames:
    """Class-agnostic matches of every frame at ``iou_threshold`` (as ``evaluate_frames``)."""
    scores, hits, frame_of = [np.zeros(0)], [np.zeros(0, bool)], [np.zeros(0, np.int64)]
    for index, frame in enumerate(frames):
        frame_scores = np.asarray(frame.pred_scores, dtype=np.float64)
        iou = bev_iou(frame.pred_boxes, frame.gt_boxes)  # [p, g]
        scores.append(frame_scores)
        hits.append(greedy_assign(iou, frame_scores, iou_threshold) >= 0)
        frame_of.append(np.full(len(frame_scores), index, dtype=np.int64))
    return ScoredFrames(
        np.concatenate(scores),
        np.concatenate(hits),
        np.concatenate(frame_of),
        np.array([len(f.gt_boxes) for f in frames], dtype=np.int64),
        tuple(np.ascontiguousarray(f.gt_boxes, dtype=np.float64).tobytes() for f in frames),
    )


def resample_counts(num_frames: int, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """<int64: resamples, num_frames> how often each frame is drawn in each resample (each
    draws ``num_frames`` frames uniformly with replacement)."""
    if num_frames < 1 or resamples < 1:
        raise ValueError(f"need >= 1 frame and >= 1 resample, got {num_frames}, {resamples}")
    draws = rng.integers(0, num_frames, size=(resamples, num_frames))
    offsets = np.arange(resamples)[:, None] * num_frames
    return np.bincount((draws + offsets).ravel(), minlength=resamples * num_frames).reshape(
        resamples, num_frames
    )


Statistic = Callable[[np.ndarray | None], float]


def _bootstrap(
    statistic: Statistic, num_frames: int, rng: np.random.Generator, resamples: int, level: float
) -> Interval:
    """The percentile interval of ``statistic(counts)`` over frame resamples."""
    counts = resample_counts(num_frames, resamples, rng)
    values = np.array([statistic(c) for c in counts], dtype=np.float64)
    return _percentile_interval(statistic(None), values, level)


def _percentile_interval(estimate: float, values: np.ndarray, level: float) -> Interval:
    """The percentile interval of the resampled ``values`` (the non-finite ones counted as
    undefined) around ``estimate``."""
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    defined = values[np.isfinite(values)]
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(defined, [tail, 100 - tail]) if len(defined) else (math.nan,) * 2
    return Interval(
        estimate, float(low), float(high), level, len(values), len(values) - len(defined)
    )


def _same_frames(*scored: ScoredFrames) -> None:
    if any(s.gt_key != scored[0].gt_key for s in scored[1:]):
        raise ValueError("paired intervals need the same frames (same ground truth, same order)")


@dataclass(frozen=True)
class Resampling:
    """How an interval is drawn: the IoU threshold of the AP, the resamples, the coverage."""

    iou_threshold: float = 0.5
    resamples: int = DEFAULT_RESAMPLES
    level: float = DEFAULT_LEVEL


def bootstrap(
    methods: Sequence[Sequence[FrameDetections]],
    combine: Callable[[list[float]], float],
    rng: np.random.Generator,
    resampling: Resampling = Resampling(),
) -> Interval:
    """Interval of ``combine([AP of each method])`` with every method scored on the same
    resampled frames (each method's frames in the same order, with the same ground truth)."""
    scored = [score_frames(frames, resampling.iou_threshold) for frames in methods]
    _same_frames(*scored)

    def statistic(counts: np.ndarray | None) -> float:
        return combine([s.ap(counts) for s in scored])

    return _bootstrap(statistic, scored[0].num_frames, rng, resampling.resamples, resampling.level)


def bootstrap_independent(
    methods: Sequence[Sequence[FrameDetections]],
    combine: Callable[[list[float]], float],
    rng: np.random.Generator,
    resampling: Resampling = Resampling(),
) -> Interval:
    """Interval of ``combine([AP of each method])`` where each method was scored on frames of
    its own (test sets that share no frame, such as swarms of 5 and of 10 UAVs): every resample
    draws each method's frames independently of the others'. Wider than :func:`bootstrap`'s
    paired interval wherever the methods' errors go together."""
    scored = [score_frames(frames, resampling.iou_threshold) for frames in methods]
    counts = [resample_counts(s.num_frames, resampling.resamples, rng) for s in scored]
    values = np.array(
        [
            combine([s.ap(c[i]) for s, c in zip(scored, counts, strict=True)])
            for i in range(resampling.resamples)
        ],
        dtype=np.float64,
    )
    return _percentile_interval(combine([s.ap() for s in scored]), values, resampling.level)


def bootstrap_ap(
    frames: Sequence[FrameDetections],
    rng: np.random.Generator,
    resampling: Resampling = Resampling(),
) -> Interval:
    """Interval of the AP of ``frames`` (resampled frame by frame)."""
    return bootstrap([frames], lambda ap: ap[0], rng, resampling)


def bootstrap_difference(
    frames_a: Sequence[FrameDetections],
    frames_b: Sequence[FrameDetections],
    rng: np.random.Generator,
    resampling: Resampling = Resampling(),
) -> Interval:
    """Interval of AP(a) − AP(b) for two methods scored on the same frames: each resample
    draws one set of frames and scores both methods on it."""
    return bootstrap([frames_a, frames_b], lambda ap: ap[0] - ap[1], rng, resampling)


def gain_share(ap_method: float, ap_base: float, ap_ceiling: float) -> float:
    """(AP_method − AP_base) / (AP_ceiling − AP_base); NaN where the ceiling gains nothing."""
    gain = ap_ceiling - ap_base
    return (ap_method - ap_base) / gain if gain > 0 else math.nan


def bootstrap_gain_share(
    frames_method: Sequence[FrameDetections],
    frames_base: Sequence[FrameDetections],
    frames_ceiling: Sequence[FrameDetections],
    rng: np.random.Generator,
    resampling: Resampling = Resampling(),
) -> Interval:
    """Interval of the share of the ceiling's gain over the base (say, no collaboration) that a
    method reaches (:func:`gain_share`), all three on the same resampled frames."""
    methods = [frames_method, frames_base, frames_ceiling]
    return bootstrap(methods, lambda ap: gain_share(*ap), rng, resampling)


def decide(interval: Interval, direction: str, margin: float = 0.0) -> str:
    """Whether a claim holds: "the statistic is ``direction`` than ``margin``".

    ``holds`` when the whole interval lies beyond the margin in the claimed direction,
    ``does not hold`` when it lies wholly on the other side, ``not established`` otherwise:
    the margin inside the interval, an undefined estimate or interval, or more resamples
    undefined than the interval leaves out (1 − ``level``), whose percentiles then describe
    too few of them (a gain share whose gain is ≤ 0 in most resamples). With ``margin = 0``
    and a difference, a claimed gain holds only when its interval excludes zero.
    """
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    low, high = interval.low, interval.high
    if not all(math.isfinite(v) for v in (interval.estimate, low, high)):
        return NOT_ESTABLISHED
    if interval.undefined > (1 - interval.level) * interval.resamples:
        return NOT_ESTABLISHED
    above, below = low > margin, high < margin
    if direction == "greater":
        return HOLDS if above else DOES_NOT_HOLD if below else NOT_ESTABLISHED
    return HOLDS if below else DOES_NOT_HOLD if above else NOT_ESTABLISHED
