"""The latency axis of ``cpuav evaluate --latency-ms``: which ages of the neighbours' messages a
dataset can give, and what each costs before any model runs (samples without a frame Δ earlier).

A latency Δ evaluates every ego at t with each neighbour's message made from that neighbour's
frame and pose at t − Δ (:func:`model.scoring.infer.detect_stale`). The frame must exist: a
dataset has one every ``sample_interval_s / (sweeps_per_sample + 1)`` (a keyframe or a sweep,
:meth:`devkit.dataset.CoUAVs.frame_period_ms`), so Δ must be a multiple of that period.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from coperception_uavs.core.errors import UserError
from devkit.dataset import FRAME_TOLERANCE_MS, CoUAVs
from model.results.rows import ResultRow, ordered
from model.results.tables import format_table


def check_latencies(
    latencies: Sequence[float],
    data: str | Path,
    version: str | None = None,
    layout: str | None = None,
) -> None:
    """Refuse, in one line, a negative latency or one the dataset has no frames for.

    :raises UserError: naming the latencies, the dataset's frame period and how to get sweeps.
    """
    negative = [d for d in latencies if d < 0]
    if negative:
        raise UserError(f"--latency-ms must be >= 0, not {', '.join(f'{d:g}' for d in negative)}")
    late = [d for d in latencies if d > 0]
    if not late:
        return
    period = CoUAVs(data, version, layout=layout).frame_period_ms()
    off = [d for d in late if period is None or not _multiple(d, period)]
    if off:
        every = "a single frame per flight" if period is None else f"a frame every {period:g} ms"
        raise UserError(
            f"--latency-ms {', '.join(f'{d:g}' for d in off)}: {data} has {every}, so no frame "
            "lies that long before a sample; a latency must be a multiple of the frame period "
            "(generate with --set dataset.sweeps_per_sample=S for frames sample_interval_s/(S+1) "
            "apart)"
        )


def _multiple(latency_ms: float, period_ms: float) -> bool:
    return abs(latency_ms - round(latency_ms / period_ms) * period_ms) <= FRAME_TOLERANCE_MS


def latency_rows(rows: Sequence[ResultRow]) -> list[ResultRow]:
    """Each run's rows at its default setting (its largest budget, one round, the filter on
    where it applies, no noise) at every latency, by method then latency."""
    chosen = [
        r for r in rows if r.rounds == 1 and r.loc_noise_m == 0 and (r.smoothing or not r.budgeted)
    ]
    top = {}
    for r in chosen:
        top[r.method, r.variant, r.run] = max(top.get((r.method, r.variant, r.run), 0.0), r.budget)
    return ordered(r for r in chosen if r.budget == top[r.method, r.variant, r.run])


def latency_report(rows: Sequence[ResultRow]) -> str:
    """What ``cpuav evaluate --latency-ms`` prints beside its table: AP against latency, and
    how many samples each latency left out."""
    chosen = latency_rows(rows)
    skipped = {r.latency_ms: r.extras.get("latency_skipped_samples", 0) for r in chosen}
    lines = [
        f"latency {ms:g} ms: {int(n)} sample(s) left out (no frame {ms:g} ms before them)"
        for ms, n in sorted(skipped.items())
        if ms > 0
    ]
    return "\n".join([format_table(chosen), *lines])
