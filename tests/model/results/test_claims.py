"""model.results.claims: the paper's claims decided on paired intervals of hand-made frames.

Each synthetic method finds a known share of every frame's ground truth, so the sign and size of
every difference are known beforehand; equal methods must give "not established".
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from devkit.evaluate import evaluate_frames
from devkit.uncertainty import DOES_NOT_HOLD, HOLDS, NOT_ESTABLISHED, Resampling
from model.results import claims as pc
from model.results import evidence as ev
from tests.result_rows import FRAMES, GT_PER_FRAME, frames, result_row

RESAMPLING = Resampling(resamples=200)
TARGET = "Target: Where2comm (full budget, 1 round) − no_collab ≥ +8 AP@0.5, CI excluding +5"
EVERY = "Where2comm is above no collaboration at every budget > 0"
CHEAP = "Where2comm at ≤ 1/100 of the full-map honest bytes ≥ the best full-map baseline"
CHEAP_PAPER = (
    "Where2comm at ≤ 1/100 of the full-map bytes (the paper's convention) ≥ the best full-map "
    "baseline"
)
LATE = "Where2comm at full budget > late fusion"
WITHIN_LATE = "Target: Where2comm at no more honest bytes than late fusion ≥ late fusion"
ROUNDS = "2 rounds at budget 1 ≥ 1 round at no fewer honest bytes"
ROUNDS_CHEAP = "2 rounds at budget 0.01 ≥ 1 round at no fewer honest bytes"
NEIGHBOUR_RECALL = (
    "Target: Where2comm (full map, 1 round) recalls ≥ late fusion's share of the GT only a "
    "neighbour sees"
)
BLIND = "Target: blind ego, full map: Where2comm ≥ 50 % of late fusion's AP@0.5"
CEILING = (
    "Where2comm at ≤ 1/100 of the full-map honest bytes reaches ≥ 80 % of the early-fusion "
    "ceiling's gain"
)


def scored(
    method: str,
    found: float,
    *,
    budget: float = 1.0,
    rounds: int = 1,
    log2: float = 0.0,
    honest: float | None = None,
    run: str = "seed0",
    seed: int = 0,
    blind: bool = False,
) -> ev.Scored:
    """A row of ``log2`` paper bytes and ``honest`` log2 honest bytes (default: the same)."""
    f = frames(found, seed)
    honest = log2 if honest is None else honest
    ap = evaluate_frames(f)["ap50"]
    row = result_row(
        method,
        log2=log2,
        budget=budget,
        rounds=rounds,
        honest_bytes=2.0**honest if honest else 0.0,
        honest_log2_bytes=honest,
        ap30=ap,
        ap50=ap,
        ap70=ap,
        num_frames=len(f),
        num_gt=FRAMES * GT_PER_FRAME,
        run=run,
        test_set="discipline",
        blind_ego=blind,
        extras={
            "recall_own": found,
            "recall_neighbour_only": found / 2,
            "neighbour_only_share": 0.1,
            "ap50_low": ap - 0.05,
            "ap50_high": ap + 0.05,
        },
    )
    return ev.Scored(row, f)


def world(gain: float, rounds_gain: float = 0.0) -> list[ev.Scored]:
    """no_collab finds 40 %; Where2comm 40 % + gain at full budget, + gain / 2 at 1 % and
    + gain / 3 at 0.1 %; DiscoNet 45 % on full maps (25 log2 bytes); late fusion 60 %; early
    fusion 90 %; Where2comm with 2 rounds adds ``rounds_gain`` at budgets > 0, nothing at
    budget 0 (the control). In honest bytes only 0.1 % is within 1/100 of DiscoNet's (paper
    bytes: 1 % too), and 2 rounds send more than 1 round at the same budget."""
    out = []
    for s, run in enumerate(("seed0", "seed1")):
        w2c = [  # budget, rounds, found, paper log2 bytes, honest log2 bytes
            (0.0, 1, 0.4, 0.0, 0.0),
            (0.0, 2, 0.4, 0.0, 0.0),
            (0.001, 1, 0.4 + gain / 3, 14.7, 16.0),
            (0.01, 1, 0.4 + gain / 2, 18.0, 19.5),
            (1.0, 1, 0.4 + gain, 25.0, 25.0),
            (0.01, 2, 0.4 + gain / 2 + rounds_gain, 18.0, 19.8),
            (1.0, 2, 0.4 + gain + rounds_gain, 25.0, 25.3),
        ]
        out.append(scored("no_collab", 0.4, run=run, seed=s))
        out += [
            scored("where2comm", found, budget=b, rounds=r, log2=log2, honest=h, run=run, seed=s)
            for b, r, found, log2, h in w2c
        ]
    out += [
        scored("disconet", 0.45, log2=25.0),
        scored("late_fusion", 0.6, log2=12.0),
        scored("early_fusion", 0.9, log2=20.0),
    ]
    return out


def decided(rows) -> dict[str, ev.Claim]:
    return {c.statement: c for c in pc.claims(rows, np.random.default_rng(0), RESAMPLING)}


def test_a_large_gain_holds_and_a_missing_one_does_not() -> None:
    big = decided(world(gain=0.5, rounds_gain=0.1))
    assert big[TARGET].decision == HOLDS and big[TARGET].low > 0.05
    assert big[LATE].decision == HOLDS and big[EVERY].decision == HOLDS
    assert big[CHEAP].decision == HOLDS and "budget 0.001 (16.00 honest" in big[CHEAP].evidence
    assert "budget 0.01 (18.00 paper" in big[CHEAP_PAPER].evidence
    assert big[ROUNDS].decision == HOLDS
    # no_collab finds 40 % of the GT, its boxes exact: AP@0.5 = AP@0.7 ≈ 0.4, above both floors
    assert big["Target: no_collab ≥ 15 AP@0.5"].decision == HOLDS
    assert big["Target: no_collab ≥ 5 AP@0.7"].decision == HOLDS
    assert big["Target: DiscoNet (full map) > no_collab"].decision == HOLDS  # 45 % vs 40 %
    assert big["Target: Where2comm (full map) > no_collab"].decision == HOLDS
    # the recall of neighbour-only GT: Where2comm 0.45 vs late fusion 0.30 (found / 2)
    recall = big[NEIGHBOUR_RECALL]
    assert recall.decision == HOLDS and recall.estimate == pytest.approx(0.45 - 0.30)
    none = decided(world(gain=0.0))
    assert none[TARGET].decision == DOES_NOT_HOLD and "missed by" in none[TARGET].evidence
    assert none[LATE].decision == DOES_NOT_HOLD


def test_equal_methods_are_not_established_and_seeds_are_averaged() -> None:
    rows = world(gain=0.0)
    every = decided(rows)[EVERY]
    assert every.decision == NOT_ESTABLISHED and "0.01: +0.00 [+0.00, +0.00]" in every.evidence
    full = ev.pick(rows, "where2comm", budget=1.0)
    assert [s.row.run for s in full] == ["seed0", "seed1"]
    interval = ev.paired(
        [full, ev.pick(rows, "disconet")],
        lambda m: m[0] - m[1],
        np.random.default_rng(0),
        RESAMPLING,
    )
    mean = np.mean([s.row.ap50 for s in full])
    assert interval.estimate == pytest.approx(mean - ev.pick(rows, "disconet")[0].row.ap50)


def test_the_ceiling_share_and_the_rounds_control() -> None:
    rows = world(gain=0.5, rounds_gain=0.0)
    claims = decided(rows)
    none = np.mean([s.row.ap50 for s in ev.pick(rows, "no_collab")])
    cheap = np.mean([s.row.ap50 for s in ev.pick(rows, "where2comm", budget=0.001)])
    ceiling = ev.pick(rows, "early_fusion")[0].row.ap50
    assert claims[CEILING].estimate == pytest.approx((cheap - none) / (ceiling - none))
    assert claims[CEILING].decision == DOES_NOT_HOLD  # about a third of the ceiling's gain
    assert abs(claims[ROUNDS].estimate) < 0.05 and claims[ROUNDS].decision != HOLDS


def test_rounds_are_compared_at_no_fewer_honest_bytes() -> None:
    rows = world(gain=0.5, rounds_gain=0.1)
    claims = decided(rows)

    def ap(budget: float, rounds: int) -> float:
        return float(
            np.mean([s.row.ap50 for s in ev.pick(rows, "where2comm", budget=budget, rounds=rounds)])
        )

    # 2 rounds at 1 % send more than 1 round at 1 % (19.8 vs 19.5 log2): the fair 1-round row
    # is the full budget's, which finds more (0.9 vs 0.75), so the claim fails though
    # 2 rounds beat 1 round at the same budget
    cheap = claims[ROUNDS_CHEAP]
    assert cheap.decision == DOES_NOT_HOLD and "AP(1 r, budget 1)" in cheap.evidence
    assert cheap.estimate == pytest.approx(ap(0.01, 2) - ap(1.0, 1)) and cheap.estimate < -0.1
    # at the full budget no 1-round row sends as much: said so, and the largest one compared
    full = claims[ROUNDS]
    assert "no 1-round row sends as much" in full.evidence and "net of" in full.evidence
    assert full.estimate == pytest.approx(ap(1.0, 2) - ap(1.0, 1)) and full.estimate > 0.05


def test_late_fusion_is_compared_at_no_more_honest_bytes() -> None:
    rows = world(gain=0.5)
    # late fusion sends 2^12 honest bytes, every Where2comm budget more: nothing to compare
    alone = decided(rows)[WITHIN_LATE]
    assert alone.decision == NOT_ESTABLISHED and "no Where2comm budget sends" in alone.evidence
    # a budget that sends 2^11 honest bytes (2^10 in paper bytes) and finds 70 % beats it (60 %)
    cheap = [
        scored("where2comm", 0.7, budget=1e-4, log2=10.0, honest=11.0, run=run, seed=s)
        for s, run in enumerate(("seed0", "seed1"))
    ]
    claim = decided(rows + cheap)[WITHIN_LATE]
    assert claim.decision == HOLDS and "budget 0.0001 (2,048 honest bytes)" in claim.evidence


def test_claims_round_trip_through_json(tmp_path) -> None:
    claims = pc.claims(world(gain=0.3), np.random.default_rng(0), RESAMPLING)
    back = ev.read_claims(ev.write_claims(claims, tmp_path))
    assert [c.statement for c in back] == [c.statement for c in claims]
    assert all(
        math.isnan(b.low) if math.isnan(a.low) else b == a
        for a, b in zip(claims, back, strict=True)
    )


def test_the_claims_table_gives_points_and_the_ceiling_as_a_share() -> None:
    claims = pc.claims(world(gain=0.3), np.random.default_rng(0), RESAMPLING)
    lines = pc.claims_table(claims, evidence=True).splitlines()
    assert lines[:2] == [
        "| claim | decision | estimate | 95 % CI | measured |",
        "|---|---|---:|---|---|",
    ]
    target = next(c for c in claims if c.statement == TARGET)
    assert f"| {TARGET} | {target.decision} | {100 * target.estimate:+.2f} | [" in lines[2]
    share = next(c for c in claims if c.statement == CEILING)
    assert f"| {CEILING} | {share.decision} | {share.estimate:.2f} |" in "\n".join(lines)
    every = next(line for line in lines if line.startswith(f"| {EVERY} |"))
    assert every.startswith(f"| {EVERY} | holds | n/a | – | gain by budget: ")
    short = pc.claims_table(claims, evidence=False).splitlines()
    assert short[0] == "| claim | decision | estimate | 95 % CI |" and len(short) == len(lines)


def test_blind_rows_are_their_own_setting_and_decide_the_blind_target() -> None:
    rows = world(gain=0.5)
    assert BLIND not in decided(rows)  # no blind rows, no blind claim
    # blind: Where2comm finds 20 % (both seeds), late fusion 60 %: a third, under a half
    blind = [
        scored("where2comm", 0.2, run=run, seed=s, blind=True)
        for s, run in enumerate(("seed0", "seed1"))
    ] + [scored("late_fusion", 0.6, blind=True)]
    claims = decided(rows + blind)
    assert claims[BLIND].decision == DOES_NOT_HOLD
    assert claims[BLIND].estimate == pytest.approx(
        np.mean([b.row.ap50 for b in blind[:2]]) / blind[2].row.ap50
    )
    # the sighted claims ignore the blind rows
    assert claims[TARGET] == decided(rows)[TARGET]
    assert [s.row.blind_ego for s in ev.pick(rows + blind, "late_fusion", blind=True)] == [True]
    assert [s.row.blind_ego for s in ev.pick(rows + blind, "late_fusion")] == [False]
