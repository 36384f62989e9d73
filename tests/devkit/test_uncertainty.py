"""Bootstrap intervals over frames (devkit.uncertainty) on hand-made frames whose AP is known."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from devkit.evaluate import FrameDetections, average_precision, evaluate_frames
from devkit.uncertainty import (
    DOES_NOT_HOLD,
    HOLDS,
    NOT_ESTABLISHED,
    Interval,
    Resampling,
    bootstrap_ap,
    bootstrap_difference,
    bootstrap_gain_share,
    bootstrap_independent,
    decide,
    resample_counts,
    score_frames,
)


def _frame(num_gt: int, found: int, false_positives: int = 0, score: float = 0.8):
    """A frame of ``num_gt`` cars 10 m apart; ``found`` of them detected exactly at ``score``,
    plus ``false_positives`` boxes far from every car at score 0.3."""
    gt = np.array([[10.0 * k, 0, 0, 2, 4, 1.5, 0] for k in range(num_gt)]).reshape(-1, 7)
    fp = np.array([[10.0 * k, 50, 0, 2, 4, 1.5, 0] for k in range(false_positives)])
    pred = np.concatenate([gt[:found], fp.reshape(-1, 7)])
    scores = np.array([score] * found + [0.3] * false_positives)
    return FrameDetections(
        pred_boxes=pred,
        pred_scores=scores,
        pred_classes=np.zeros(len(pred), int),
        gt_boxes=gt,
        gt_classes=np.zeros(num_gt, int),
        gt_visibility=np.full(num_gt, "4"),
        altitude_m=40.0,
        formation="discipline",
        town="downtown",
    )


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def test_identical_frames_give_their_known_ap_with_zero_width() -> None:
    # Every frame: 2 cars, one found at 0.8, one false positive at 0.3. Pooled, the hits come
    # first, so precision is 1 up to recall 1/2, and nothing is found after: AP = 0.5.
    frames = [_frame(2, found=1, false_positives=1) for _ in range(30)]
    interval = bootstrap_ap(frames, _rng(), Resampling(resamples=200))
    assert interval.estimate == 0.5 == evaluate_frames(frames)["ap50"]
    assert interval.low == interval.high == 0.5
    assert interval.width == 0 and interval.undefined == 0


def test_interval_follows_the_binomial_law_of_frames_not_of_boxes() -> None:
    # 200 frames of 5 cars: half find all five, half find none, no false positive, so
    # AP = recall = share of the finding frames. Resampling frames makes a resample's AP
    # Binomial(200, 1/2) / 200; resampling the 1000 boxes would give Binomial(1000, 1/2) / 1000,
    # an interval sqrt(5) times narrower.
    frames = [_frame(5, found=5 * (k % 2)) for k in range(200)]
    interval = bootstrap_ap(frames, _rng(1), Resampling(resamples=4000))
    assert interval.estimate == 0.5 == evaluate_frames(frames)["ap50"]
    low, high = stats.binom.ppf([0.025, 0.975], 200, 0.5) / 200
    assert interval.low == pytest.approx(low, abs=0.012)
    assert interval.high == pytest.approx(high, abs=0.012)
    box_level_width = np.diff(stats.binom.ppf([0.025, 0.975], 1000, 0.5))[0] / 1000
    assert interval.width > 1.8 * box_level_width


def test_resample_counts_draw_every_frame_count_with_replacement() -> None:
    counts = resample_counts(7, 500, _rng(2))
    assert counts.shape == (500, 7) and (counts.sum(axis=1) == 7).all()
    assert counts.max() > 1  # with replacement
    assert counts.mean(axis=0) == pytest.approx(np.ones(7), abs=0.15)  # uniform over frames
    with pytest.raises(ValueError, match="frame"):
        resample_counts(0, 10, _rng())


def test_a_method_against_itself_differs_by_exactly_zero() -> None:
    frames = [_frame(3, found=k % 4, false_positives=k % 3) for k in range(40)]
    interval = bootstrap_difference(frames, frames, _rng(), Resampling(resamples=300))
    assert interval.estimate == interval.low == interval.high == 0.0
    assert decide(interval, "greater") == NOT_ESTABLISHED


def test_a_clearly_better_method_excludes_zero() -> None:
    truth = [3] * 60
    better = [_frame(n, found=n) for n in truth]
    worse = [_frame(n, found=n * (k % 2), false_positives=1) for k, n in enumerate(truth)]
    gain = bootstrap_difference(better, worse, _rng(), Resampling(resamples=500))
    assert gain.estimate == pytest.approx(
        evaluate_frames(better)["ap50"] - evaluate_frames(worse)["ap50"]
    )
    assert 0 < gain.low <= gain.estimate <= gain.high
    assert decide(gain, "greater") == HOLDS
    assert decide(gain, "less") == DOES_NOT_HOLD
    assert decide(gain, "greater", margin=gain.high + 0.01) == DOES_NOT_HOLD
    assert decide(gain, "greater", margin=gain.estimate) == NOT_ESTABLISHED
    loss = bootstrap_difference(worse, better, _rng(), Resampling(resamples=500))
    assert loss.high < 0 and decide(loss, "greater") == DOES_NOT_HOLD


def test_paired_differences_resample_the_same_frames_for_both_methods() -> None:
    # Frame difficulty varies a lot (0 to 4 cars found of 4) and method b finds one car more
    # than a wherever a misses one: the pair shares each frame's difficulty, so the paired
    # difference varies far less than either AP does.
    a = [_frame(4, found=k % 5) for k in range(100)]
    b = [_frame(4, found=min(4, k % 5 + 1)) for k in range(100)]
    paired = bootstrap_difference(b, a, _rng(3), Resampling(resamples=1000))
    alone = bootstrap_ap(a, _rng(3), Resampling(resamples=1000))
    assert paired.width < 0.5 * alone.width
    assert decide(paired, "greater") == HOLDS
    with pytest.raises(ValueError, match="same frames"):
        bootstrap_difference(a[:-1], b, _rng())
    with pytest.raises(ValueError, match="same frames"):  # same count, other ground truth
        bootstrap_difference(a, [_frame(3, found=3)] + b[1:], _rng())


def test_independent_resamples_of_test_sets_that_share_no_frame() -> None:
    a = [_frame(4, found=k % 5) for k in range(100)]
    b = [_frame(4, found=min(4, k % 5 + 1)) for k in range(100)]
    # one test set alone: exactly the AP's own interval (the same draws from the same seed)
    assert bootstrap_independent([a], lambda ap: ap[0], _rng(3), Resampling(resamples=400)) == (
        bootstrap_ap(a, _rng(3), Resampling(resamples=400))
    )
    # two: the estimate is the difference of the APs, and the interval wider than the paired
    # one, which shares each frame's difficulty between the two methods
    apart = bootstrap_independent(
        [b, a], lambda ap: ap[0] - ap[1], _rng(3), Resampling(resamples=1000)
    )
    paired = bootstrap_difference(b, a, _rng(3), Resampling(resamples=1000))
    assert apart.estimate == pytest.approx(paired.estimate)
    assert apart.width > 2 * paired.width and apart.low < paired.low
    # frames of different counts and ground truth are allowed: no pairing is assumed
    fewer = bootstrap_independent(
        [b[:50], a], lambda ap: ap[0] - ap[1], _rng(), Resampling(resamples=50)
    )
    assert math.isfinite(fewer.low) and fewer.resamples == 50


def test_gain_share_of_the_ceiling_on_known_frames() -> None:
    # Every frame has 4 cars: the base finds 1, the method 2, the ceiling 3 (no false
    # positive): APs 0.25, 0.5, 0.75, so the method reaches exactly half the ceiling's gain.
    base, method, ceiling = ([_frame(4, found=n) for _ in range(25)] for n in (1, 2, 3))
    share = bootstrap_gain_share(method, base, ceiling, _rng(), Resampling(resamples=100))
    assert share.estimate == share.low == share.high == 0.5
    assert decide(share, "greater", margin=0.8) == DOES_NOT_HOLD
    flat = bootstrap_gain_share(method, base, base, _rng(), Resampling(resamples=20))
    assert math.isnan(flat.estimate) and flat.undefined == 20
    assert decide(flat, "greater") == NOT_ESTABLISHED


def test_the_same_seed_gives_the_same_interval() -> None:
    frames = [_frame(3, found=k % 4, false_positives=k % 2) for k in range(50)]
    first = bootstrap_ap(frames, _rng(11), Resampling(resamples=300))
    assert bootstrap_ap(frames, _rng(11), Resampling(resamples=300)) == first
    other = bootstrap_ap(frames, _rng(12), Resampling(resamples=300))
    assert (other.low, other.high) != (first.low, first.high)
    assert first.estimate == other.estimate


def test_resamples_without_ground_truth_are_left_out() -> None:
    # One frame with a car among nine empty ones: a resample misses it with probability
    # 0.9^10 ≈ 35 %, and its AP is then undefined.
    frames = [_frame(1, found=1)] + [_frame(0, found=0, false_positives=1) for _ in range(9)]
    interval = bootstrap_ap(frames, _rng(), Resampling(resamples=400))
    assert 0.25 * 400 < interval.undefined < 0.45 * 400
    assert np.isfinite([interval.low, interval.high]).all()


def test_decide_checks_its_direction_and_undefined_intervals() -> None:
    inside = Interval(0.02, -0.01, 0.05, 0.95, 100)
    assert decide(inside, "greater") == decide(inside, "less") == NOT_ESTABLISHED
    assert decide(inside, "less", margin=0.06) == HOLDS
    assert decide(Interval(math.nan, math.nan, math.nan, 0.95, 10, 10), "less") == NOT_ESTABLISHED
    # a share whose gain is ≤ 0 on the frames as given, or in more resamples than the 5 % the
    # interval leaves out: the percentiles of the few defined ones decide nothing
    assert decide(Interval(math.nan, 1.0, 1.0, 0.95, 100, 90), "greater", 0.8) == NOT_ESTABLISHED
    assert decide(Interval(0.9, 0.85, 1.0, 0.95, 100, 6), "greater", 0.8) == NOT_ESTABLISHED
    assert decide(Interval(0.9, 0.85, 1.0, 0.95, 100, 5), "greater", 0.8) == HOLDS
    with pytest.raises(ValueError, match="direction"):
        decide(inside, "above")


def test_the_iou_threshold_is_the_one_asked_for() -> None:
    # Every prediction sits 0.8 m behind its car (4 m long): IoU 3.2 / 4.8 = 2/3, a hit at 0.5
    # and a miss at 0.7.
    shifted = []
    for _ in range(20):
        frame = _frame(2, found=2)
        boxes = frame.pred_boxes.copy()
        boxes[:, 1] += 0.8
        boxes[:, 6] = np.pi / 2  # length along y
        gt = frame.gt_boxes.copy()
        gt[:, 6] = np.pi / 2
        shifted.append(replace(frame, pred_boxes=boxes, gt_boxes=gt))
    at_50 = bootstrap_ap(shifted, _rng(), Resampling(iou_threshold=0.5, resamples=50))
    at_70 = bootstrap_ap(shifted, _rng(), Resampling(iou_threshold=0.7, resamples=50))
    assert (at_50.estimate, at_70.estimate) == (1.0, 0.0)
    assert evaluate_frames(shifted)["ap70"] == 0.0


def test_a_resample_scores_exactly_as_its_frames_repeated() -> None:
    """The ranked-once AP of a resample is bit for bit the AP of the repeated predictions (ties
    between frames and within a frame included), and the resample drawing no ground truth is
    undefined."""
    rng = _rng(3)
    frames = [
        replace(f, pred_scores=rng.choice([0.3, 0.5, 0.8], size=len(f.pred_scores)))
        for f in [_frame(int(rng.integers(0, 4)), 0, 0) for _ in range(2)]
        + [_frame(3, int(rng.integers(0, 4)), int(rng.integers(0, 3))) for _ in range(30)]
    ]
    scored = score_frames(frames, 0.5)
    counts = resample_counts(len(frames), 200, rng)
    for row in [*counts, np.eye(len(frames), dtype=np.int64)[0]]:
        repeated = np.repeat(np.arange(len(scored.scores)), row[scored.frame_of])
        expected = average_precision(
            scored.scores[repeated], scored.hits[repeated], int(row @ scored.num_gt)
        )
        assert scored.ap(row) == expected or (math.isnan(expected) and math.isnan(scored.ap(row)))
