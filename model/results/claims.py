"""The paper benchmark's claims and targets, decided on paired bootstrap intervals, and their table.

A claim compares rows scored on the same test frames (:class:`Scored` keeps each row's
frames). Every comparison is a paired interval (:func:`devkit.uncertainty.bootstrap`: both sides
on the same resampled frames); where a method was trained with several seeds its AP is the mean
over the seeds, resampled jointly. :func:`devkit.uncertainty.decide` turns an interval into
"holds", "does not hold" or "not established" (the margin inside the interval).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coperception_uavs.core import io
from devkit.evaluate import FrameDetections
from devkit.uncertainty import (
    DOES_NOT_HOLD,
    HOLDS,
    NOT_ESTABLISHED,
    Interval,
    Resampling,
    bootstrap,
    decide,
    gain_share,
)
from model.methods.registry import METHODS
from model.results.rows import HEADLINE_TEST_SET, ResultRow
from model.results.tables import DASH, markdown_table, points

CLAIMS = "claims.json"
#: The intermediate baselines that send whole feature maps (the paper benchmark trains each once).
FULL_MAP = tuple(name for name, m in METHODS.items() if m.sends == "full maps")
#: The byte conventions a bandwidth claim is graded in, each a claim of its own: the honest
#: bytes (everything that travels) first, the paper's (feature values only) beside them.
CONVENTIONS = ("honest", "paper")
#: The targets the benchmark holds the model to (docs/benchmark.md, "Claims and targets").
TARGET_GAIN, TARGET_GAIN_FLOOR, TARGET_NO_COLLAB, TARGET_CEILING_SHARE = 0.08, 0.05, 0.50, 0.80


@dataclass(frozen=True)
class Scored:
    """A result row and the test frames it was scored on (for paired intervals)."""

    row: ResultRow
    frames: list[FrameDetections]


@dataclass(frozen=True)
class Claim:
    """One decided claim: the statistic's estimate and interval (AP fractions or a share)."""

    statement: str
    decision: str
    estimate: float
    low: float
    high: float
    evidence: str

    def to_dict(self) -> dict[str, Any]:
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in asdict(self).items()
        }


def write_claims(decided: Sequence[Claim], out_dir: str | Path) -> Path:
    """``out_dir/claims.json`` (``{"claims": [...]}``, non-finite values as null), atomically."""
    path = Path(out_dir) / CLAIMS
    io.write_json(path, {"claims": [c.to_dict() for c in decided]})
    return path


def read_claims(path: str | Path) -> list[Claim]:
    """The claims of a ``claims.json`` written by :func:`write_claims` (null read back as NaN)."""

    def value(v):
        return math.nan if v is None else v

    return [
        Claim(**{k: value(v) for k, v in c.items()}) for c in io.read_json(Path(path))["claims"]
    ]


# --------------------------------------------------------------------------- row lookup
def pick(
    scored: Sequence[Scored],
    method: str,
    *,
    budget: float | None = None,
    rounds: int | None = 1,
    smoothing: bool | None = True,
    variant: str = "",
    test_set: str = HEADLINE_TEST_SET,
    noise: float = 0.0,
) -> list[Scored]:
    """The rows of ``method`` at a setting (None: any), one per seed (run), in run order."""
    out = [
        s
        for s in scored
        if s.row.method == method
        and s.row.variant == variant
        and s.row.test_set == test_set
        and s.row.loc_noise_m == noise
        and (rounds is None or s.row.rounds == rounds)
        and (budget is None or s.row.budget == budget)
        and (smoothing is None or not s.row.budgeted or s.row.smoothing == smoothing)
    ]
    return sorted(out, key=lambda s: s.row.run)


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values))


def paired(
    groups: Sequence[Sequence[Scored]],
    combine: Callable[[list[float]], float],
    rng: np.random.Generator,
    resampling: Resampling,
) -> Interval:
    """Interval of ``combine([mean AP of each group])``: every row of every group on the same
    resampled frames, a group's seeds averaged."""
    flat = [s.frames for group in groups for s in group]
    sizes = [len(g) for g in groups]

    def grouped(aps: list[float]) -> float:
        means, start = [], 0
        for n in sizes:
            means.append(_mean(aps[start : start + n]))
            start += n
        return combine(means)

    return bootstrap(flat, grouped, rng, resampling)


def _claim(
    statement: str, interval: Interval, direction: str, margin: float, evidence: str
) -> Claim:
    return Claim(
        statement,
        decide(interval, direction, margin),
        interval.estimate,
        interval.low,
        interval.high,
        evidence,
    )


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
    interval = paired([none], lambda m: m[0], rng, rs)
    return [
        _claim(
            "Target: no_collab ≥ 50 AP@0.5",
            interval,
            "greater",
            TARGET_NO_COLLAB,
            f"mean of {len(none)} seeds {100 * interval.estimate:.2f}",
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
            _claim(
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
        _claim(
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
    return [_claim(statement, interval, "greater", 0.0, evidence)]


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
                _claim(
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
            _claim(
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
        out.append(_claim(statement, interval, "greater", 0.0, f"{better} − {worse}, one seed"))
    return out


CLAIM_MAKERS = (
    _target_gain,
    _target_no_collab,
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
    """The decided claims: AP differences in signed points, a share of the ceiling's gain as
    a share; ``evidence``: a last column with what each was measured on."""
    lines = []
    for c in decided:
        share = "ceiling" in c.statement  # a share of the ceiling's gain, not AP points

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
