"""benchmarks/latency_training.py: its targets and table, decided on hand-made rows whose AP and
frames are known beforehand (the run itself needs the paper benchmark's checkpoints)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from benchmarks import latency_training as lt
from devkit.evaluate import evaluate_frames
from devkit.uncertainty import DOES_NOT_HOLD, HOLDS, NOT_ESTABLISHED, Resampling
from model.results.doc_tables import latency_table
from model.results.evidence import Scored
from tests.result_rows import frames, result_row

RESAMPLING = Resampling(resamples=200)


def row(run: str, method: str, found: float, latency: float, seed: int) -> Scored:
    f = frames(found, seed)
    ap = evaluate_frames(f)["ap50"]
    extras = {"ap50_low": ap - 0.01, "ap50_high": ap + 0.01}
    values = dict(latency_ms=latency, ap50=ap, num_frames=len(f), test_set="latency")
    return Scored(result_row(method, run=run, extras=extras, **values), f)


def world(robust_at_400: float) -> list[Scored]:
    """no_collab finds 40 % at every Δ; both Where2comm 60 % at Δ = 0; at 400 ms the fresh one
    45 %, the latency-robust one ``robust_at_400``."""
    out = []
    for latency in (0.0, 400.0):
        late = latency > 0
        out += [
            row(lt.BENCHMARK, "no_collab", 0.4, latency, seed=1),
            row(lt.FRESH, "where2comm", 0.45 if late else 0.6, latency, seed=3),
            # the fresh run's frames where it finds as much: a difference of exactly 0
            row(lt.ROBUST, "where2comm", robust_at_400 if late else 0.6, latency, seed=3),
        ]
    return out


def decided(scored) -> list[list[str]]:
    return lt.decided_targets(scored, [0.0, 400.0], np.random.default_rng(0), RESAMPLING)


def test_a_robust_run_that_keeps_its_gain_flattens_the_curve() -> None:
    keeps_fresh, keeps_robust, above, flatter = decided(world(0.6))
    assert keeps_fresh[1] == DOES_NOT_HOLD
    assert keeps_robust[0].startswith(f"Where2comm ({lt.ROBUST}) at Δ = 400 ms keeps ≥ 80 %")
    assert keeps_robust[1] != DOES_NOT_HOLD and abs(float(keeps_robust[2]) - 1.0) < 0.15
    assert above[1] == HOLDS and flatter[1] == HOLDS
    assert float(above[2]) > 5 and float(flatter[2]) < -5  # AP points


def test_a_robust_run_that_falls_as_far_is_not_called_flatter() -> None:
    _, keeps_robust, above, flatter = decided(world(0.45))
    assert keeps_robust[1] == DOES_NOT_HOLD
    assert above[1] != HOLDS and flatter[1] != HOLDS and float(above[2]) == 0


def test_a_share_of_a_gain_that_is_not_there_is_not_established() -> None:
    """A Where2comm below no_collab at Δ = 0 has no gain to keep: its share is undefined."""
    scored = [s for s in world(0.6) if s.row.run != lt.FRESH]
    scored += [row(lt.FRESH, "where2comm", 0.2, d, seed=3) for d in (0.0, 400.0)]
    keeps_fresh, *_ = decided(scored)
    assert keeps_fresh[1] == NOT_ESTABLISHED and keeps_fresh[2] == "nan"


def test_the_table_names_each_where2comm_by_its_run() -> None:
    table = latency_table([s.row for s in world(0.6)]).splitlines()
    assert len(table) == 2 + 6
    names = {line.split(" | ")[0].lstrip("| ") for line in table[2:]}
    assert names == {
        "No Collaboration",
        *(f"Where2comm ({run})" for run in (lt.FRESH, lt.ROBUST)),
    }


def test_the_report_holds_the_command_the_tables_and_the_targets() -> None:
    args = SimpleNamespace(
        bench="bench_paper",
        out="bench_latency",
        results="docs/results/latency-training",
        size="full",
        latencies=[0.0, 400.0],
        train_flights=1,
        train_samples=5,
    )
    scored = world(0.6)
    targets = decided(scored)
    moved = {400.0: [2.34, 4.56, 747]}
    text = lt.report(args, [s.row for s in scored], moved, targets, {"score latency": 12.0})
    assert "--latencies 0 400 --train-flights 1 --train-samples 5`" in text
    assert "| 400 | 2.34 | 4.56 | 747 |" in text
    assert all(f"| {t[0]} | {t[1]} |" in text for t in targets)
    assert text.endswith("| score latency | 12 |\n")
