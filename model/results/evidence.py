"""The evidence a claim is decided on: result rows with their test frames, paired bootstrap
intervals over those frames, and the decided :class:`Claim` with its JSON file.

A claim compares rows scored on the same test frames (:class:`Scored` keeps each row's frames).
Every comparison is a paired interval (:func:`devkit.uncertainty.bootstrap`: both sides on the
same resampled frames); where a method was trained with several seeds its AP is the mean over
the seeds, resampled jointly. :func:`devkit.uncertainty.decide` turns an interval into "holds",
"does not hold" or "not established" (the margin inside the interval).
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
from devkit.uncertainty import Interval, Resampling, bootstrap, decide
from model.results.rows import HEADLINE_TEST_SET, ResultRow

CLAIMS = "claims.json"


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
    blind: bool = False,
) -> list[Scored]:
    """The rows of ``method`` at a setting (None: any), one per seed (run), in run order;
    ``blind``: the rows scored with every ego blind (else the sighted ones), no latency."""
    out = [
        s
        for s in scored
        if s.row.method == method
        and s.row.variant == variant
        and s.row.test_set == test_set
        and s.row.loc_noise_m == noise
        and s.row.blind_ego == blind
        and s.row.latency_ms == 0
        and (rounds is None or s.row.rounds == rounds)
        and (budget is None or s.row.budget == budget)
        and (smoothing is None or not s.row.budgeted or s.row.smoothing == smoothing)
    ]
    return sorted(out, key=lambda s: s.row.run)


def mean_of(values: Sequence[float]) -> float:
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
            means.append(mean_of(aps[start : start + n]))
            start += n
        return combine(means)

    return bootstrap(flat, grouped, rng, resampling)


def claim_of(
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
