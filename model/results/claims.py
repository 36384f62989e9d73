"""The paper benchmark's claims and targets, decided on paired bootstrap intervals
(:mod:`model.results.evidence`), and their table."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from devkit.uncertainty import (
    DOES_NOT_HOLD,
    HOLDS,
    NOT_ESTABLISHED,
    Resampling,
    bootstrap,
    decide,
    gain_share,
)
from model.methods.registry import METHODS
from model.results.evidence import Claim, Scored, claim_of, mean_of, paired, pick
from model.results.rows import ResultRow
from model.results.tables import DASH, markdown_table, points

#: The intermediate baselines that send whole feature maps (the paper benchmark trains each once).
FULL_MAP = tuple(name for name, m in METHODS.items() if m.sends == "full maps")
#: The byte conventions a bandwidth claim is graded in, each a claim of its own: the honest
#: bytes (everything that travels) first, the paper's (feature values only) beside them.
CONVENTIONS = ("honest", "paper")
#: The targets the benchmark holds the model to (docs/benchmark.md, "Claims and targets").
TARGET_GAIN, TARGET_GAIN_FLOOR, TARGET_CEILING_SHARE = 0.08, 0.05, 0.80
#: The single-agent detector at the CPU default: AP@0.5 and AP@0.7 (fractions).
TARGET_NO_COLLAB = {"ap50": 0.15, "ap70": 0.05}
#: Blind ego, full map: Where2comm's AP@0.5 as a share of late fusion's.
TARGET_BLIND_SHARE = 0.5
#: The recall group (``ResultRow.extras``) of the GT that only a neighbour's cameras see.
NEIGHBOUR_ONLY = "recall_neighbour_only"


# --------------------------------------------------------------------------- the claims
def _target_gain(s, rng, rs) -> list[Claim]:
    full, none = pick(s, "where2comm", budget=1.0), pick(s, "no_collab")
    if not (full and none):
        return []
    interval = paired([full, none], lambda m: m[0] - m[1], rng, rs)
    decision = decide(interval, "greater", TARGET_GAIN_FLOOR)
    if decision == HOLDS and interval.estimate < TARGET_GAIN:
        decision = DOES_NOT_HOLD
    return [
        Claim(
            "Target: Where2comm (full budget, 1 round) − no_collab ≥ +8 AP@0.5, CI excluding +5",
            decision,
            interval.estimate,
            interval.low,
            interval.high,
            f"{len(full)} seeds each; missed by {points(TARGET_GAIN - interval.estimate)}"
            if interval.estimate < TARGET_GAIN
            else "met",
        )
    ]


def _target_no_collab(s, rng, rs) -> list[Claim]:
    none = pick(s, "no_collab")
    if not none:
        return []
    out = []
    for key, target in TARGET_NO_COLLAB.items():
        at = replace(rs, iou_threshold=int(key[2:]) / 100)
        interval = bootstrap([r.frames for r in none], mean_of, rng, at)
        label = f"AP@0.{key[2]}"
        estimate = interval.estimate
        out.append(
            Claim(
                f"Target: no_collab ≥ {100 * target:.0f} {label}",
                decide(interval, "greater", target),
                estimate,
                interval.low,
                interval.high,
                f"mean of {len(none)} seeds {100 * estimate:.2f}"
                + (f"; missed by {points(target - estimate)}" if estimate < target else ""),
            )
        )
    return out


def _target_neighbour_recall(s, rng, rs) -> list[Claim]:
    """Where2comm (full map, 1 round) recalls at least the share of the GT that only a
    neighbour sees that late fusion does (recall at IoU 0.5, first seed; point estimates:
    the recall split has no per-frame resampling)."""
    full, late = pick(s, "where2comm", budget=1.0), pick(s, "late_fusion")
    if not (full and late and NEIGHBOUR_ONLY in full[0].row.extras):
        return []
    ours, theirs = full[0].row.extras[NEIGHBOUR_ONLY], late[0].row.extras[NEIGHBOUR_ONLY]
    nan = math.nan
    return [
        Claim(
            "Target: Where2comm (full map, 1 round) recalls ≥ late fusion's share of the GT "
            "only a neighbour sees",
            HOLDS if ours >= theirs else DOES_NOT_HOLD,
            ours - theirs,
            nan,
            nan,
            f"recall@0.5 {100 * ours:.1f} % vs {100 * theirs:.1f} % (first seed; a difference "
            "of recalls, no interval)",
        )
    ]


def _target_every_baseline(s, rng, rs) -> list[Claim]:
    """Every intermediate (feature-sending) method at the full map > no_collab."""
    none = pick(s, "no_collab")
    out = []
    for name in ("where2comm", *FULL_MAP):
        rows = pick(s, name, budget=1.0 if METHODS[name].budgeted else None)
        if not (rows and none):
            continue
        interval = paired([rows, none], lambda m: m[0] - m[1], rng, rs)
        out.append(
            claim_of(
                f"Target: {METHODS[name].title} (full map) > no_collab",
                interval,
                "greater",
                0.0,
                f"{METHODS[name].title} − no_collab, {len(rows)} seed(s)",
            )
        )
    return out


def _target_blind(s, rng, rs) -> list[Claim]:
    """With every ego blind, Where2comm (full map) reaches ≥ half of late fusion's AP@0.5."""
    full, late = pick(s, "where2comm", budget=1.0, blind=True), pick(s, "late_fusion", blind=True)
    if not (full and late):
        return []
    interval = paired([full, late], lambda m: m[0] / m[1] if m[1] > 0 else math.nan, rng, rs)
    return [
        claim_of(
            "Target: blind ego, full map: Where2comm ≥ 50 % of late fusion's AP@0.5",
            interval,
            "greater",
            TARGET_BLIND_SHARE,
            f"AP@0.5 {100 * full[0].row.ap50:.2f} vs {100 * late[0].row.ap50:.2f} "
            "(a share, not AP)",
        )
    ]


def log2_bytes_in(row: ResultRow, convention: str) -> float:
    """A row's log2 bytes per frame in a byte ``convention`` of :data:`CONVENTIONS`."""
    return row.honest_log2_bytes if convention == "honest" else row.paper_log2_bytes


def cheap_budget(
    s: Sequence[Scored], convention: str = "honest"
) -> tuple[Scored | None, list[Scored]]:
    """The best full-map baseline (by its point estimate) and Where2comm's rows at the largest
    budget whose bytes are ≤ 1/100 of that baseline's, in the byte ``convention``."""
    baselines = [b for m in FULL_MAP for b in pick(s, m)]
    if not baselines:
        return None, []
    best = max(baselines, key=lambda b: b.row.ap50)
    limit = log2_bytes_in(best.row, convention) - math.log2(100)
    budgets = sorted(
        {
            r.row.budget
            for r in pick(s, "where2comm")
            if r.row.budget > 0 and log2_bytes_in(r.row, convention) <= limit
        }
    )
    return best, (pick(s, "where2comm", budget=budgets[-1]) if budgets else [])


def _in(convention: str) -> str:
    return "honest bytes" if convention == "honest" else "bytes (the paper's convention)"


def _cheap_vs_full_map(s, rng, rs) -> list[Claim]:
    out = []
    for convention in CONVENTIONS:
        best, cheap = cheap_budget(s, convention)
        if best is None or not cheap:
            continue
        interval = paired([cheap, [best]], lambda m: m[0] - m[1], rng, rs)
        row, unit = cheap[0].row, f"{convention} log2 bytes"
        out.append(
            claim_of(
                f"Where2comm at ≤ 1/100 of the full-map {_in(convention)} ≥ the best "
                "full-map baseline",
                interval,
                "greater",
                0.0,
                f"Where2comm at budget {row.budget:g} ({log2_bytes_in(row, convention):.2f} "
                f"{unit}) − {best.row.title} ({log2_bytes_in(best.row, convention):.2f}); "
                "the baseline chosen by its estimate",
            )
        )
    return out


def _full_vs_late(s, rng, rs) -> list[Claim]:
    full, late = pick(s, "where2comm", budget=1.0), pick(s, "late_fusion")
    if not (full and late):
        return []
    interval = paired([full, late], lambda m: m[0] - m[1], rng, rs)
    return [
        claim_of(
            "Where2comm at full budget > late fusion",
            interval,
            "greater",
            0.0,
            "Where2comm (full budget, 1 round) − late fusion",
        )
    ]


def _within_late_fusion_bytes(s, rng, rs) -> list[Claim]:
    """Where2comm (1 round) at the largest budget that sends no more honest bytes than late
    fusion's boxes, against late fusion."""
    late = pick(s, "late_fusion")
    if not late:
        return []
    limit = late[0].row.honest_bytes
    statement = "Target: Where2comm at no more honest bytes than late fusion ≥ late fusion"
    budgets = sorted(
        {r.row.budget for r in pick(s, "where2comm") if 0 < r.row.honest_bytes <= limit}
    )
    if not budgets:
        nan = math.nan
        evidence = f"no Where2comm budget sends ≤ late fusion's {limit:,.0f} honest bytes"
        return [Claim(statement, NOT_ESTABLISHED, nan, nan, nan, evidence)]
    cheap = pick(s, "where2comm", budget=budgets[-1])
    interval = paired([cheap, late], lambda m: m[0] - m[1], rng, rs)
    evidence = (
        f"Where2comm at budget {budgets[-1]:g} ({cheap[0].row.honest_bytes:,.0f} honest bytes) "
        f"− late fusion ({limit:,.0f})"
    )
    return [claim_of(statement, interval, "greater", 0.0, evidence)]


def _rounds(s, rng, rs) -> list[Claim]:
    """Extra rounds against 1 round at no fewer honest bytes: the 1-round row at the smallest
    budget that sends at least as much (the largest one where none does, said so); the raw
    difference decides, the difference net of the same rounds at zero budget is evidence."""
    out = []
    one_round = [r for r in pick(s, "where2comm") if r.row.budget > 0]
    for rounds in sorted({r.row.rounds for r in pick(s, "where2comm", rounds=None)} - {1}):
        zero_r, zero_1 = (
            pick(s, "where2comm", budget=0.0, rounds=rounds),
            pick(s, "where2comm", budget=0.0),
        )
        for budget in (1.0, 0.01):
            more = pick(s, "where2comm", budget=budget, rounds=rounds)
            if not (more and one_round):
                continue
            sends = more[0].row.honest_bytes
            richer = [r for r in one_round if r.row.honest_bytes >= sends]
            by_bytes = sorted(richer or one_round, key=lambda r: r.row.honest_bytes)
            match = by_bytes[0] if richer else by_bytes[-1]
            one = pick(s, "where2comm", budget=match.row.budget)
            interval = paired([more, one], lambda m: m[0] - m[1], rng, rs)
            ratio = one[0].row.honest_bytes / sends if sends else math.inf
            evidence = (
                f"AP({rounds} r, budget {budget:g}) − AP(1 r, budget {one[0].row.budget:g}); "
                f"honest bytes {sends:,.0f} vs {one[0].row.honest_bytes:,.0f} "
                f"({ratio:.2f}×{'' if richer else ': no 1-round row sends as much'})"
            )
            if zero_r and zero_1:
                net = paired(
                    [more, one, zero_r, zero_1], lambda m: (m[0] - m[1]) - (m[2] - m[3]), rng, rs
                )
                evidence += f"; net of the zero-budget control {points(net.estimate)}"
            out.append(
                claim_of(
                    f"{rounds} rounds at budget {budget:g} ≥ 1 round at no fewer honest bytes",
                    interval,
                    "greater",
                    0.0,
                    evidence,
                )
            )
    return out


def _ceiling_share(s, rng, rs) -> list[Claim]:
    none, ceiling = pick(s, "no_collab"), pick(s, "early_fusion")
    out = []
    for convention in CONVENTIONS:
        _, cheap = cheap_budget(s, convention)
        if not (cheap and none and ceiling):
            continue
        interval = paired([cheap, none, ceiling], lambda m: gain_share(*m), rng, rs)
        out.append(
            claim_of(
                f"Where2comm at ≤ 1/100 of the full-map {_in(convention)} reaches ≥ 80 % of "
                "the early-fusion ceiling's gain",
                interval,
                "greater",
                TARGET_CEILING_SHARE,
                f"share of the gain at budget {cheap[0].row.budget:g} (a share, not AP)",
            )
        )
    return out


def _every_budget(s, rng, rs) -> list[Claim]:
    none = pick(s, "no_collab")
    budgets = sorted({r.row.budget for r in pick(s, "where2comm") if r.row.budget > 0})
    parts, decisions = [], []
    for budget in budgets:
        interval = paired(
            [pick(s, "where2comm", budget=budget), none], lambda m: m[0] - m[1], rng, rs
        )
        decisions.append(decide(interval, "greater", 0.0))
        parts.append(
            f"{budget:g}: {points(interval.estimate)} [{points(interval.low)}, {points(interval.high)}]"
        )
    if not parts:
        return []
    decision = (
        HOLDS
        if all(d == HOLDS for d in decisions)
        else DOES_NOT_HOLD
        if DOES_NOT_HOLD in decisions
        else NOT_ESTABLISHED
    )
    return [
        Claim(
            "Where2comm is above no collaboration at every budget > 0",
            decision,
            math.nan,
            math.nan,
            math.nan,
            "gain by budget: " + "; ".join(parts),
        )
    ]


def _ablation(s, rng, rs) -> list[Claim]:
    variants = {v: pick(s, "where2comm", budget=1.0, variant=v) for v in ("+MHA", "+SPE", "+SCM")}
    if not all(variants.values()):
        return []
    out = []
    for statement, better, worse in (("SPE helps", "+SPE", "+MHA"), ("SCM helps", "+SCM", "+SPE")):
        interval = paired([variants[better], variants[worse]], lambda m: m[0] - m[1], rng, rs)
        out.append(claim_of(statement, interval, "greater", 0.0, f"{better} − {worse}, one seed"))
    return out


CLAIM_MAKERS = (
    _target_gain,
    _target_no_collab,
    _target_neighbour_recall,
    _target_every_baseline,
    _target_blind,
    _cheap_vs_full_map,
    _full_vs_late,
    _within_late_fusion_bytes,
    _rounds,
    _ceiling_share,
    _every_budget,
    _ablation,
)


def claims(
    scored: Sequence[Scored], rng: np.random.Generator, resampling: Resampling | None = None
) -> list[Claim]:
    """Every claim and target the rows allow, decided."""
    resampling = resampling or Resampling()
    return [c for make in CLAIM_MAKERS for c in make(scored, rng, resampling)]


def claims_table(decided: Sequence[Claim], *, evidence: bool) -> str:
    """The decided claims: AP differences in signed points, a share (of the ceiling's gain,
    of late fusion's AP) as a share; ``evidence``: a last column with what each was measured
    on."""
    lines = []
    for c in decided:
        share = "(a share, not AP)" in c.evidence

        def number(value: float, share: bool = share) -> str:
            return (
                ("n/a" if not math.isfinite(value) else f"{value:.2f}") if share else points(value)
            )

        interval = DASH if not math.isfinite(c.low) else f"[{number(c.low)}, {number(c.high)}]"
        lines.append([c.statement, c.decision, number(c.estimate), interval])
        if evidence:
            lines[-1].append(c.evidence)
    header = ["claim", "decision", "estimate", "95 % CI"] + (["measured"] if evidence else [])
    return markdown_table(header, ["---", "---", "---:", "---"] + ["---"] * evidence, lines)
