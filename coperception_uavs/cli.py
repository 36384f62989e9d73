"""``cpuav``: the command line. Owns the terminal; every user error is one line and exit 2."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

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
        "--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE"
    )
    p.add_argument("--seed", type=_non_negative_int, default=0)


def _resolve_config(args: argparse.Namespace):
    from coperception_uavs import config

    return config.resolve(args.preset, args.config, args.overrides)


# --------------------------------------------------------------------------- commands
def cmd_generate(args: argparse.Namespace) -> int:
    cfg = _resolve_config(args)
    from generator import pipeline

    summary = pipeline.generate(
        cfg,
        seed=args.seed,
        out=args.out,
        workers=args.workers,
        resume=args.resume,
        shard=args.shard,
        backend=args.backend,
        address=args.address,
    )
    print(summary)
    return 0


def cmd_merge(args: argparse.Namespace) -> int:
    from generator import pipeline

    print(pipeline.merge(args.parts, args.out))
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from devkit import validate

    report = validate.validate(args.dataroot, version=args.version)
    print(report.format())
    return 0 if report.ok else 1


def cmd_preview(args: argparse.Namespace) -> int:
    if args.dataroot is not None:
        from devkit import visualize

        paths = visualize.preview_dataset(args.dataroot, args.out)
    else:
        from generator import preview

        paths = preview.write_preview(_resolve_config(args), args.seed, args.out)
    for path in paths:
        print(path)
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from devkit import visualize

    paths = visualize.render_scene(
        args.dataroot, args.scene, args.out, predictions=args.predictions
    )
    for path in paths:
        print(path)
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from devkit import stats

    result = stats.compute(args.dataroot, version=args.version)
    print(stats.to_json(result) if args.json else stats.format_table(result))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from coperception_uavs import config
    from devkit import stats, validate, visualize
    from generator import pipeline

    out = Path(args.out)
    dataroot = out / "dataset"
    cfg = config.resolve("tiny")
    print(pipeline.generate(cfg, seed=args.seed, out=dataroot, workers=args.workers, resume=True))
    report = validate.validate(dataroot)
    print(report.format())
    if not report.ok:
        return 1
    scene = visualize.first_scene(dataroot)
    paths = visualize.render_scene(dataroot, scene, out / "render")
    print(f"rendered {scene}: {len(paths)} files under {out / 'render'}")
    print(stats.format_table(stats.compute(dataroot)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cpuav", description="CoPerception-UAVs dataset toolkit")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("generate", help="generate a dataset")
    _add_config_args(p)
    p.add_argument("--out", type=Path, required=True, help="DATAROOT to write")
    p.add_argument("--workers", type=_positive_int, default=1)
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--shard", type=_shard, default=None, metavar="I/N", help="flights I, I+N, ...")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument(
        "--address", default=None, help="Ray cluster address (default: start a local one)"
    )
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("merge", help="join shards into the single-run dataset")
    p.add_argument("parts", nargs="+", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=cmd_merge)

    p = sub.add_parser("validate", help="check a dataset; exit 0 iff consistent")
    p.add_argument("dataroot", type=Path)
    p.add_argument("--version", default=None)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("preview", help="mosaics of one sample (25 views, semantics, town map)")
    p.add_argument("dataroot", type=Path, nargs="?", default=None)
    _add_config_args(p)
    p.add_argument("--out", type=Path, required=True)
    p.set_defaults(func=cmd_preview)

    p = sub.add_parser("render", help="per-sample figures with boxes and a flight video")
    p.add_argument("dataroot", type=Path)
    p.add_argument("--scene", required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--predictions", type=Path, default=None)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("stats", help="dataset statistics")
    p.add_argument("dataroot", type=Path)
    p.add_argument("--version", default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_stats)

    p = sub.add_parser("demo", help="tiny end-to-end: generate, validate, render, stats")
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    p.add_argument("--seed", type=_non_negative_int, default=0)
    p.add_argument("--workers", type=_positive_int, default=2)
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
        print(str(e), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `cpuav stats DATAROOT | head`
        sys.stderr.close()
        return 141
