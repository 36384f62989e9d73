"""How far the paper benchmark's single-agent backbone is from converged: its AP against steps.

    python -m benchmarks.backbone_curve --data bench_paper --out bench_curve \
        --results docs/results/backbone-curve --steps 200 800
    python -m benchmarks.backbone_curve --data bench_paper --out bench_cells \
        --results docs/results/backbone-cell-size --steps 800 3200 --set model.grid.m_per_cell=4

The committed paper run (``make bench-paper``) trains its backbone, ``no_collab`` end to end,
for ``Plan.backbone_steps`` steps on 72 training samples, under 3 epochs. This trains the same
configuration (``benchmarks.paper_benchmark.run_config``) once per step count, each run with its
own full warm-up and cosine schedule, on the benchmark's own data (a finished dataset under
``--data`` is used as it is, its code revision recorded; a missing one is generated), and scores
each on the held-out discipline flights as the benchmark does: BEV AP@0.3/0.5/0.7 with a
bootstrap interval over test frames, and the recall of the vehicles the ego's own cameras show.
``--set`` changes the configuration of every run (e.g. the BEV cell size, for a curve of AP
against training time at another resolution); the runs' folders and labels name it. A run
folder that holds a finished run is scored as it is (its ``train_s`` is then null).
Writes ``curve.json`` (one entry per step count: the seconds it trained, its final loss and its
result row), ``results.json``, ``timings.json`` and ``env.json`` into ``--results``; reruns skip
the finished trainings.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

from benchmarks import paper_benchmark as bench
from benchmarks.environment import write_env
from benchmarks.paper_scoring import Scorer, make_test_set
from coperception_uavs.core import io
from coperception_uavs.core.errors import ConfigError
from model.results.outputs import write_results
from model.scoring.infer import Setting


def final_loss(run_dir: Path) -> float:
    """The last logged loss of a run (``metrics.jsonl``)."""
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return float(json.loads(lines[-1])["loss"])


def _finished(run_dir: Path, steps: int) -> bool:
    """Whether ``run_dir``'s log reaches its last step (a finished run, trained earlier)."""
    lines = (run_dir / "metrics.jsonl").read_text().splitlines() if run_dir.is_dir() else []
    return bool(lines) and int(json.loads(lines[-1])["step"]) >= steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--data",
        type=Path,
        required=True,
        help="the paper benchmark's OUT: its data-* folders (generated where missing)",
    )
    parser.add_argument("--out", type=Path, required=True, help="folder of the runs (resumable)")
    parser.add_argument("--results", type=Path, default=None, help="result files (default OUT)")
    parser.add_argument(
        "--steps",
        type=int,
        nargs="+",
        default=[200, 800],
        help="backbone step counts, one run each",
    )
    parser.add_argument(
        "--size",
        choices=tuple(bench.PLANS),
        default="full",
        help="the benchmark plan whose data and backbone this follows",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override for every run (repeatable), e.g. model.grid.m_per_cell=4",
    )
    bench.add_data_arguments(parser)
    parser.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples")
    args = parser.parse_args(argv)
    if any(s < 1 for s in args.steps):
        parser.error("--steps: every count must be >= 1")
    if any("=" not in o for o in args.overrides):
        parser.error("--set: expected KEY=VALUE")
    try:  # a bad override fails here, before any data or training
        bench.run_config("no_collab", 1, max_rounds=1, extra=args.overrides)
    except ConfigError as err:
        parser.error(f"--set: {err}")
    results = args.results or args.out
    results.mkdir(parents=True, exist_ok=True)
    write_env(results)
    torch.set_num_threads(os.cpu_count() or 1)
    plan = bench.PLANS[args.size]

    timings: dict[str, float] = {}
    roots = {"train": args.data / "data-train", "discipline": args.data / "data-test-discipline"}
    seeds = {"train": args.train_seed, "discipline": args.test_seed}
    for split, root in roots.items():  # a finished dataset is used as it is, of any revision
        if not list(root.glob("*/scene.json")):
            config = bench.data_config(plan, split)
            timings[f"generate {split}"] = bench.generate(root, config, seeds[split], args.workers)
    data_revisions = {
        split: io.read_json(next(root.glob("*/generation.json")))["environment"]["code_revision"]
        for split, root in roots.items()
    }
    # the headline test set, scored with each backbone's encoder (no feature cache)
    test = make_test_set("discipline", roots["discipline"], None, args.min_pixels)
    scorer = Scorer(args.resamples)
    tag = "".join(f" {o.rpartition('.')[2]}" for o in args.overrides)  # " m_per_cell=4"
    curve = []
    for steps in args.steps:
        name = f"backbone {steps} steps{tag}"
        run_dir = args.out / f"run-backbone-{steps}{tag.replace(' ', '-')}"
        cfg = bench.run_config("no_collab", steps, max_rounds=1, extra=args.overrides)
        finished_before = (run_dir / "checkpoint.pt").is_file() and _finished(run_dir, steps)
        seconds: dict[str, float] = {}
        detector = bench.train_run(name, cfg, roots["train"], run_dir, seconds)
        t = time.perf_counter()
        label = f"{steps}steps{tag}"
        row = scorer.score(detector, cfg, test, Setting(1.0, 1), run=label, cached=False)
        if not finished_before:  # a finished run's time is its own run's, not this loading
            timings[f"train {name}"] = seconds[name]
        timings[f"score {name}"] = time.perf_counter() - t
        curve.append(
            {
                "steps": steps,
                "overrides": args.overrides,
                "train_s": None if finished_before else seconds[name],
                "final_loss": final_loss(run_dir),
                "row": row.to_dict(),
            }
        )
    write_results([s.row for s in scorer.scored], results, plots=False)
    io.write_json(
        results / "curve.json",
        {"plan": args.size, "data_code_revisions": data_revisions, "points": curve},
    )
    io.write_text(results / "timings.json", json.dumps(timings, indent=1) + "\n")
    for point, scored in zip(curve, scorer.scored, strict=True):
        row = scored.row
        trained = "trained earlier" if point["train_s"] is None else f"{point['train_s']:.0f} s"
        print(
            f"{point['steps']:>5} steps{tag} ({trained}, final loss "
            f"{point['final_loss']:.2f}): AP@0.5 {100 * row.ap50:.2f} "
            f"[{100 * row.extras['ap50_low']:.2f}, {100 * row.extras['ap50_high']:.2f}], "
            f"AP@0.3 {100 * row.ap30:.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
