"""``cpuav demo``: the tiny end-to-end run that ``make demo`` makes."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from coperception_uavs.cli.args import StepBar, non_negative_int, positive_int, progress_bar
from coperception_uavs.cli.model_commands import evaluate


def cmd_demo(args: argparse.Namespace) -> int:
    from coperception_uavs import config
    from devkit import stats, validate, visualize
    from generator.run import pipeline

    out = Path(args.out)
    dataroot = out / "dataset"
    cfg = config.resolve("tiny")
    stale = pipeline.identity_differences(dataroot, cfg, args.seed)
    if stale:  # the demo's own folders, made by another version of the code: start again
        print(f"{out}: made by another run ({stale[0]}); regenerating")
        for folder in (dataroot, out / "run-where2comm", out / "eval"):
            shutil.rmtree(folder, ignore_errors=True)
    with progress_bar("generate", "img", smoothing=0.05) as on_progress:
        summary = pipeline.generate(
            cfg, seed=args.seed, out=dataroot, workers=args.workers, resume=True,
            on_progress=on_progress,
        )  # fmt: skip
    print(summary)
    report = validate.validate(dataroot)
    print(report.format())
    if not report.ok:
        return 1
    scene = visualize.first_scene(dataroot)
    paths = visualize.render_scene(dataroot, scene, out / "render")
    print(f"rendered {scene}: {len(paths)} files under {out / 'render'}")
    print(stats.format_table(stats.compute(dataroot)))
    return _demo_model(dataroot, out, args.steps)


def _demo_model(dataroot: Path, out: Path, steps: int) -> int:
    """The model half of the demo: a short Where2comm run, then its evaluation on val."""
    from model import evaluation, train
    from model.config import resolve_run_config

    run_dir = out / "run-where2comm"
    cfg = resolve_run_config(overrides=[f"train.steps={steps}", "train.checkpoint_every=20"])
    with StepBar("train where2comm") as bar:
        summary = train.train(
            dataroot, run_dir, cfg, device="cpu", resume=run_dir.is_dir(), on_step=bar.update
        )
    print(summary)
    sweep = evaluation.Sweep(budgets=(0.01, 0.1, 1.0), rounds=(1, 2), loc_noise=(0.0, 0.4))
    evaluate([run_dir], dataroot, out / "eval", "val", sweep, "cpu", None)
    return 0


def add_demo(sub) -> None:
    p = sub.add_parser(
        "demo", help="tiny end-to-end: generate, validate, render, stats, train, evaluate"
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="folder for everything")
    p.add_argument("--seed", type=non_negative_int, default=0, help="generation seed")
    p.add_argument("--workers", type=positive_int, default=2, help="generation processes")
    p.add_argument("--steps", type=positive_int, default=40, help="Where2comm training steps")
    p.set_defaults(func=cmd_demo)
