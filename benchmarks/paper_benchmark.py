"""The paper's performance–bandwidth benchmark (Table 3, Fig. 5–6, Table 2) on generated data.

    make bench-paper                                              # the committed run
    python -m benchmarks.paper_benchmark --out bench_out [--size full|medium|quick]
    python -m benchmarks.paper_benchmark --out bench_out --report-only

1. Data as the paper's: training flights mostly in discipline formation (the paper: 94 % of its
   images), held-out test flights from another seed (unseen town layouts), discipline (the
   headline test set) and dynamic (reported separately); every town style, 40/60/80 m,
   rendered at 400×225, annotated to the model grid's reach.
2. A single-agent detector (``no_collab``) trains end to end: the backbone.
3. Its encoder is frozen and every sample's BEV features are cached
   (``model.runtime.data.CachedFeatures``, one cache for every method).
4. Every intermediate method starts from the whole backbone (``train.frozen_encoder``), its
   neighbour path initialised so that at step 0 it equals ``no_collab`` (the fair start), and
   trains the same number of steps on the cache at the same fine-tuning rate
   (``Plan.collab_lr``; ``Plan.collab_agents``: every agent of a sample, as scored):
   ``no_collab`` and Where2comm with every seed of the plan, When2com, V2VNet, DiscoNet,
   V2X-ViT (and the fusion ablation, where the plan has it) with the first.
   Late fusion exchanges the backbone's boxes; the ceiling, early fusion, starts from the
   backbone (``train.init_from``) and trains end to end.
5. Everything is scored on the test flights: BEV AP@0.3/0.5/0.7 with a bootstrap interval over
   test frames in every row, Where2comm over budgets (zero included: the control for the depth
   extra rounds add), rounds, the Gaussian filter and localisation noise; recall of the
   vehicles the ego's own cameras do not see; the paper's claims decided on paired intervals
   (:mod:`model.results.claims`).

Writes results.json, claims.json, table.md, report.md, timings.json, env.json and the plots into
``--results`` (default OUT; the data and the runs stay in OUT); reruns skip finished data and
trainings (``--report-only`` rewrites report.md and the plots from the files).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from benchmarks.environment import write_env
from benchmarks.paper_scoring import CPU, Scorer, TestSet, make_test_set
from coperception_uavs.core import config as gen_config
from coperception_uavs.core import io
from devkit.torch_dataset import CollabDetectionDataset
from generator.run import pipeline
from model.config import GridConfig, resolve_run_config
from model.methods import registry as registry
from model.methods.registry import build_detector
from model.results import claims, evidence, plots
from model.results.claims import FULL_MAP
from model.results.outputs import write_results
from model.results.report import report
from model.results.rows import HEADLINE_TEST_SET, read_results
from model.runtime.data import CachedFeatures, dataset_config
from model.scoring import evaluation
from model.scoring.infer import Setting
from model.training import train

log = logging.getLogger("paper_benchmark")

#: Fusion ablation (paper Table 2): (variant, use_mha, use_spe, use_scm).
ABLATION = (
    ("none", False, False, False),
    ("+MHA", True, False, False),
    ("+SPE", True, True, False),
    ("+SCM", True, True, True),
)
#: The test sets: the headline one (discipline flights, as the paper's set mostly is) and
#: the dynamic flights, reported separately.
TEST_SETS = (HEADLINE_TEST_SET, "dynamic")


@dataclass(frozen=True)
class Plan:
    """Sizes of one benchmark run."""

    train_flights_per_cell: tuple[int, int]  # (discipline, dynamic) per town × altitude
    train_samples: int
    test_flights_per_cell: tuple[int, int]  # (discipline, dynamic)
    test_samples: int
    backbone_steps: int
    collab_steps: int
    ceiling_steps: int
    seeds: tuple[int, ...]
    budgets: tuple[float, ...]
    rounds: tuple[int, ...]
    loc_noise: tuple[float, ...]
    resamples: int
    collab_agents: int = 0  # agents per training sample after the backbone (0: every agent)
    #: every run after the backbone fine-tunes it: a quarter of the backbone's peak rate, a short
    #: warm-up (at the backbone's 2e-3 the carried head's loss rose from 5 to 14 and its AP fell)
    collab_lr: float = 5e-4
    collab_warmup: int = 10
    #: the share of the collaboration's training samples with one agent blind (``train.
    #: blind_ego_share``) for every method that sends features: that agent's boxes can come
    #: only through its neighbours' messages, so the neighbour path gets the gradient that the
    #: fair start scales down
    collab_blind_share: float = 0.25
    #: the budgets (besides 0) scored at more than one round: the ones the rounds claims compare
    multi_round_budgets: tuple[float, ...] = (0.01, 1.0)
    smoothing_off: bool = False  # also score Where2comm with the Gaussian filter off
    ablation: bool = False  # the fusion ablation (Table 2)
    altitudes: tuple[float, ...] = (40.0, 60.0, 80.0)


#: Sized for about two hours on 2 idle cores (the measured time, 2 h 25 min at 91fd19a, is in
#: docs/benchmark.md, "The run");
#: the backbone's 800 steps from its learning curve (docs/results/backbone-curve/).
FULL = Plan(
    (2, 0), 4, (2, 1), 2, 800, 100, 100, (0, 1), (0.001, 0.01, 0.1, 1.0), (1, 2), (0.0, 0.4), 1000
)
MEDIUM = Plan(
    (1, 0),
    4,
    (1, 1),
    2,
    150,
    40,
    20,
    (0, 1),
    (0.01, 1.0),
    (1, 2),
    (0.0, 0.4),
    300,
    altitudes=(40.0, 80.0),
)
QUICK = Plan(
    (1, 0), 2, (1, 1), 1, 10, 6, 4, (0, 1), (0.01, 1.0), (1, 2), (0.0,), 100, altitudes=(40.0,)
)
PLANS = {"full": FULL, "medium": MEDIUM, "quick": QUICK}


# --------------------------------------------------------------------------- data
def annotation_reach_m(grid: GridConfig) -> float:
    """Metres from a UAV to its grid's farthest corner, rounded up to 10 m: how far the data
    must be annotated for the grid to see every vehicle it holds."""
    width = grid.width_m or grid.range_m
    return 10.0 * math.ceil(math.hypot(grid.range_m, width) / 2 / 10.0)


def data_config(plan: Plan, split: str, extra: Sequence[str] = ()) -> gen_config.GenerationConfig:
    """``split``: "train", or one of :data:`TEST_SETS` (their own held-out seed); ``extra``:
    further ``--set`` overrides (another swarm size, sweeps)."""
    if split == "train":
        discipline, dynamic = plan.train_flights_per_cell
        samples, fractions = plan.train_samples, (1.0, 0.0, 0.0)
    else:
        per_set = dict(zip(TEST_SETS, plan.test_flights_per_cell, strict=True))
        discipline, dynamic = (
            (per_set["discipline"], 0) if split == "discipline" else (0, per_set["dynamic"])
        )
        samples, fractions = plan.test_samples, (0.0, 0.0, 1.0)
    return gen_config.resolve(
        "small",
        overrides=[
            f"dataset.version=v1.0-{split}",
            f"dataset.altitudes_m={list(plan.altitudes)}",
            f"dataset.discipline_per_cell={discipline}",
            f"dataset.dynamic_per_cell={dynamic}",
            f"dataset.samples_per_flight={samples}",
            "dataset.sample_interval_s=3.0",
            f"dataset.split_fractions={list(fractions)}",
            f"annotation.range_m={annotation_reach_m(GridConfig())}",
            "rig.width=400",
            "rig.height=225",
            *extra,
        ],
    )


def generate(root: Path, cfg: gen_config.GenerationConfig, seed: int, workers: int) -> float:
    start = time.perf_counter()
    print(pipeline.generate(cfg, seed=seed, out=root, workers=workers, resume=True), flush=True)
    return time.perf_counter() - start


# --------------------------------------------------------------------------- models
def run_config(
    method: str,
    steps: int,
    *,
    seed: int = 0,
    max_rounds: int = 3,
    agents: int = 0,
    backbone: Path | None = None,
    init: Path | None = None,
    teacher: Path | None = None,
    plan: Plan | None = None,
    extra: Sequence[str] = (),
    **fusion: bool,
):
    """A run of the benchmark; ``plan``: a run after the backbone, at the plan's fine-tuning
    rate and warm-up (and its blind-ego share where the method sends features); ``teacher``:
    an early-fusion run to distil from (the encoder then runs on the images: the teacher
    reads them, so no cache); ``extra``: further ``--set`` overrides, applied last."""
    sets = [
        f"model.method={method}",
        f"train.steps={steps}",
        f"train.max_rounds={max_rounds}",
        f"train.seed={seed}",
        f"train.max_agents={agents}",
        "train.checkpoint_every=100",
        "train.log_every=10",
    ]
    if plan is not None:
        sets += [f"train.lr={plan.collab_lr}", f"train.warmup_steps={plan.collab_warmup}"]
        if registry.method(method).fuses == "features":
            sets += [f"train.blind_ego_share={plan.collab_blind_share}"]
    if backbone is not None:  # the collaboration trains on the backbone's cached features
        sets += [f"train.frozen_encoder={backbone}"]
        sets += [f"train.distill_from={teacher}"] if teacher else ["train.cache_features=true"]
    if init is not None:  # starts from the backbone's weights, trains end to end
        sets += [f"train.init_from={init}"]
    sets += [f"model.fusion.{k}={str(v).lower()}" for k, v in fusion.items()]
    return resolve_run_config(overrides=[*sets, *extra])


def _progress(name: str, every: int):
    last = {"t": time.perf_counter()}

    def report(r: train.StepReport) -> None:
        if r.loss is not None and (r.step % every == 0 or r.step == r.total_steps):
            now = time.perf_counter()
            print(
                f"  {name} step {r.step}/{r.total_steps} loss {r.loss:.3f} "
                f"({now - last['t']:.0f} s)",
                flush=True,
            )
            last["t"] = now

    return report


def train_run(
    name: str,
    cfg,
    root: Path,
    out: Path,
    seconds: dict[str, float],
    source: CachedFeatures | None = None,
):
    """``cfg``'s method trained (resumably) into ``out``; its detector in eval mode."""
    start = time.perf_counter()
    summary = train.train(
        root,
        out,
        cfg,
        device="cpu",
        resume=out.is_dir(),
        features=source,
        on_step=_progress(name, 25),
    )
    seconds[name] = time.perf_counter() - start
    return summary.detector.eval()


# --------------------------------------------------------------------------- scoring
def sweep(scorer: Scorer, detector, cfg, test: TestSet, plan: Plan, run: str) -> None:
    """Every setting the library's evaluator sweeps for this method, more than one round
    only at zero budget and the plan's ``multi_round_budgets``."""
    grid = evaluation.Sweep(plan.budgets, plan.rounds, plan.loc_noise, plan.smoothing_off)
    spec = registry.method(cfg.model.method)
    for setting in evaluation.settings(spec, grid, cfg.model.comm):
        if (
            not spec.budgeted
            or setting.rounds == 1
            or setting.budget == 0.0
            or (setting.budget in plan.multi_round_budgets)
        ):
            scorer.score(detector, cfg, test, setting, run=run)


# --------------------------------------------------------------------------- stages
def stage_data(out: Path, plan: Plan, args, timings: dict[str, float]) -> dict[str, Path]:
    roots = {"train": out / "data-train", **{s: out / f"data-test-{s}" for s in TEST_SETS}}
    seeds = {"train": args.train_seed, "discipline": args.test_seed, "dynamic": args.test_seed + 1}
    for split, root in roots.items():
        timings[f"generate {split}"] = generate(
            root, data_config(plan, split), seeds[split], args.workers
        )
    return roots


def stage_methods(
    roots,
    backbone,
    out: Path,
    plan: Plan,
    scorer: Scorer,
    tests,
    seconds: dict[str, float],
    source: CachedFeatures,
) -> None:
    """Train every method from the backbone and score it ([4/5] and [5/5])."""
    backbone_dir = out / "run-backbone"
    headline, dynamic = tests
    first = plan.seeds[0]
    late_cfg = run_config("late_fusion", plan.collab_steps)
    late = build_detector(late_cfg.model).eval()
    late.load_state_dict(backbone.state_dict(), strict=False)
    for test in tests:  # late fusion: the backbone's boxes, exchanged
        sweep(scorer, late, late_cfg, test, plan, run="seed0")
    # and with every ego blind: what its neighbours' boxes alone find
    scorer.score(late, late_cfg, headline, Setting(1.0, 1, blind_ego=True), run="seed0")
    # the ceiling first: DiscoNet distils from it, as its paper does
    cfg = run_config(
        "early_fusion",
        plan.ceiling_steps,
        max_rounds=1,
        agents=plan.collab_agents,
        init=backbone_dir,
        plan=plan,
    )
    ceiling_dir = out / "run-early_fusion"
    ceiling = train_run("early_fusion", cfg, roots["train"], ceiling_dir, seconds)
    for test in tests:
        scorer.score(ceiling, cfg, test, Setting(1.0, 1), run="seed0", cached=False)
    trained = {}
    for name in ("no_collab", "where2comm", *FULL_MAP):
        for seed in plan.seeds if name in ("no_collab", "where2comm") else (first,):
            cfg = run_config(
                name,
                plan.collab_steps,
                seed=seed,
                agents=plan.collab_agents,
                backbone=backbone_dir,
                teacher=ceiling_dir if name == "disconet" else None,
                plan=plan,
            )
            label = f"{name} seed {seed}"
            detector = train_run(
                label,
                cfg,
                roots["train"],
                out / f"run-{name}-s{seed}",
                seconds,
                None if cfg.train.distill_from else source,
            )
            trained[(name, seed)] = (detector, cfg)
            sweep(scorer, detector, cfg, headline, plan, run=f"seed{seed}")
            full_map = Setting(1.0, 1, cfg.model.comm.smoothing)
            if seed == first:  # every ego blind: what its neighbours' messages alone find
                scorer.score(
                    detector, cfg, headline, replace(full_map, blind_ego=True), run="seed0"
                )
            if name in ("no_collab", "where2comm"):
                scorer.score(detector, cfg, dynamic, full_map, run=f"seed{seed}")
    if not plan.ablation:
        return
    for label, mha, spe, scm in ABLATION:
        cfg = run_config(
            "where2comm",
            plan.collab_steps,
            seed=first,
            agents=plan.collab_agents,
            backbone=backbone_dir,
            plan=plan,
            use_mha=mha,
            use_spe=spe,
            use_scm=scm,
        )
        if all((mha, spe, scm)):  # the full fusion is the Where2comm run itself
            detector = trained[("where2comm", first)][0]
        else:
            run_dir = out / f"run-w2c-{label.strip('+')}"
            detector = train_run(f"w2c {label}", cfg, roots["train"], run_dir, seconds, source)
        setting = Setting(1.0, 1, cfg.model.comm.smoothing)
        scorer.score(detector, cfg, headline, setting, run=f"seed{first}", variant=label)


def run(args, plan: Plan) -> None:
    out, results = args.out, args.results
    out.mkdir(parents=True, exist_ok=True)
    results.mkdir(parents=True, exist_ok=True)
    write_env(results)  # the commit and the machine the run starts on
    timings: dict[str, float] = {}
    start = time.perf_counter()

    print("[1/5] data", flush=True)
    roots = stage_data(out, plan, args, timings)

    print("[2/5] single-agent backbone, end to end", flush=True)
    seconds: dict[str, float] = {}
    cfg = run_config("no_collab", plan.backbone_steps, max_rounds=1)
    backbone = train_run("backbone", cfg, roots["train"], out / "run-backbone", seconds)
    timings["train backbone"] = seconds.pop("backbone")

    print("[3/5] cache features", flush=True)
    t = time.perf_counter()
    source = CachedFeatures()
    data_cfg = dataset_config(run_config("no_collab", plan.collab_steps))
    for split, root in roots.items():
        dataset = CollabDetectionDataset(root, "train" if split == "train" else "test", data_cfg)
        source.dataset(dataset, backbone, CPU)
    tests = tuple(make_test_set(s, roots[s], source, args.min_pixels, seen=True) for s in TEST_SETS)
    timings["cache features"] = time.perf_counter() - t

    print("[4/5] train every method from the backbone, [5/5] score", flush=True)
    scorer = Scorer(plan.resamples)
    t = time.perf_counter()
    stage_methods(roots, backbone, out, plan, scorer, tests, seconds, source)
    train_total = sum(seconds.values())
    timings.update({f"train {k}": v for k, v in seconds.items()})
    timings["score (inference and intervals)"] = time.perf_counter() - t - train_total

    t = time.perf_counter()
    decided = claims.claims(scorer.scored, np.random.default_rng(2022), scorer.resampling)
    timings["claims (paired intervals)"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - start

    write_results([s.row for s in scorer.scored], results, plots=False)
    evidence.write_claims(decided, results)
    io.write_text(results / "timings.json", json.dumps(timings, indent=1) + "\n")
    write_report(results, plan, args)


def write_report(out: Path, plan: Plan, args) -> None:
    """``out``/report.md and the plots, from results.json, claims.json and timings.json."""
    rows = read_results(out / "results.json")
    decided = evidence.read_claims(out / evidence.CLAIMS)
    timings = json.loads((out / "timings.json").read_text())
    plots.write_plots(rows, out)
    command = f"python -m benchmarks.paper_benchmark --out {args.out} --size {args.size}"
    if args.results != args.out:
        command += f" --results {args.results}"
    text = report(rows, decided, timings, plan, command)
    io.write_text(out / "report.md", text)
    print(text)


def add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that fix the benchmark's data and what counts as a camera seeing a vehicle
    (shared with ``benchmarks.backbone_curve``, which follows the same data)."""
    parser.add_argument("--workers", type=int, default=2, help="generation processes")
    parser.add_argument(
        "--min-pixels",
        type=int,
        default=5,
        help="pixels (at 400×225) for a camera to count as seeing a vehicle",
    )
    parser.add_argument("--train-seed", type=int, default=1000)
    parser.add_argument("--test-seed", type=int, default=2000)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder (resumable)")
    parser.add_argument(
        "--results", type=Path, default=None, help="where the result files go (default: OUT)"
    )
    parser.add_argument(
        "--size",
        choices=tuple(PLANS),
        default="full",
        help="full (the committed run), medium or quick (every step, small)",
    )
    add_data_arguments(parser)
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite report.md and the plots from OUT's files",
    )
    args = parser.parse_args(argv)
    args.results = args.results or args.out
    torch.set_num_threads(os.cpu_count() or 1)
    plan = PLANS[args.size]
    if args.report_only:
        write_report(args.results, plan, args)
    else:
        run(args, plan)
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    sys.exit(main())
