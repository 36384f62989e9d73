"""The hand-made result rows and frames the tests of tables, claims, plots, the benchmarks and the
demo start from."""

from __future__ import annotations

from typing import Any

import numpy as np

from devkit.evaluate import FrameDetections
from model.results.rows import ResultRow

#: The frames of :func:`frames` and the GT boxes of each.
FRAMES, GT_PER_FRAME = 30, 10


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


def frames(found: float, seed: int = 0) -> list[FrameDetections]:
    """Frames whose predictions are exactly ``found`` of each frame's GT (± one box at random)."""
    rng = np.random.default_rng(seed)
    out = []
    for f in range(FRAMES):
        gt = np.zeros((GT_PER_FRAME, 7))
        gt[:, 0] = 10.0 * np.arange(GT_PER_FRAME) + f  # far apart: no box overlaps another
        gt[:, 3:6] = (4.5, 1.8, 1.5)
        n = int(np.clip(round(found * GT_PER_FRAME + rng.integers(-1, 2)), 0, GT_PER_FRAME))
        out.append(
            FrameDetections(
                pred_boxes=gt[:n].copy(),
                pred_scores=np.linspace(0.9, 0.5, n),
                pred_classes=np.zeros(n, np.int64),
                gt_boxes=gt,
                gt_classes=np.zeros(GT_PER_FRAME, np.int64),
                gt_visibility=np.full(GT_PER_FRAME, "4"),
                altitude_m=40.0,
                formation="discipline",
                town="downtown",
            )
        )
    return out
