"""benchmarks/collab_axes.py: its targets and tables, decided on hand-made rows whose AP, bytes
and frames are known beforehand (the run itself needs the paper benchmark's checkpoints)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import collab_axes as axes
from devkit.evaluate import evaluate_frames
from devkit.uncertainty import DOES_NOT_HOLD, HOLDS, Resampling
from model.results.evidence import Scored
from tests.result_rows import frames, result_row

RESAMPLING = Resampling(resamples=200)


def row(
    test_set: str,
    method: str,
    found: float,
    *,
    budget=1.0,
    latency=0.0,
    honest=0.0,
    seed=0,
    threshold=None,
    selection="topk",
):
    f = frames(found, seed)
    ap = evaluate_frames(f)["ap50"]
    extras = {
        "ap50_low": ap - 0.01,
        "ap50_high": ap + 0.01,
        "edges": 20.0,
        "recall_neighbour_only": found / 2,
        "neighbour_only_share": 0.1,
    }
    return Scored(
        result_row(
            method,
            budget=budget,
            latency_ms=latency,
            honest_bytes=honest,
            honest_log2_bytes=float(np.log2(honest)) if honest else 0.0,
            ap50=ap,
            num_frames=len(f),
            test_set=test_set,
            extras=extras,
            selection="threshold" if threshold else selection,
            threshold=threshold,
        ),
        f,
    )


def world(w2c_at_10: float, late_gain_at_400: float, sparse_growth: float = 3.0) -> list[Scored]:
    """Where2comm finds 60 % at N = 5 and ``w2c_at_10`` at N = 10; its full map's bytes grow
    2× from 5 to 10 UAVs, budget 0.001's 1.5×, its sparse graph's (> 0.01) ``sparse_growth``×
    and its receiver cap's (0.04, finding 50 % then 70 %) 1.1×. With latency, no_collab finds 40 % at every Δ and
    Where2comm 60 % at Δ = 0, 40 % + ``late_gain_at_400`` at 400 ms."""
    out = []
    for n, w2c, full, cheap in (
        (5, 0.6, 2.0**25, 2.0**16),
        (10, w2c_at_10, 2.0**26, 1.5 * 2.0**16),
    ):
        out += [
            row(f"N={n}", "no_collab", 0.4, seed=n),
            row(f"N={n}", "where2comm", w2c, honest=full, seed=n + 1),
            row(f"N={n}", "where2comm", 0.5, budget=0.01, honest=cheap * 8, seed=n + 2),
            row(f"N={n}", "where2comm", 0.45, budget=0.001, honest=cheap, seed=n + 3),
            row(
                f"N={n}",
                "where2comm",
                0.5,
                honest=2.0**16 * (1 if n == 5 else sparse_growth),
                threshold=0.01,
            ),
            row(
                f"N={n}",
                "where2comm",
                0.5 if n == 5 else 0.7,
                budget=0.04,
                honest=2.0**19 * (1 if n == 5 else 1.1),
                selection="receiver_topk",
                seed=n + 4,
            ),
        ]
    for latency, w2c in ((0.0, 0.6), (400.0, 0.4 + late_gain_at_400)):
        out += [
            row("latency", "no_collab", 0.4, latency=latency, seed=7),
            row("latency", "where2comm", w2c, latency=latency, honest=2.0**25, seed=8),
        ]
    return out


def decided(rows) -> dict[str, list[str]]:
    found = axes.decided_targets(rows, [5, 10], [0.0, 400.0], np.random.default_rng(0), RESAMPLING)
    return {t[0]: t for t in found}


GROWS = "Where2comm (full map) at N = 10 ≥ at N = 5"
BYTES = (
    "Where2comm's honest bytes at budget 0.001 grow more slowly from N = 5 to 10 than the full "
    "graph's (its full map)"
)
SPARSE = (
    "Where2comm's honest bytes with its sparse graph (> 0.01) grow more slowly from N = 5 to 10 "
    "than the full graph's (its full map)"
)
CAPPED_GROWS = "Where2comm (top-k per receiver, budget 0.04) at N = 10 ≥ at N = 5"
CAPPED = (
    "Where2comm's honest bytes capped per receiver at budget 0.04 grow more slowly from N = 5 "
    "to 10 than the full graph's (its full map)"
)
KEEPS = (
    "Where2comm at Δ = 400 ms keeps ≥ 80 % of its Δ = 0 gain over no_collab (trained without "
    "latency)"
)


def test_more_uavs_that_find_more_hold_and_fewer_do_not() -> None:
    better, worse = decided(world(0.9, 0.2)), decided(world(0.3, 0.2))
    assert better[GROWS][1] == HOLDS and worse[GROWS][1] == DOES_NOT_HOLD
    assert better[BYTES][1] == HOLDS and better[BYTES][2] == "1.50× vs 2.00×"
    assert better[SPARSE][1] == DOES_NOT_HOLD and better[SPARSE][2] == "3.00× vs 2.00×"
    almost = decided(world(0.9, 0.2, sparse_growth=1.99))  # within rounding of the full graph
    assert almost[SPARSE][1] == DOES_NOT_HOLD and almost[SPARSE][2] == "1.99× vs 2.00×"
    assert better[CAPPED][1] == HOLDS and better[CAPPED][2] == "1.10× vs 2.00×"
    assert better[CAPPED_GROWS][1] == HOLDS and worse[CAPPED_GROWS][1] == HOLDS


def test_the_latency_share_of_the_gain() -> None:
    kept, lost = decided(world(0.6, 0.2)), decided(world(0.6, 0.05))
    assert kept[KEEPS][1] != DOES_NOT_HOLD and float(kept[KEEPS][2]) == pytest.approx(1.0, abs=0.15)
    assert lost[KEEPS][1] == DOES_NOT_HOLD and float(lost[KEEPS][2]) < 0.5


def test_the_tables_hold_every_row_with_its_setting() -> None:
    rows = world(0.9, 0.2)
    swarm = axes.swarm_table(rows, [5, 10]).splitlines()
    assert len(swarm) == 2 + 12 and swarm[3].startswith("| 5 | Where2comm | 1 | top-k | ")
    assert swarm[7].startswith("| 5 | Where2comm | 0.04 | top-k per receiver | ")
    assert "| 25.00 | 20.0 |" in swarm[3]
    moved = {400.0: [1.5, 3.0, 12]}
    latency = axes.latency_table(rows, moved).splitlines()
    assert len(latency) == 2 + 4
    assert any(
        line.startswith("| Where2comm | 400 |") and "1.50 / 3.00 (12)" in line for line in latency
    )
