"""``cpuav``: the command line. Owns the terminal; every user error is one line and exit 2."""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import shutil
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from coperception_uavs import __version__
from coperception_uavs.errors import UserError


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad argument as one line (no usage dump) with exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UserError(f"{self.prog}: {message}")


def _int_at_least(minimum: int) -> Callable[[str], int]:
    """argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


_non_negative_int, _positive_int = _int_at_least(0), _int_at_least(1)


def _positive_length(text: str) -> float:
    """argparse type: a finite number > 0 (metres)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _shard(text: str) -> tuple[int, int]:
    try:
        index, count = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N, got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise argparse.ArgumentTypeError(f"need 0 <= I < N, got {text!r}")
    return index, count


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", help="tiny | small | paper (default tiny, unless --config is given)")
    p.add_argument("--config", type=Path, help="YAML file of config sections")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config value (YAML syntax), e.g. swarm.num_uavs=3 (repeatable)",
    )
    p.add_argument("--seed", type=_non_negative_int, default=0, help="generation seed (default 0)")


def _resolve_config(args: argparse.Namespace):
    from coperception_uavs import config

    return config.resolve(args.preset, args.config, args.overrides)


def _add_version_arg(p: argparse.ArgumentParser) -> None:
    """``--version V``: every command that reads a dataset takes it."""
    p.add_argument(
        "--version",
        default=None,
        metavar="V",
        help="dataset version folder under DATAROOT (needed only when it holds several)",
    )


@contextlib.contextmanager
def _progress_bar(desc: str, unit: str, **kwargs: Any) -> Iterator[Callable[[int, int], None]]:
    """An ``on_progress(done, total)`` callback drawing a tqdm bar on stderr (made on first call)."""
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, **kwargs)
        bar.update(done - bar.n)

    try:
        yield update
    finally:
        if bar is not None:
            bar.close()


# --------------------------------------------------------------------------- commands
def cmd_generate(args: argparse.Namespace) -> int:
    cfg = _resolve_config(args)
    from generator.run import pipeline

    with _progress_bar("generate", "img", smoothing=0.05) as on_progress:
        summary = pipeline.generate(
            cfg,
            seed=args.seed,
            out=args.out,
            workers=args.workers,
            resume=args.resume,
            shard=args.shard,
            backend=args.backend,
            address=args.address,
            on_progress=on_progress,
        )
    print(summary)
    return 0


def cmd_merge(args: argparse.Namespace) -> int:
    from generator.run import pipeline

    print(pipeline.merge(args.parts, args.out))
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from devkit import validate

    with _progress_bar("validate files", "file", delay=1.0, leave=False) as on_progress:
        report = validate.validate(args.dataroot, version=args.version, progress=on_progress)
    print(report.format())
    return 0 if report.ok else 1


def cmd_preview(args: argparse.Namespace) -> int:
    if args.dataroot is not None:
        from devkit import visualize

        paths = visualize.preview_dataset(args.dataroot, args.out)
    else:
        from generator.run import preview

        with _progress_bar("preview", "cam", delay=1.0) as on_progress:
            paths = preview.write_preview(_resolve_config(args), args.seed, args.out, on_progress)
    for path in paths:
        print(path)
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from devkit import visualize

    paths = visualize.render_scene(
        args.dataroot, args.scene, args.out, predictions=args.predictions, version=args.version
    )
    for path in paths:
        print(path)
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from devkit import stats

    result = stats.compute(
        args.dataroot, version=args.version, min_pixels=args.min_pixels, square_m=args.square_m
    )
    print(stats.to_json(result) if args.json else stats.format_table(result))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from devkit import export_layout

    print(export_layout.export(args.dataroot, args.out, layout=args.layout, version=args.version))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from model import train
    from model.config import config_from_args

    cfg = config_from_args(args)
    with _StepBar("train") as bar:
        summary = train.train(
            args.data, args.out, cfg, device=args.device, version=args.version,
            resume=args.resume, on_step=bar.update,
        )  # fmt: skip
    print(summary)
    return 0


class _StepBar:
    """A tqdm bar opened at the first report, so that errors found before any step is taken
    (a bad dataset, a bad config) stay one line on stderr."""

    def __init__(self, desc: str):
        self.desc = desc
        self.bar = None

    def update(self, report) -> None:
        from tqdm import tqdm

        if self.bar is None:
            self.bar = tqdm(total=report.total_steps, initial=report.step - 1, unit="step",
                            desc=self.desc, dynamic_ncols=True)  # fmt: skip
        self.bar.n = report.step
        self.bar.set_postfix(loss=f"{report.loss:.3f}", samples_s=f"{report.samples_per_s:.2f}")
        self.bar.refresh()

    def __enter__(self) -> _StepBar:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()


def _number_list(
    cast: Callable[[str], Any], minimum: float, maximum: float = math.inf
) -> Callable[[str], tuple]:
    """argparse type: a comma-separated list of finite numbers in [``minimum``, ``maximum``]."""

    def parse(text: str) -> tuple:
        try:
            values = tuple(cast(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected numbers separated by commas, got {text!r}"
            ) from None
        if not values or any(not (minimum <= v <= maximum and math.isfinite(v)) for v in values):
            bounds = f">= {minimum}" if maximum == math.inf else f"in [{minimum}, {maximum}]"
            raise argparse.ArgumentTypeError(f"expected finite values {bounds}, got {text!r}")
        return values

    return parse


def _evaluate(checkpoints, data, out, split, sweep, device, version) -> list[dict]:
    from model import evaluation

    with _progress_bar("evaluate", "sample") as on_progress:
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
    _evaluate(args.checkpoint, args.data, args.out, args.split, sweep, args.device, args.version)
    return 0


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
    with _progress_bar("generate", "img", smoothing=0.05) as on_progress:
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
    with _StepBar("train where2comm") as bar:
        summary = train.train(dataroot, run_dir, cfg, device="cpu", resume=True, on_step=bar.update)
    print(summary)
    sweep = evaluation.Sweep(budgets=(0.01, 0.1, 1.0), rounds=(1, 2), loc_noise=(0.0, 0.4))
    _evaluate([run_dir], dataroot, out / "eval", "val", sweep, "cpu", None)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cpuav", description="CoPerception-UAVs dataset toolkit")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    parser.add_argument(
        "--version", action="version", version=f"%(prog)s {__version__}", help="print the version"
    )
    sub = parser.add_subparsers(
        dest="command",
        required=True,
        parser_class=_Parser,
        help="what to do (cpuav COMMAND --help lists its options)",
    )

    p = sub.add_parser("generate", help="generate a dataset")
    _add_config_args(p)
    p.add_argument("--out", type=Path, required=True, help="DATAROOT to write")
    p.add_argument(
        "--workers", type=_positive_int, default=1, help="flights rendered in parallel (default 1)"
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--shard", type=_shard, default=None, metavar="I/N", help="flights I, I+N, ...")
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local processes (default) or a Ray cluster",
    )
    p.add_argument(
        "--address", default=None, help="Ray cluster address (default: start a local one)"
    )
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("merge", help="join shards into the single-run dataset")
    p.add_argument(
        "parts", nargs="+", type=Path, metavar="PART", help="DATAROOTs written with --shard I/N"
    )
    p.add_argument("--out", type=Path, required=True, help="DATAROOT of the merged dataset")
    p.set_defaults(func=cmd_merge)

    p = sub.add_parser("validate", help="check a dataset; exit 0 iff consistent")
    p.add_argument("dataroot", type=Path, help="DATAROOT of the dataset")
    _add_version_arg(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("preview", help="mosaics of one sample (25 views, semantics, town map)")
    p.add_argument(
        "dataroot",
        type=Path,
        nargs="?",
        default=None,
        help="DATAROOT to preview (default: render one sample of the config instead)",
    )
    _add_config_args(p)
    p.add_argument("--out", type=Path, required=True, help="folder for the mosaics")
    p.set_defaults(func=cmd_preview)

    p = sub.add_parser("render", help="per-sample figures with boxes and a flight video")
    p.add_argument("dataroot", type=Path, help="DATAROOT of the dataset")
    p.add_argument("--scene", required=True, help="scene (flight) name, e.g. flight-0000")
    p.add_argument("--out", type=Path, required=True, help="folder for the figures and video")
    p.add_argument(
        "--predictions",
        type=Path,
        default=None,
        help="nuScenes detection-results JSON whose boxes are drawn in red",
    )
    _add_version_arg(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser(
        "stats",
        help="dataset statistics: counts by flight parameter and split, motion states, "
        "collaboration potential",
    )
    p.add_argument("dataroot", type=Path, help="DATAROOT of the dataset")
    _add_version_arg(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument(
        "--min-pixels",
        type=_positive_int,
        default=20,
        metavar="N",
        help="collaboration potential: visible pixels an ego camera needs to see a vehicle "
        "(default 20)",
    )
    p.add_argument(
        "--square-m",
        type=_positive_length,
        default=96.0,
        metavar="M",
        help="collaboration potential: side of the ego's BEV square in metres (default 96)",
    )
    p.set_defaults(func=cmd_stats)

    p = sub.add_parser(
        "export",
        help="write a copy of a dataset in the layout of other loaders (docs/dataset_format.md)",
    )
    p.add_argument("dataroot", type=Path, help="DATAROOT of the dataset to copy")
    p.add_argument(
        "--out", type=Path, required=True, help="new DATAROOT to write (empty or absent)"
    )
    p.add_argument(
        "--layout",
        required=True,
        metavar="NAME",
        help="cop-uavs: camera global poses in calibrated_sensor, AirSim NED conventions, as the "
        "public DVDET / Where2comm-UAV loaders read them",
    )
    _add_version_arg(p)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("train", help="train a collaborative detector (Where2comm or a baseline)")
    from model.config import add_train_arguments

    add_train_arguments(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="evaluate checkpoints over budgets, rounds and noise")
    p.add_argument("--data", type=Path, required=True, help="DATAROOT to evaluate on")
    p.add_argument(
        "--checkpoint", type=Path, nargs="+", required=True, metavar="RUNDIR|FILE",
        help="one or more checkpoints (a run directory means its latest)",
    )  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="EVALDIR for results and plots")
    p.add_argument("--split", default="val", help="dataset split (default val)")
    _add_version_arg(p)
    p.add_argument("--budgets", type=_number_list(float, 0.0, 1.0), default=None,
                   help="budgets as fractions of the BEV cells, e.g. 0.001,0.01,0.1,1")  # fmt: skip
    p.add_argument("--rounds", type=_number_list(int, 1, 5), default=None,
                   help="communication rounds to sweep, e.g. 1,2,3")  # fmt: skip
    p.add_argument("--loc-noise", type=_number_list(float, 0.0), default=None,
                   help="localisation-noise std in metres, e.g. 0,0.2,0.4,0.6")  # fmt: skip
    p.add_argument("--no-smoothing-sweep", action="store_true",
                   help="skip the rows with the Gaussian filter off")  # fmt: skip
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "demo", help="tiny end-to-end: generate, validate, render, stats, train, evaluate"
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="folder for everything")
    p.add_argument("--seed", type=_non_negative_int, default=0, help="generation seed")
    p.add_argument("--workers", type=_positive_int, default=2, help="generation processes")
    p.add_argument("--steps", type=_positive_int, default=40, help="Where2comm training steps")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        logging.basicConfig(
            level=logging.INFO if args.verbose else logging.WARNING,
            format="%(levelname)s %(name)s: %(message)s",
        )
        func: Callable[[argparse.Namespace], int] = args.func
        return func(args)
    except UserError as e:
        print(_one_line(str(e)), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `cpuav stats DATAROOT | head`
        sys.stderr.close()
        return 141
    except OSError as e:  # a path the system refuses (name too long, permission denied, ...)
        print(_one_line(f"cpuav: {e}"), file=sys.stderr)
        return 2


def _one_line(message: str) -> str:
    """``message`` with its line breaks escaped (a path may hold them): one line on stderr."""
    return "".join(
        c.encode("unicode_escape").decode("ascii") if len(f"a{c}b".splitlines()) > 1 else c
        for c in message
    )
