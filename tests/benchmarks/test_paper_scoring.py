"""The paper benchmark's scorer keeps what the evaluation puts in a row beside its own extras."""

from __future__ import annotations

import math
from pathlib import Path

from benchmarks.paper_scoring import CPU, Scorer, make_test_set
from model.methods.registry import build_detector
from model.scoring import evaluation
from model.scoring.infer import Setting, predict
from tests.model.conftest import small_run_config


def test_a_scored_row_keeps_the_ap_over_the_gt_the_swarm_sees(tiny_dataset: Path) -> None:
    cfg = small_run_config("no_collab")
    detector = build_detector(cfg.model).eval()
    test = make_test_set("tiny", tiny_dataset, None, min_pixels=5, seen=True)
    row = Scorer(resamples=20).score(detector, cfg, test, Setting(), run="seed0", cached=False)
    stream = predict(detector, cfg, tiny_dataset, "test", Setting(), device=CPU)
    plain, _ = evaluation.score(
        stream, test.tags, "no_collab", Setting(), run="seed0", seen=test.seen
    )
    assert {"ap50_seen", "num_gt_seen"} <= set(plain.extras)
    for key, value in plain.extras.items():
        assert row.extras[key] == value or (math.isnan(value) and math.isnan(row.extras[key]))
    assert {"ap50_low", "ap50_high", "edges", "recall_own"} <= set(row.extras)
