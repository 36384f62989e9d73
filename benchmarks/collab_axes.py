"""Larger swarms and late messages, scored with the paper benchmark's checkpoints.

    python -m benchmarks.collab_axes --bench bench_paper --out bench_axes \\
        --results docs/results/axes [--size full] [--sizes 3 5 10] [--latencies 0 100 200 400]

An empty ``--sizes`` or ``--latencies`` leaves that axis out.

The models are the paper benchmark's (``--bench``: its OUT, after ``make bench-paper``), all
trained on 5-UAV swarms: no_collab and Where2comm (its first seed), late fusion (the backbone's
boxes, exchanged) and early fusion. Two axes, each on test flights made as the paper
benchmark's headline set (discipline flights from its test seed, so the same towns), one per
town × altitude (``--flights``):

1. **Swarm size.** The flights flown by N UAVs for each of ``--sizes`` (``--samples`` each); every method at the full
   map, Where2comm also at budgets 0.01 and 0.001 and with its confidence-aware sparse graph
   (its threshold, uncapped). Per row: AP@0.5 with its bootstrap interval,
   honest bytes and the directed edges that carried bytes, per sample, and the recall of the
   GT that only a neighbour sees. Where2comm at the largest N against N = 5: an interval from
   independent resamples of the two test sets, which share no frame
   (:func:`devkit.uncertainty.bootstrap_independent`).
2. **Latency.** The same flights at 5 UAVs, three samples 0.4 s apart with three sweeps between
   keyframes (a frame every 100 ms). Every method at each Δ of ``--latencies``, all on the
   samples that have a frame Δ_max before them (a flight's first sample has none), so that every
   Δ is scored on the same frames; the moving vehicles' displacement at each Δ; Where2comm's
   gain over no_collab at each Δ as a share of its gain at Δ = 0 (a paired interval).

Writes results.json and table.md (every row), latency.png (AP against Δ) and axes.md (the two
tables and the targets) into ``--results``; the data stays in ``--out`` (``--data-only``
generates it and stops, say while the paper benchmark trains; a later run skips what is
there). Measurement only: nothing is asserted. Latency-robust training has its own benchmark,
:mod:`benchmarks.latency_training`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.environment import write_env
from benchmarks.paper_benchmark import PLANS, data_config, generate, run_config
from benchmarks.paper_scoring import CPU, Scorer, TestSet, make_test_set
from coperception_uavs.core import io
from devkit import plots
from devkit.dataset import CoUAVs
from devkit.latency import moving_displacements
from devkit.torch_dataset import CollabDetectionDataset
from devkit.uncertainty import (
    DOES_NOT_HOLD,
    HOLDS,
    Resampling,
    bootstrap,
    bootstrap_independent,
    decide,
    gain_share,
)
from model.methods.registry import build_detector
from model.results.evidence import Scored
from model.results.outputs import write_results
from model.results.rows import row_order
from model.results.tables import DASH, SELECTION, markdown_table, percent, points, timings_table
from model.runtime.data import CachedFeatures, dataset_config
from model.scoring.infer import Setting, load_detector

#: The budgets Where2comm is scored at besides the full map on the swarm-size axis.
CHEAP_BUDGETS = (0.01, 0.001)
#: Its budgets with a cap per receiver over all its senders (``receiver_topk``): 0.04 costs at
#: N = 5 what the per-message 0.01 costs (4 senders × 0.01), and stays that as N grows.
RECEIVER_BUDGETS = (0.04, 0.01)
#: The latency test flights: samples 0.4 s apart, a sweep every 100 ms between them.
LATENCY_SET = ("dataset.sample_interval_s=0.4", "dataset.sweeps_per_sample=3")
LATENCY_SAMPLES = 3
#: The paper benchmark's run directory of each method ("": the backbone, whose boxes late
#: fusion exchanges).
RUNS = {
    "no_collab": "run-no_collab-s0",
    "where2comm": "run-where2comm-s0",
    "early_fusion": "run-early_fusion",
    "": "run-backbone",
}
#: Where2comm at the largest Δ keeps at least this share of its Δ = 0 gain (the target).
TARGET_LATENCY_SHARE = 0.8
#: Bytes grow "more slowly" than the full graph's only below this share of its growth: bytes are
#: exact counts, but a sparse graph that sends nearly every cell grows within a rounding of it.
SLOWER_GROWTH_SHARE = 0.95


def load_models(bench: Path) -> dict[str, tuple]:
    """(detector, config) of each method, from the paper benchmark's run directories."""
    models = {name: load_detector(bench / run, CPU) for name, run in RUNS.items() if name}
    backbone, _ = load_detector(bench / RUNS[""], CPU)
    late_cfg = run_config("late_fusion", 1)
    late = build_detector(late_cfg.model).eval()
    late.load_state_dict(backbone.state_dict(), strict=False)
    models["late_fusion"] = (late, late_cfg)
    return models


def settings_of(name: str, cfg) -> list[Setting]:
    """The full map; Where2comm also at :data:`CHEAP_BUDGETS`, with its confidence-aware
    sparse graph (every cell whose confidence exceeds its ``model.comm.threshold``, no cap: an
    edge whose sender is confident of nothing in the receiver's square carries nothing), and
    capped per receiver at :data:`RECEIVER_BUDGETS`."""
    if name != "where2comm":
        return [Setting(1.0, 1)]
    comm = cfg.model.comm
    sparse = Setting(1.0, 1, comm.smoothing, selection="threshold", threshold=comm.threshold)
    capped = [Setting(b, 1, comm.smoothing, selection="receiver_topk") for b in RECEIVER_BUDGETS]
    return [*(Setting(b, 1, comm.smoothing) for b in (1.0, *CHEAP_BUDGETS)), sparse, *capped]


def swarm_data(args, n: int) -> Path:
    """The test flights flown by ``n`` UAVs (generated once; a rerun skips them)."""
    root = args.out / f"data-N{n}"
    extra = [f"swarm.num_uavs={n}", *_flights(args), f"dataset.samples_per_flight={args.samples}"]
    cfg = data_config(PLANS[args.size], "discipline", extra)
    args.timings[f"generate N={n}"] = generate(root, cfg, args.test_seed, args.workers)
    return root


def latency_data(args) -> Path:
    """The latency test flights (generated once; a rerun skips them)."""
    root = args.out / "data-latency"
    extra = [*LATENCY_SET, *_flights(args), f"dataset.samples_per_flight={LATENCY_SAMPLES}"]
    cfg = data_config(PLANS[args.size], "discipline", extra)
    args.timings["generate latency"] = generate(root, cfg, args.test_seed, args.workers)
    return root


def _flights(args) -> list[str]:
    return [] if args.flights is None else [f"dataset.discipline_per_cell={args.flights}"]


def swarm_axis(args, models, scorer: Scorer) -> None:
    """Score every method on the test flights at each N."""
    data_cfg = dataset_config(run_config("no_collab", 1))
    backbone = models["no_collab"][0]  # every fine-tuned model shares its frozen encoder
    for n in args.sizes:
        root = swarm_data(args, n)
        start = time.perf_counter()
        source = CachedFeatures()  # one cache per test set: sample tokens repeat across N
        source.dataset(CollabDetectionDataset(root, "test", data_cfg), backbone, CPU)
        test = make_test_set(f"N={n}", root, source, args.min_pixels, seen=True)
        for name, (detector, cfg) in models.items():
            for setting in settings_of(name, cfg):
                cached = name != "early_fusion"  # it lifts the images itself
                scorer.score(detector, cfg, test, setting, run="seed0", cached=cached)
        args.timings[f"score N={n}"] = time.perf_counter() - start


def latency_axis(args, models, scorer: Scorer) -> list[str]:
    """Score every method at every Δ on the samples that have a frame Δ_max before them;
    returns those samples' tokens."""
    root = latency_data(args)
    start = time.perf_counter()
    test = make_test_set("latency", root, None, args.min_pixels)
    runs = [(detector, cfg, "seed0") for detector, cfg in models.values()]
    samples = score_at_latencies(scorer, runs, test, args.latencies)
    args.timings["score latency"] = time.perf_counter() - start
    return samples


def score_at_latencies(scorer: Scorer, runs, test: TestSet, latencies) -> list[str]:
    """Every (detector, config, run) of ``runs`` at its full map at each Δ of ``latencies``, all
    on the samples that have a frame Δ_max before them (the largest Δ, scored first, fixes
    them); returns those samples' tokens."""
    keep: set[str] | None = None
    for latency in sorted(latencies, reverse=True):
        for detector, cfg, run in runs:
            setting = Setting(1.0, 1, cfg.model.comm.smoothing, latency_ms=latency)
            scorer.score(detector, cfg, test, setting, run=run, cached=False, keep=keep)
            keep = set(scorer.samples[-1]) if keep is None else keep
    return sorted(keep or ())


def displacements(root: Path, samples: list[str], latencies: list[float]) -> dict[float, list]:
    """Δ → [mean m, max m, vehicles] of the moving vehicles' travel in the Δ before a sample."""
    db = CoUAVs(root)
    out = {}
    for latency in (d for d in latencies if d > 0):
        metres = moving_displacements(db, samples, latency)
        top = float(metres.max()) if len(metres) else 0.0
        out[latency] = [float(metres.mean()) if len(metres) else 0.0, top, len(metres)]
    return out


# --------------------------------------------------------------------------- tables
def ap_cell(row) -> str:
    """A row's AP@0.5 with its bootstrap interval, in %."""
    low, high = row.extras["ap50_low"], row.extras["ap50_high"]
    return f"{100 * row.ap50:.2f} [{100 * low:.2f}, {100 * high:.2f}]"


def bytes_cell(row) -> str:
    """A row's honest log2 bytes per sample ("–" where it sends nothing)."""
    return f"{row.honest_log2_bytes:.2f}" if row.honest_bytes else "–"


def swarm_table(scored: list[Scored], sizes: list[int]) -> str:
    """AP@0.5, honest bytes, edges and neighbour-only recall against N."""
    lines = [
        [
            str(n),
            s.row.title,
            f"{s.row.budget:g}" if s.row.budgeted else "–",
            SELECTION.cell(s.row),
            ap_cell(s.row),
            percent(s.row.extras.get("ap50_seen")),
            bytes_cell(s.row),
            f"{s.row.extras['edges']:.1f}",
            percent(s.row.extras["recall_neighbour_only"]),
            percent(s.row.extras["neighbour_only_share"]),
            str(s.row.num_frames),
        ]
        for n in sizes
        for s in scored
        if s.row.test_set == f"N={n}"
    ]
    header = ["N", "method", "budget", "selection", "AP@0.5 [95 % CI]", "AP@0.5, seen GT"]
    header += ["honest log2 B", "edges", "recall, neighbour-only GT"]
    header += ["neighbour-only share of GT", "frames"]
    return markdown_table(header, ["---:", "---", "---:", "---", "---"] + ["---:"] * 6, lines)


def latency_table(scored: list[Scored], moved: dict[float, list]) -> str:
    """AP@0.5 and bytes against Δ, with the moving vehicles' displacement at that Δ."""
    rows = sorted((s.row for s in scored if s.row.test_set == "latency"), key=row_order)
    lines = []
    for r in rows:
        mean, top, count = moved.get(r.latency_ms, [0.0, 0.0, 0])
        lines.append(
            [
                r.title,
                f"{r.latency_ms:g}",
                ap_cell(r),
                bytes_cell(r),
                f"{mean:.2f} / {top:.2f} ({count})",
                str(r.num_frames),
            ]
        )
    header = ["method", "Δ (ms)", "AP@0.5 [95 % CI]", "honest log2 B"]
    header += ["moving vehicles moved, mean / max m (n)", "frames"]
    return markdown_table(header, ["---", "---:", "---", "---:", "---", "---:"], lines)


def _row(
    scored,
    test_set: str,
    method: str,
    budget: float = 1.0,
    latency: float = 0.0,
    selection: str = "topk",
) -> Scored:
    return next(
        s
        for s in scored
        if (s.row.test_set, s.row.method, s.row.budget, s.row.latency_ms, s.row.selection)
        == (test_set, method, budget, latency, selection)
    )


def decided_targets(scored, sizes, latencies, rng, resampling) -> list[list[str]]:
    """[statement, decision, estimate, interval] of each target the rows allow: Where2comm at
    the largest N ≥ at N = 5 (its full map, and capped per receiver where scored); its honest
    bytes (smallest budget, its confidence-aware sparse graph, capped per receiver) grow more
    slowly in N than its full map's (below :data:`SLOWER_GROWTH_SHARE` of its growth); at the
    largest Δ it keeps ≥ 80 % of its Δ = 0 gain over no_collab."""
    out = []
    largest = max(sizes, default=0)
    capped = sorted({s.row.budget for s in scored if s.row.selection == "receiver_topk"})
    if 5 in sizes and largest > 5:
        kinds = [("full map", 1.0, "topk")]
        kinds += [(f"top-k per receiver, budget {b:g}", b, "receiver_topk") for b in capped[-1:]]
        for words, budget, selection in kinds:
            big, five = (
                _row(scored, f"N={n}", "where2comm", budget, selection=selection)
                for n in (largest, 5)
            )
            gap = bootstrap_independent(
                [big.frames, five.frames], lambda m: m[0] - m[1], rng, resampling
            )
            out.append(
                [
                    f"Where2comm ({words}) at N = {largest} ≥ at N = 5",
                    decide(gap, "greater"),
                    points(gap.estimate),
                    f"[{points(gap.low)}, {points(gap.high)}]",
                ]
            )

        def growth(budget: float, selection: str = "topk") -> float:
            at = (
                _row(scored, f"N={n}", "where2comm", budget, selection=selection)
                for n in (largest, 5)
            )
            big_row, five_row = (s.row for s in at)
            return big_row.honest_bytes / five_row.honest_bytes

        cheap = min(CHEAP_BUDGETS)
        sparse = [s.row for s in scored if s.row.selection == "threshold"]
        graphs = [(f"at budget {cheap:g}", growth(cheap))]
        if sparse:
            graphs.append(
                (f"with its sparse graph (> {sparse[0].threshold:g})", growth(1.0, "threshold"))
            )
        graphs += [
            (f"capped per receiver at budget {b:g}", growth(b, "receiver_topk")) for b in capped
        ]
        for words, grown in graphs:
            out.append(
                [
                    f"Where2comm's honest bytes {words} grow more slowly from N = 5 to "
                    f"{largest} than the full graph's (its full map)",
                    HOLDS if grown < SLOWER_GROWTH_SHARE * growth(1.0) else DOES_NOT_HOLD,
                    f"{grown:.2f}× vs {growth(1.0):.2f}×",
                    DASH,
                ]
            )
    longest = max(latencies, default=0.0)
    if 0 in latencies and longest > 0:
        groups = [
            _row(scored, "latency", m, latency=d).frames
            for d in (longest, 0.0)
            for m in ("where2comm", "no_collab")
        ]
        share = bootstrap(
            groups, lambda m: gain_share(m[0] - m[1], 0.0, m[2] - m[3]), rng, resampling
        )
        out.append(
            [
                f"Where2comm at Δ = {longest:g} ms keeps ≥ 80 % of its Δ = 0 gain over "
                "no_collab (trained without latency)",
                decide(share, "greater", TARGET_LATENCY_SHARE),
                f"{share.estimate:.2f}",
                f"[{share.low:.2f}, {share.high:.2f}]",
            ]
        )
    return out


def report(args, scorer: Scorer, moved, targets, timings) -> str:
    lines = [
        "# Larger swarms and latency, with the paper benchmark's checkpoints",
        "",
        f"Command: `python -m benchmarks.collab_axes --bench {args.bench} --out {args.out} "
        f"--results {args.results} --size {args.size} --sizes {' '.join(map(str, args.sizes))} "
        f"--latencies {' '.join(f'{d:g}' for d in args.latencies)} --flights {args.flights} "
        f"--samples {args.samples}`",
        "",
        "Every model was trained on 5-UAV swarms (the paper benchmark). AP in %, 95 % bootstrap "
        "intervals over frames; honest log2 bytes and edges per sample.",
        "",
    ]
    if args.sizes:
        lines += ["## Swarm size", "", swarm_table(scorer.scored, args.sizes)]
    if args.latencies:
        lines += ["## Latency", "", latency_table(scorer.scored, moved)]
    return "\n".join([*lines, *targets_and_timings(targets, timings)])


def targets_and_timings(targets: list[list[str]], timings: dict[str, float]) -> list[str]:
    """The lines of a report's last two sections: the decided targets and the timings."""
    header = ["target", "decision", "estimate", "95 % CI"]
    return [
        "## Targets",
        "",
        markdown_table(header, ["---", "---", "---:", "---"], targets),
        "## Timings (s)",
        "",
        timings_table(timings),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bench", type=Path, required=True, help="the paper benchmark's OUT")
    parser.add_argument("--out", type=Path, required=True, help="where the test data goes")
    parser.add_argument("--results", type=Path, required=True)
    parser.add_argument("--size", choices=sorted(PLANS), default="full", help="the benchmark's")
    parser.add_argument(
        "--sizes", type=int, nargs="*", default=[3, 5, 10], help="none: no swarm axis"
    )
    parser.add_argument(
        "--latencies",
        type=float,
        nargs="*",
        default=[0.0, 100.0, 200.0, 400.0],
        help="none: no latency axis",
    )
    parser.add_argument("--workers", type=int, default=2, help="generation processes")
    parser.add_argument("--min-pixels", type=int, default=5)
    parser.add_argument("--test-seed", type=int, default=2000, help="the paper benchmark's")
    parser.add_argument("--resamples", type=int, default=1000)
    parser.add_argument(
        "--flights", type=int, default=1, help="discipline flights per town × altitude"
    )
    parser.add_argument("--samples", type=int, default=1, help="samples per swarm-axis flight")
    parser.add_argument(
        "--data-only", action="store_true", help="generate the test flights and stop"
    )
    args = parser.parse_args(argv)
    args.timings = {}
    if args.data_only:
        for n in args.sizes:
            swarm_data(args, n)
        if args.latencies:
            latency_data(args)
        return 0
    missing = [r for r in RUNS.values() if not (args.bench / r).is_dir()]
    if missing:
        print(f"error: --bench {args.bench} has no {', '.join(missing)}", file=sys.stderr)
        return 2
    args.results.mkdir(parents=True, exist_ok=True)
    write_env(args.results)
    models = load_models(args.bench)
    scorer = Scorer(args.resamples)
    swarm_axis(args, models, scorer)
    moved = {}
    if args.latencies:
        samples = latency_axis(args, models, scorer)
        moved = displacements(args.out / "data-latency", samples, args.latencies)
    timings = args.timings
    rng = np.random.default_rng(2022)
    targets = decided_targets(
        scorer.scored, args.sizes, args.latencies, rng, Resampling(resamples=args.resamples)
    )
    write_results([s.row for s in scorer.scored], args.results, plots=False)
    latency_rows = [s.row for s in scorer.scored if s.row.test_set == "latency"]
    if latency_rows:
        plots.latency(latency_rows, args.results / plots.LATENCY_PLOT)
    io.write_json(args.results / "axes.json", {"displacement": moved, "targets": targets})
    io.write_text(args.results / "timings.json", json.dumps(timings, indent=1) + "\n")
    text = report(args, scorer, moved, targets, timings)
    io.write_text(args.results / "axes.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
