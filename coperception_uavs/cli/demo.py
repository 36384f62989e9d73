"""``cpuav demo``: the tiny end-to-end run that ``make demo`` makes, explaining each stage."""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING

from coperception_uavs.cli.args import StepBar, non_negative_int, positive_int, progress_bar
from coperception_uavs.cli.model_commands import evaluate
from coperception_uavs.cli.outputs import check_output_folder

if TYPE_CHECKING:
    from model.results.rows import ResultRow

#: The val sweep of the demo: enough rows for the trade-off plot, few enough to stay quick.
DEMO_BUDGETS, DEMO_ROUNDS, DEMO_NOISE = (0.01, 1.0), (1, 2), (0.0, 0.4)
#: Training steps of the demo (``--steps``); the learning-rate warm-up takes the first tenth.
DEMO_STEPS = 60
#: How the demo trains, beside the default config: one round on 3 of the 5 UAVs per step, about
#: a third of a default step's cost (the 2–3-round steps and the 5-agent fusion are most of it).
#: Evaluation still fuses every UAV, over the rounds of the sweep.
DEMO_TRAINING = ("train.max_rounds=1", "train.max_agents=3")
#: The training split's AP@0.5 must exceed val's by this much to count as visible learning.
LEARNING_MARGIN = 0.1


def _size(path: Path) -> str:
    """``"12.3 MB in 456 files"`` of a folder (or one file)."""
    files = [p for p in path.rglob("*") if p.is_file()] if path.is_dir() else [path]
    return f"{sum(p.stat().st_size for p in files) / 1e6:.1f} MB in {len(files)} files"


class _Stages:
    """Numbered stage headings with the time since the demo started."""

    def __init__(self, total: int):
        self.total, self.done, self.start = total, 0, time.monotonic()

    def __call__(self, title: str) -> None:
        self.done += 1
        elapsed = time.monotonic() - self.start
        print(f"\n== {self.done}/{self.total} {title} (at {elapsed:.0f} s) ==")

    def finish(self) -> None:
        print(f"\ndemo finished in {time.monotonic() - self.start:.0f} s")


def cmd_demo(args: argparse.Namespace) -> int:
    check_output_folder(args.out)
    from coperception_uavs.core import config
    from devkit import stats, validate, visualize
    from generator.run import pipeline

    out = Path(args.out)
    dataroot = out / "dataset"
    stage = _Stages(7)
    cfg = config.resolve("tiny")
    stale = pipeline.identity_differences(dataroot, cfg, args.seed)
    if stale:  # the demo's own folders, made by another version of the code: start again
        print(f"{out}: made by another run ({stale[0]}); regenerating")
        for folder in (dataroot, out / "run-where2comm", out / "eval", out / "eval-train"):
            shutil.rmtree(folder, ignore_errors=True)
    stage("generate the tiny dataset")
    with progress_bar("generate", "img", smoothing=0.05) as on_progress:
        summary = pipeline.generate(
            cfg,
            seed=args.seed,
            out=dataroot,
            workers=args.workers,
            resume=True,
            on_progress=on_progress,
        )
    print(summary)
    print(
        f"-> {dataroot} ({_size(dataroot)}): nuScenes tables and our extension tables under "
        "v1.0-tiny/, camera JPEGs with semantic, instance and depth PNG sidecars under samples/, "
        "per-UAV BEV maps under bev/, town maps under maps/ (docs/dataset_format.md)"
    )
    stage("validate")
    report = validate.validate(dataroot)
    print(report.format())
    print(
        "-> OK: the official nuscenes-devkit loads the tables and every picture, token chain, "
        "pose and box passed the checks"
    )
    if not report.ok:
        return 1
    stage("render a flight")
    scene = visualize.first_scene(dataroot)
    paths = visualize.render_scene(dataroot, scene, out / "render")
    print(
        f"-> {out / 'render'} ({_size(out / 'render')}): {scene}'s {len(paths)} figures, the "
        "25 views with their boxes and the BEV panel per sample, the trajectories, a video"
    )
    stage("statistics")
    print(stats.format_table(stats.compute(dataroot)))
    print(
        "-> collaboration potential: the share of vehicles in a UAV's square that only its "
        "neighbours' cameras see, i.e. what collaboration can add"
    )
    return _demo_model(dataroot, out, args.steps, stage)


def _demo_model(dataroot: Path, out: Path, steps: int, stage: _Stages) -> int:
    """The model half of the demo: a short Where2comm run, its evaluation on val, and on the
    training samples, where a few steps already show learning."""
    from model.config import resolve_run_config
    from model.scoring import evaluation
    from model.training import train

    run_dir = out / "run-where2comm"
    stage(f"train Where2comm for {steps} steps (1 round, 3 UAVs per sample)")
    cfg = resolve_run_config(overrides=training_overrides(steps))
    with StepBar("train where2comm") as bar:
        summary = train.train(
            dataroot, run_dir, cfg, device="cpu", resume=run_dir.is_dir(), on_step=bar.update
        )
    print(summary)
    print(
        f"-> {run_dir} ({_size(run_dir)}): the checkpoint, metrics.jsonl (loss per step) and "
        "the loss plot; a falling loss is the first sign of learning"
    )
    stage("evaluate on the val split")
    sweep = evaluation.Sweep(
        budgets=DEMO_BUDGETS, rounds=DEMO_ROUNDS, loc_noise=DEMO_NOISE, smoothing_off=False
    )
    val = evaluate([run_dir], dataroot, out / "eval", "val", sweep, "cpu", None)
    stage("evaluate on the training split")
    full = evaluation.Sweep(budgets=(1.0,), rounds=(1,), loc_noise=(0.0,), smoothing_off=False)
    with progress_bar("evaluate train", "frame", leave=False) as on_progress:
        rows = evaluation.evaluate_checkpoints(
            [run_dir],
            dataroot,
            out / "eval-train",
            split="train",
            sweep=full,
            device="cpu",
            on_progress=on_progress,
        )
    _explain_ap(full_budget_row(val), rows[0], steps)
    stage.finish()
    return 0


def training_overrides(steps: int) -> list[str]:
    """The run-config overrides of the demo's training run of ``steps`` steps."""
    return [
        f"train.steps={steps}",
        f"train.checkpoint_every={steps}",
        f"train.warmup_steps={max(1, steps // 10)}",
        *DEMO_TRAINING,
    ]


def full_budget_row(rows: list[ResultRow]) -> ResultRow:
    """The row of the default setting (full budget, 1 round, no noise)."""
    return next(r for r in rows if r.budget == 1.0 and r.rounds == 1 and r.loc_noise_m == 0.0)


def _explain_ap(val: ResultRow, train_row: ResultRow, steps: int) -> None:
    learned = train_row.ap50 > val.ap50 + LEARNING_MARGIN
    verdict = (
        "the AP on the training samples, far above it, shows that the model learns"
        if learned
        else "the AP on the training samples is not clearly above it either: too few steps to "
        f"show learning (try --steps {2 * steps})"
    )
    print(
        f"\nBEV AP in % at full budget, 1 round: val AP@0.5 {100 * val.ap50:.1f}, "
        f"AP@0.3 {100 * val.ap30:.1f}; the training samples AP@0.5 "
        f"{100 * train_row.ap50:.1f}, AP@0.3 {100 * train_row.ap30:.1f}\n"
        f"-> {steps} steps on the tiny preset's 4 training samples are a smoke test: an AP near "
        f"zero on val is expected (4 samples teach nothing general); {verdict}. Results worth "
        "comparing with the paper come from `make bench-paper` (docs/benchmark.md)."
    )


def add_demo(sub) -> None:
    p = sub.add_parser(
        "demo", help="tiny end-to-end: generate, validate, render, stats, train, evaluate"
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="folder for everything")
    p.add_argument("--seed", type=non_negative_int, default=0, help="generation seed")
    p.add_argument("--workers", type=positive_int, default=2, help="generation processes")
    p.add_argument(
        "--steps",
        type=positive_int,
        default=DEMO_STEPS,
        help=f"Where2comm training steps (default {DEMO_STEPS})",
    )
    p.set_defaults(func=cmd_demo)
