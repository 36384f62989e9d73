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

import numpy as np

from coperception_uavs.core.errors import UserError
from devkit.dataset import FRAME_TOLERANCE_MS, CoUAVs
from devkit.latency import moving_displacements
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


def moving_displacement(
    data: str | Path,
    split: str,
    latency_ms: float,
    version: str | None = None,
    layout: str | None = None,
) -> dict[str, float]:
    """What a latency costs in space on ``split``: the moving vehicles counted, and the mean and
    the largest distance (m) each travelled in the Δ before a sample
    (:func:`devkit.latency.moving_displacements`; NaN without any)."""
    db = CoUAVs(data, version, layout=layout)
    tokens = [t for scene in db.split(split) for t in db.samples(scene)]
    metres = moving_displacements(db, tokens, latency_ms)
    return {
        "moving_vehicles": len(metres),
        "moving_displacement_mean_m": float(np.mean(metres)) if len(metres) else float("nan"),
        "moving_displacement_max_m": float(np.max(metres)) if len(metres) else float("nan"),
    }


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
    for each latency the samples it left out and how far the moving vehicles travelled in it."""
    chosen = latency_rows(rows)
    extras = {r.latency_ms: r.extras for r in chosen if r.latency_ms > 0}
    lines = [
        f"latency {ms:g} ms: {int(e['latency_skipped_samples'])} sample(s) left out (no frame "
        f"{ms:g} ms before them); {int(e['moving_vehicles'])} moving vehicles travelled "
        f"{_metres(e['moving_displacement_mean_m'])} on average in it, at most "
        f"{_metres(e['moving_displacement_max_m'])}"
        for ms, e in sorted(extras.items())
    ]
    return "\n".join([format_table(chosen), *lines])


def _metres(value: float | None) -> str:
    """A distance of the extras (None where results.json stored a NaN)."""
    return "–" if value is None or value != value else f"{value:.2f} m"
