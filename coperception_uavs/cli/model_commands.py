"""The model subcommands: train, evaluate."""

from __future__ import annotations

import argparse
from pathlib import Path

from coperception_uavs.cli.args import StepBar, add_version_arg, number_list, progress_bar


def cmd_train(args: argparse.Namespace) -> int:
    from model import train
    from model.config import config_from_args

    cfg = config_from_args(args)
    with StepBar("train") as bar:
        summary = train.train(
            args.data, args.out, cfg, device=args.device, version=args.version,
            resume=args.resume, on_step=bar.update,
        )  # fmt: skip
    print(summary)
    return 0


def add_train(sub) -> None:
    from model.config import add_train_arguments

    p = sub.add_parser("train", help="train a collaborative detector (Where2comm or a baseline)")
    add_train_arguments(p)
    p.set_defaults(func=cmd_train)


def evaluate(checkpoints, data, out, split, sweep, device, version) -> list[dict]:
    """Evaluate ``checkpoints`` over ``sweep`` with a progress bar; print the summary table."""
    from model import evaluation

    with progress_bar("evaluate", "sample") as on_progress:
        done = {"n": 0}

        def progress(label: str, _in_setting: int) -> None:
            done["n"] += 1
            on_progress(done["n"], 0)

        rows = evaluation.evaluate_checkpoints(
            checkpoints, data, out, split=split, sweep=sweep, device=device, version=version,
            on_progress=progress,
        )  # fmt: skip
    print(evaluation.summary_table(rows))
    print(f"results: {Path(out) / 'results.json'} (table.md, predictions.json, "
          "tradeoff.png, multiround.png, locnoise.png beside it)")  # fmt: skip
    return rows


def cmd_evaluate(args: argparse.Namespace) -> int:
    from model import evaluation

    defaults = evaluation.Sweep()
    sweep = evaluation.Sweep(
        budgets=args.budgets or defaults.budgets,
        rounds=args.rounds or defaults.rounds,
        loc_noise=args.loc_noise or defaults.loc_noise,
        smoothing_off=not args.no_smoothing_sweep,
    )
    evaluate(args.checkpoint, args.data, args.out, args.split, sweep, args.device, args.version)
    return 0


def add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="evaluate checkpoints over budgets, rounds and noise")
    p.add_argument("--data", type=Path, required=True, help="DATAROOT to evaluate on")
    p.add_argument(
        "--checkpoint", type=Path, nargs="+", required=True, metavar="RUNDIR|FILE",
        help="one or more checkpoints (a run directory means its latest)",
    )  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="EVALDIR for results and plots")
    p.add_argument("--split", default="val", help="dataset split (default val)")
    add_version_arg(p)
    p.add_argument("--budgets", type=number_list(float, 0.0, 1.0), default=None,
                   help="budgets as fractions of the BEV cells, e.g. 0.001,0.01,0.1,1")  # fmt: skip
    p.add_argument("--rounds", type=number_list(int, 1, 5), default=None,
                   help="communication rounds to sweep, e.g. 1,2,3")  # fmt: skip
    p.add_argument("--loc-noise", type=number_list(float, 0.0), default=None,
                   help="localisation-noise std in metres, e.g. 0,0.2,0.4,0.6")  # fmt: skip
    p.add_argument("--no-smoothing-sweep", action="store_true",
                   help="skip the rows with the Gaussian filter off")  # fmt: skip
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.set_defaults(func=cmd_evaluate)


#: Parser builders in the order ``cpuav --help`` lists them.
ADD_PARSERS = (add_train, add_evaluate)
