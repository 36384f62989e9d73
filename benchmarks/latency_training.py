"""Latency-robust training: does training with late messages flatten Where2comm's curve?

    python -m benchmarks.latency_training --bench bench_paper --out bench_latency \\
        --results docs/results/latency-training [--size full] [--latencies 0 100 200 400]

From the paper benchmark's backbone (``--bench``: its OUT, after ``make bench-paper``),
Where2comm is fine-tuned twice exactly as that benchmark fine-tunes it (its plan's steps, rates,
warm-up, blind-ego share and seed 0), on training flights that have a frame every 100 ms: the
paper benchmark's training seed and towns, ``--train-flights`` discipline flights per town ×
altitude, ``--train-samples`` samples 0.4 s apart with three sweeps between keyframes. The two
runs differ in one thing (and in the samples that a flight's first keyframe adds to the fresh
run: it has no frame Δ_max before it, so the latency-robust run leaves it out):

- **fresh**: every message fresh (the backbone's cached features, as the paper benchmark
  trains);
- **latency-robust**: ``train.latency_ms`` = ``--latencies``: in each sample one ego, drawn at
  random, detects at t while each neighbour's message is made from its frame and pose Δ_j
  before, Δ_j drawn per neighbour (as V2X-ViT trains).

Both, and the paper benchmark's no_collab, are scored at each Δ on
:mod:`benchmarks.collab_axes`'s latency test flights (generated here into ``--out``; that
benchmark scores the paper benchmark's Where2comm, late and early fusion on them), all on the
samples that have a frame Δ_max before them. Decided, with paired bootstrap intervals over
those frames: each Where2comm's share at Δ_max of its Δ = 0 gain over no_collab (the issue's
target: ≥ 0.8 for the latency-robust one), and latency-robust − fresh in AP at Δ_max and in
the fall of AP from Δ = 0 to Δ_max (does it flatten the curve?).

Writes results.json, table.md, latency.png, latency_training.md and timings.json into
``--results``; data and runs stay in ``--out`` (a rerun resumes them). Measurement only:
nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.collab_axes import (
    LATENCY_SET,
    RUNS,
    displacements,
    latency_data,
    score_at_latencies,
    targets_and_timings,
)
from benchmarks.environment import write_env
from benchmarks.paper_benchmark import PLANS, data_config, generate, run_config, train_run
from benchmarks.paper_scoring import CPU, Scorer, make_test_set
from coperception_uavs.core import io
from coperception_uavs.core.errors import UserError
from devkit import plots
from devkit.uncertainty import Resampling, bootstrap, decide, gain_share
from model.results.doc_tables import latency_table
from model.results.evidence import Scored
from model.results.outputs import write_results
from model.results.rows import naming
from model.results.tables import markdown_table, points
from model.runtime.data import CachedFeatures
from model.scoring.infer import load_detector

#: The run label of the paper benchmark's no_collab, and of the two Where2comm fine-tuned here.
BENCHMARK, FRESH, ROBUST = "benchmark", "fresh", "latency-robust"
#: Where2comm at Δ_max keeps at least this share of its Δ = 0 gain (the issue's target).
TARGET_SHARE = 0.8


def train_data(args) -> Path:
    """The training flights with a frame every 100 ms (generated once; a rerun skips them)."""
    root = args.out / "data-train"
    extra = [
        *LATENCY_SET,
        f"dataset.discipline_per_cell={args.train_flights}",
        f"dataset.samples_per_flight={args.train_samples}",
    ]
    cfg = data_config(PLANS[args.size], "train", extra)
    args.timings["generate train"] = generate(root, cfg, args.train_seed, args.workers)
    return root


def fine_tune(args, root: Path) -> dict[str, tuple]:
    """Where2comm fine-tuned from the paper benchmark's backbone with fresh messages and
    latency-robust (the earlier frames need the encoder: no cached features)."""
    plan = PLANS[args.size]
    robust = "train.latency_ms=[" + ",".join(f"{d:g}" for d in args.latencies) + "]"
    extras = {FRESH: [], ROBUST: [robust, "train.cache_features=false"]}
    out = {}
    for run, extra in extras.items():
        cfg = run_config(
            "where2comm",
            plan.collab_steps,
            agents=plan.collab_agents,
            backbone=args.bench / "run-backbone",
            plan=plan,
            extra=extra,
        )
        source = CachedFeatures() if cfg.train.cache_features else None
        name = f"where2comm {run}"
        detector = train_run(name, cfg, root, args.out / f"run-{run}", args.timings, source)
        out[run] = (detector, cfg)
    return out


def _frames(scored: list[Scored], run: str, method: str, latency: float):
    return next(
        s.frames
        for s in scored
        if (s.row.run, s.row.method, s.row.latency_ms) == (run, method, latency)
    )


def decided_targets(scored: list[Scored], latencies, rng, resampling) -> list[list[str]]:
    """[statement, decision, estimate, interval]: each Where2comm's share at Δ_max of its Δ = 0
    gain over no_collab, and latency-robust − fresh at Δ_max and in the fall from Δ = 0."""
    longest = max(latencies)
    out = []
    base = [_frames(scored, BENCHMARK, "no_collab", d) for d in (longest, 0.0)]
    for run in (FRESH, ROBUST):
        own = [_frames(scored, run, "where2comm", d) for d in (longest, 0.0)]
        share = bootstrap(
            [own[0], base[0], own[1], base[1]],
            lambda m: gain_share(m[0] - m[1], 0.0, m[2] - m[3]),
            rng,
            resampling,
        )
        out.append(
            [
                f"Where2comm ({run}) at Δ = {longest:g} ms keeps ≥ 80 % of its Δ = 0 gain over "
                "no_collab",
                decide(share, "greater", TARGET_SHARE),
                f"{share.estimate:.2f}",
                f"[{share.low:.2f}, {share.high:.2f}]",
            ]
        )
    robust, fresh = (
        [_frames(scored, run, "where2comm", d) for d in (longest, 0.0)] for run in (ROBUST, FRESH)
    )
    comparisons = [
        (
            f"latency-robust > fresh at Δ = {longest:g} ms",
            [robust[0], fresh[0]],
            lambda m: m[0] - m[1],
            "greater",
        ),
        (
            f"latency-robust falls less than fresh from Δ = 0 to {longest:g} ms (the difference "
            "of the falls < 0)",
            [*robust, *fresh],
            lambda m: (m[1] - m[0]) - (m[3] - m[2]),
            "less",
        ),
    ]
    for statement, groups, combine, direction in comparisons:
        gap = bootstrap(groups, combine, rng, resampling)
        out.append(
            [
                statement,
                decide(gap, direction),
                points(gap.estimate),
                f"[{points(gap.low)}, {points(gap.high)}]",
            ]
        )
    return out


# --------------------------------------------------------------------------- report
def displacement_table(moved: dict[float, list]) -> str:
    lines = [[f"{d:g}", f"{m:.2f}", f"{top:.2f}", str(n)] for d, (m, top, n) in moved.items()]
    header = ["Δ (ms)", "mean m", "max m", "moving vehicles"]
    return markdown_table(header, ["---:"] * 4, lines)


def report(args, rows, moved, targets, timings) -> str:
    latencies = " ".join(f"{d:g}" for d in args.latencies)
    lines = [
        "# Latency-robust training, from the paper benchmark's backbone",
        "",
        f"Command: `python -m benchmarks.latency_training --bench {args.bench} --out {args.out} "
        f"--results {args.results} --size {args.size} --latencies {latencies} "
        f"--train-flights {args.train_flights} --train-samples {args.train_samples}`",
        "",
        f"Where2comm ({FRESH}, {ROBUST}): fine-tuned here on {args.train_flights} discipline "
        f"flight(s) per town × altitude of {args.train_samples} samples 0.4 s apart; "
        f"no_collab: the paper benchmark's checkpoint. Every model was trained on 5-UAV "
        "swarms. AP in %, 95 % bootstrap intervals over frames; honest log2 bytes per sample.",
        "",
        "## AP against the age of the neighbours' messages",
        "",
        latency_table([r for r in rows if r.test_set == "latency"]),
        "## How far the moving vehicles travelled in Δ",
        "",
        displacement_table(moved),
        *targets_and_timings(targets, timings),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", type=Path, required=True, help="the paper benchmark's OUT")
    parser.add_argument("--out", type=Path, required=True, help="data and runs (resumable)")
    parser.add_argument("--results", type=Path, required=True)
    parser.add_argument("--size", choices=sorted(PLANS), default="full", help="the benchmark's")
    parser.add_argument("--latencies", type=float, nargs="+", default=[0.0, 100.0, 200.0, 400.0])
    parser.add_argument("--workers", type=int, default=2, help="generation processes")
    parser.add_argument("--min-pixels", type=int, default=5)
    parser.add_argument("--train-seed", type=int, default=1000, help="the paper benchmark's")
    parser.add_argument("--test-seed", type=int, default=2000, help="the paper benchmark's")
    parser.add_argument("--train-flights", type=int, default=1, help="per town × altitude")
    parser.add_argument("--train-samples", type=int, default=5, help="per training flight")
    parser.add_argument("--flights", type=int, default=1, help="test flights per town × altitude")
    parser.add_argument("--resamples", type=int, default=1000)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def run(args) -> int:
    """The whole benchmark (:func:`main`'s, after parsing)."""
    args.timings = {}
    if 0.0 not in args.latencies or max(args.latencies) <= 0 or min(args.latencies) < 0:
        print("error: --latencies must hold 0 and a larger Δ, none negative", file=sys.stderr)
        return 2
    missing = [r for r in ("run-backbone", RUNS["no_collab"]) if not (args.bench / r).is_dir()]
    if missing:
        print(f"error: --bench {args.bench} has no {', '.join(missing)}", file=sys.stderr)
        return 2
    args.results.mkdir(parents=True, exist_ok=True)
    write_env(args.results)
    tuned = fine_tune(args, train_data(args))
    test_root = latency_data(args)
    start = time.perf_counter()
    test = make_test_set("latency", test_root, None, args.min_pixels)
    no_collab, no_collab_cfg = load_detector(args.bench / RUNS["no_collab"], CPU)
    runs = [(no_collab, no_collab_cfg, BENCHMARK)]
    runs += [(detector, cfg, run) for run, (detector, cfg) in tuned.items()]
    scorer = Scorer(args.resamples)
    samples = score_at_latencies(scorer, runs, test, args.latencies)
    args.timings["score latency"] = time.perf_counter() - start
    moved = displacements(test_root, samples, args.latencies)
    rng = np.random.default_rng(2022)
    targets = decided_targets(
        scorer.scored, args.latencies, rng, Resampling(resamples=args.resamples)
    )
    rows = [s.row for s in scorer.scored]
    write_results(rows, args.results, plots=False)
    plots.latency(rows, args.results / plots.LATENCY_PLOT, naming(rows))
    io.write_json(
        args.results / "latency_training.json", {"displacement": moved, "targets": targets}
    )
    io.write_text(args.results / "timings.json", json.dumps(args.timings, indent=1) + "\n")
    text = report(args, rows, moved, targets, args.timings)
    io.write_text(args.results / "latency_training.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
