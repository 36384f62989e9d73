"""The hand-made result row the tests of tables, claims, plots and the demo start from."""

from __future__ import annotations

from typing import Any

from model.results.rows import ResultRow


def result_row(method: str, *, log2: float = 0.0, **values: Any) -> ResultRow:
    """A row of ``method`` at full budget, one round, the filter on, top-k, no noise, scored
    on one frame of one GT box; ``log2``: the paper's log2 bytes per frame, honest bytes
    ``2**log2`` (nothing sent at 0); ``values`` override any field."""
    base: dict[str, Any] = dict(
        budget=1.0,
        rounds=1,
        smoothing=True,
        selection="topk",
        threshold=None,
        loc_noise_m=0.0,
        paper_log2_bytes=log2,
        honest_bytes=2.0**log2 if log2 else 0.0,
        ap30=0.5,
        ap50=0.25,
        ap70=0.125,
        num_frames=1,
        num_gt=1,
    )
    return ResultRow(method=method, **(base | values))
