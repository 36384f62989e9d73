"""The model subcommands: train, evaluate, explain, methods."""

from __future__ import annotations

import argparse
import contextlib
import os
from pathlib import Path

from coperception_uavs.cli.args import (
    StepBar,
    add_version_arg,
    non_negative_int,
    number_list,
    positive_int,
    progress_bar,
    unit_float,
)
from coperception_uavs.cli.dataset_commands import add_layout_arg
from coperception_uavs.cli.outputs import check_output_folder
from coperception_uavs.cli.samples import SAMPLE_FORMS, sample_token
from coperception_uavs.core.errors import UserError


def _is_first_rank() -> bool:
    """True except on the other processes of a torchrun (which print nothing)."""
    return int(os.environ.get("RANK", "0")) == 0


def dataset_layout(data: Path, version: str | None, layout: str | None) -> str:
    """``--layout`` checked, or the layout detected in ``data``; printed in one line."""
    from devkit import layouts

    name, named = layouts.of_dataset(data, version, layout)
    if _is_first_rank():
        print(f"dataset {data}: layout {name} ({'named' if named else 'detected'})")
    return name


def cmd_train(args: argparse.Namespace) -> int:
    from devkit import layouts

    if args.layout:  # a wrong name stops before anything is written (or torch is imported)
        layouts.check_layout(args.layout)
    from model.methods.registry import method
    from model.training import train
    from model.training.run_dir import removed_unless_checkpointed

    cfg = train_config(args)  # the config and the run directory are checked before the data
    method(cfg.model.method)
    run_dir = contextlib.nullcontext()  # under torchrun, rank 0 owns the run directory
    if _is_first_rank():
        check_output_folder(args.out)
        run_dir = removed_unless_checkpointed(Path(args.out), args.resume)
    with run_dir, StepBar("train") as bar:
        summary = train.train(
            args.data,
            args.out,
            cfg,
            device=args.device,
            version=args.version,
            layout=dataset_layout(args.data, args.version, args.layout),
            resume=args.resume,
            tensorboard=args.tensorboard,
            on_step=bar.update,
        )
    if _is_first_rank():  # under torchrun, one summary
        print(summary)
    return 0


def add_train(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train a collaborative detector (Where2comm or a baseline); under "
        "torchrun -m coperception_uavs train, on several processes",
    )
    p.add_argument("--data", type=Path, required=True, help="DATAROOT to train on")
    p.add_argument("--out", type=Path, required=True, help="RUNDIR to write (or resume)")
    add_version_arg(p)
    add_layout_arg(p)
    p.add_argument(
        "--method",
        default=None,
        help="where2comm (default), no_collab, or a baseline: `cpuav methods` lists them",
    )
    p.add_argument("--config", type=Path, default=None, help="YAML with model/train sections")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config value, e.g. train.max_rounds=2 (the rounds training draws "
        "from; evaluation sweeps its own, cpuav evaluate --rounds) or "
        "model.comm.selection=threshold (repeatable)",
    )
    p.add_argument("--steps", type=positive_int, default=None, help="total steps of the run")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.add_argument(
        "--workers",
        type=non_negative_int,
        default=None,
        help="DataLoader worker processes (train.workers)",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--frozen-encoder",
        type=Path,
        default=None,
        metavar="RUNDIR|FILE",
        help="start from this checkpoint's encoder and head and keep the encoder fixed "
        "(train.frozen_encoder)",
    )
    p.add_argument(
        "--cache-features",
        action="store_true",
        default=None,
        help="with --frozen-encoder: compute its features once per sample, not at every step "
        "(train.cache_features; the same losses, much faster on a CPU)",
    )
    p.add_argument(
        "--tensorboard",
        action="store_true",
        help="mirror metrics.jsonl to RUNDIR/tensorboard (needs tensorboard)",
    )
    p.set_defaults(func=cmd_train)


def train_config(args: argparse.Namespace):
    """The run config of ``cpuav train``: flags, then ``--config``, then ``--set``; a resumed
    run without them is the run's own config.json with the new step total and workers."""
    from coperception_uavs.core.io import read_json
    from model.config import resolve_run_config

    base: dict = {} if args.method is None else {"model": {"method": args.method}}
    frozen = None if args.frozen_encoder is None else str(args.frozen_encoder)
    flags = {
        "steps": args.steps,
        "workers": args.workers,
        "frozen_encoder": frozen,
        "cache_features": args.cache_features,
    }
    base["train"] = {k: v for k, v in flags.items() if v is not None}
    saved = Path(args.out) / "config.json"
    as_it_was = args.config is None and not args.overrides and args.method is None
    if args.resume and as_it_was and saved.exists():
        data = read_json(saved)
        data["train"].update(base["train"])
        return resolve_run_config(None, (), data)
    return resolve_run_config(args.config, args.overrides, base)


def evaluate(checkpoints, data, out, split, sweep, device, version, layout=None) -> list:
    """Evaluate ``checkpoints`` over ``sweep`` with a progress bar (frames: each sample at each
    setting, with a total and an ETA); print the summary table and where the files went."""
    from model.scoring import evaluation

    with progress_bar("evaluate", "frame") as on_progress:
        rows = evaluation.evaluate_checkpoints(
            checkpoints,
            data,
            out,
            split=split,
            sweep=sweep,
            device=device,
            version=version,
            layout=layout,
            on_progress=on_progress,
        )
    print(evaluation.summary_table(rows))
    if sweep.latency_ms:
        from model.scoring.latency import latency_report

        print(latency_report(rows))
    plots = "tradeoff.png, multiround.png, locnoise.png"
    plots += ", latency.png" if sweep.latency_ms and max(sweep.latency_ms) > 0 else ""
    print(
        f"results: {Path(out) / 'results.json'} (table.md, {plots} beside it; "
        f"predictions under {Path(out) / 'predictions'})"
    )
    return rows


def _selection(args: argparse.Namespace) -> tuple[str | None, float | None]:
    """(--selection, --threshold): --threshold alone means threshold selection."""
    if args.threshold is not None and args.selection not in (None, "threshold"):
        raise UserError(f"--threshold applies to --selection threshold, not {args.selection}")
    if args.threshold is not None:
        return "threshold", args.threshold
    return args.selection, None


def cmd_evaluate(args: argparse.Namespace) -> int:
    check_output_folder(args.out)
    from model.scoring import evaluation
    from model.scoring.latency import check_latencies

    defaults = evaluation.Sweep()
    selection, threshold = _selection(args)
    layout = dataset_layout(args.data, args.version, args.layout)
    check_latencies(args.latency_ms or (), args.data, args.version, layout)
    sweep = evaluation.Sweep(
        budgets=args.budgets or defaults.budgets,
        rounds=args.rounds or defaults.rounds,
        loc_noise=args.loc_noise or defaults.loc_noise,
        smoothing_off=not args.no_smoothing_sweep,
        selection=selection,
        threshold=threshold,
        predictions=args.predictions,
        blind_ego=args.blind_ego,
        latency_ms=args.latency_ms or (),
    )
    evaluate(
        args.checkpoint, args.data, args.out, args.split, sweep, args.device, args.version, layout
    )
    return 0


def add_evaluate(sub) -> None:
    from model.config import DEFAULT_BUDGETS, PREDICTIONS, SELECTIONS

    p = sub.add_parser("evaluate", help="evaluate checkpoints over budgets, rounds and noise")
    p.add_argument("--data", type=Path, required=True, help="DATAROOT to evaluate on")
    p.add_argument(
        "--checkpoint",
        type=Path,
        nargs="+",
        required=True,
        metavar="RUNDIR|FILE",
        help="one or more checkpoints (a run directory means its latest)",
    )
    p.add_argument("--out", type=Path, required=True, help="EVALDIR for results and plots")
    p.add_argument("--split", default="val", help="dataset split (default val)")
    add_version_arg(p)
    add_layout_arg(p)
    budgets = ",".join(f"{b:g}" for b in DEFAULT_BUDGETS)
    p.add_argument(
        "--budgets",
        type=number_list(float, 0.0, 1.0),
        default=None,
        help="total budgets per message as fractions of the BEV cells, the one source "
        f"of an evaluation's budgets (training draws its own; default {budgets})",
    )
    p.add_argument(
        "--rounds",
        type=number_list(int, 1, 5),
        default=None,
        help="communication rounds to sweep, the one source of an evaluation's rounds "
        "(training draws 1..train.max_rounds; default 1,2,3)",
    )
    p.add_argument(
        "--loc-noise",
        type=number_list(float, 0.0),
        default=None,
        help="localisation-noise std in metres (default 0,0.2,0.4,0.6)",
    )
    p.add_argument(
        "--blind-ego",
        action="store_true",
        help="every setting with each ego's own cameras dropped (its features 0): what it "
        "detects came through its neighbours' messages; rows carry blind_ego",
    )
    p.add_argument(
        "--latency-ms",
        type=number_list(float, 0.0),
        default=None,
        metavar="MS",
        help="ages of the neighbours' messages to sweep, e.g. 0,100,200,400: each neighbour "
        "sends from its frame and pose MS ms before the ego's (needs sweeps or a sample "
        "interval that MS is a multiple of); rows carry latency_ms, latency.png plots them",
    )
    p.add_argument(
        "--no-smoothing-sweep",
        action="store_true",
        help="skip the rows with the Gaussian filter off",
    )
    p.add_argument(
        "--selection",
        choices=SELECTIONS,
        default=None,
        help="topk (the budget's best cells per message), threshold (cells scoring above "
        "--threshold, capped by the budget) or receiver_topk (the budget's cells per "
        "receiver, the best of all its senders); default: each checkpoint's "
        "model.comm.selection",
    )
    p.add_argument(
        "--threshold",
        type=unit_float,
        default=None,
        metavar="T",
        help="score threshold in [0, 1] of threshold selection (implies --selection "
        "threshold; default: the checkpoint's model.comm.threshold)",
    )
    p.add_argument(
        "--predictions",
        choices=PREDICTIONS,
        default="default",
        help="settings written as nuScenes detection results under "
        "EVALDIR/predictions/RUN/SETTING.json: each checkpoint's default setting "
        "(full budget, one round, no noise), all, or none",
    )
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.set_defaults(func=cmd_evaluate)


def _fraction(text: str) -> float:
    """argparse type: one number in [0, 1]."""
    (value,) = number_list(float, 0.0, 1.0)(text)
    return value


def cmd_explain(args: argparse.Namespace) -> int:
    check_output_folder(args.out)
    from devkit.explain_figure import draw_explanation, write_arrays
    from model.runtime.data import resolve_device
    from model.scoring.explain import explain

    explanation = explain(
        args.checkpoint,
        args.data,
        sample_token(args.data, args.version, args.sample),
        args.ego,
        neighbour=args.neighbour,
        budget=args.budget,
        camera=args.camera,
        version=args.version,
        device=resolve_device(args.device),
    )
    arrays = explanation.arrays()
    figure = draw_explanation(arrays, args.out / "explain.png")
    values = write_arrays(arrays, args.out / "explain.npz")
    print(f"figure: {figure}\narrays: {values}")
    return 0


def add_explain(sub) -> None:
    from coperception_uavs.core import schema
    from model.config import EXPLAIN_BUDGET

    p = sub.add_parser("explain", help="the paper's Figure 5 for one sample and ego (Where2comm)")
    p.add_argument(
        "--checkpoint",
        type=Path,
        required=True,
        metavar="RUNDIR|FILE",
        help="a where2comm checkpoint (a run directory means its latest)",
    )
    p.add_argument(
        "--data",
        type=Path,
        required=True,
        metavar="DATAROOT",
        help="the dataset holding the sample",
    )
    p.add_argument(
        "--sample",
        required=True,
        metavar=SAMPLE_FORMS,
        help="the sample: its index in `cpuav list-samples DATAROOT`, its flight and frame "
        "(flight-0000/2: the third frame), or its token",
    )
    p.add_argument(
        "--ego",
        type=non_negative_int,
        required=True,
        metavar="I",
        help="the ego: index of the agent in the sample (0 = first UAV)",
    )
    p.add_argument(
        "--neighbour",
        type=non_negative_int,
        default=None,
        metavar="J",
        help="the neighbour to show (default: the one the fusion weighs most)",
    )
    p.add_argument(
        "--budget",
        type=_fraction,
        default=EXPLAIN_BUDGET,
        metavar="FRACTION",
        help=f"message budget, a fraction of the BEV cells (default {EXPLAIN_BUDGET})",
    )
    p.add_argument(
        "--camera",
        default=schema.DIRECTIONS[0],
        choices=schema.DIRECTIONS,
        help="which camera of each UAV to show (default BOTTOM)",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="where explain.png and explain.npz go",
    )
    add_version_arg(p)
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.set_defaults(func=cmd_explain)


#: Parser builders in the order ``cpuav --help`` lists them.
def cmd_methods(args: argparse.Namespace) -> int:
    from model.methods.registry import METHODS

    print("| method | title | sends | fuses | trains its collaboration | explain | bytes counted |")
    print("|---|---|---|---|---|---|---|")
    for spec in METHODS.values():
        trains = "yes" if spec.trains_collaboration else "no"
        explains = "yes" if spec.explainable else "no"
        print(
            f"| {spec.name} | {spec.title} | {spec.sends} | {spec.fuses} | {trains} | "
            f"{explains} | {spec.bytes} |"
        )
    return 0


def add_methods(sub) -> None:
    p = sub.add_parser(
        "methods", help="list the registered methods and what each sends, fuses and trains"
    )
    p.set_defaults(func=cmd_methods)


ADD_PARSERS = (add_train, add_evaluate, add_explain, add_methods)
