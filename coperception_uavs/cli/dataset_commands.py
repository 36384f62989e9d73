"""The dataset subcommands: generate, merge, validate, preview, render, stats, export."""

from __future__ import annotations

import argparse
from pathlib import Path

from coperception_uavs.cli.args import (
    add_config_args,
    add_version_arg,
    positive_int,
    positive_length,
    progress_bar,
    resolve_config,
    shard,
)
from coperception_uavs.cli.outputs import check_output_file, check_output_folder
from coperception_uavs.core.errors import UserError
from coperception_uavs.core.schema import APPEARANCE_PRESETS


def add_layout_arg(p: argparse.ArgumentParser) -> None:
    """``--layout L``: the layout of the dataset read (default: detected)."""
    p.add_argument(
        "--layout",
        default=None,
        metavar="L",
        help="couavs (ours) | cop-uavs (the public CoPerception-UAVs release) | uav3d "
        "(default: detected)",
    )


def cmd_generate(args: argparse.Namespace) -> int:
    check_output_folder(args.out)
    cfg = resolve_config(args)
    from generator.run import pipeline

    with progress_bar("generate", "img", smoothing=0.05) as on_progress:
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


def add_generate(sub) -> None:
    p = sub.add_parser("generate", help="generate a dataset")
    add_config_args(p)
    p.add_argument("--out", type=Path, required=True, help="DATAROOT to write")
    p.add_argument(
        "--workers", type=positive_int, default=1, help="flights rendered in parallel (default 1)"
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--shard", type=shard, default=None, metavar="I/N", help="flights I, I+N, ...")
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


def cmd_merge(args: argparse.Namespace) -> int:
    check_output_folder(args.out)
    from generator.run import pipeline

    print(pipeline.merge(args.parts, args.out))
    return 0


def add_merge(sub) -> None:
    p = sub.add_parser("merge", help="join shards into the single-run dataset")
    p.add_argument(
        "parts", nargs="+", type=Path, metavar="PART", help="DATAROOTs written with --shard I/N"
    )
    p.add_argument("--out", type=Path, required=True, help="DATAROOT of the merged dataset")
    p.set_defaults(func=cmd_merge)


def cmd_validate(args: argparse.Namespace) -> int:
    from devkit import validate

    with progress_bar("validate files", "file", delay=1.0, leave=False) as on_progress:
        report = validate.validate(
            args.dataroot, version=args.version, progress=on_progress, layout=args.layout
        )
    print(report.format())
    return 0 if report.ok else 1


def add_validate(sub) -> None:
    p = sub.add_parser("validate", help="check a dataset; exit 0 iff consistent")
    p.add_argument("dataroot", type=Path, help="DATAROOT of the dataset")
    add_version_arg(p)
    add_layout_arg(p)
    p.set_defaults(func=cmd_validate)


def cmd_preview(args: argparse.Namespace) -> int:
    check_output_folder(args.out)
    if args.dataroot is not None:
        from devkit import visualize

        paths = visualize.preview_dataset(args.dataroot, args.out, version=args.version)
    else:
        if args.version is not None:
            raise UserError(
                "cpuav preview: --version names a version of a DATAROOT; none was given"
            )
        from generator.run import preview

        with progress_bar("preview", "cam", delay=1.0) as on_progress:
            paths = preview.write_preview(
                resolve_config(args), args.seed, args.out, on_progress, args.appearance
            )
    for path in paths:
        print(path)
    return 0


def add_preview(sub) -> None:
    p = sub.add_parser("preview", help="mosaics of one sample (25 views, semantics, town map)")
    p.add_argument(
        "dataroot",
        type=Path,
        nargs="?",
        default=None,
        help="DATAROOT to preview (default: render one sample of the config instead)",
    )
    add_config_args(p)
    add_version_arg(p)
    p.add_argument(
        "--appearance",
        type=appearance_presets,
        default=(),
        metavar="PRESET[,PRESET...]",
        help="appearance preset(s) of the rendered sample: "
        f"{', '.join(APPEARANCE_PRESETS)}; two or more also write appearance_mosaic.png",
    )
    p.add_argument("--out", type=Path, required=True, help="folder for the mosaics")
    p.set_defaults(func=cmd_preview)


def appearance_presets(text: str) -> tuple[str, ...]:
    """``clear,dusk`` -> ("clear", "dusk"), each a known appearance preset."""
    names = tuple(n.strip() for n in text.split(","))
    unknown = [n for n in names if n not in APPEARANCE_PRESETS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"unknown appearance preset(s) {', '.join(unknown) or repr(text)}; "
            f"allowed: {', '.join(APPEARANCE_PRESETS)}"
        )
    return names


def cmd_render(args: argparse.Namespace) -> int:
    check_output_folder(args.out)
    from devkit import visualize

    paths = visualize.render_scene(
        args.dataroot, args.scene, args.out, predictions=args.predictions, version=args.version
    )
    for path in paths:
        print(path)
    return 0


def add_render(sub) -> None:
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
    add_version_arg(p)
    p.set_defaults(func=cmd_render)


def cmd_stats(args: argparse.Namespace) -> int:
    from devkit import stats

    result = stats.compute(
        args.dataroot,
        version=args.version,
        min_pixels=args.min_pixels,
        square_m=args.square_m,
        width_m=args.width_m or 0.0,
        layout=args.layout,
    )
    print(stats.to_json(result) if args.json else stats.format_table(result))
    return 0


def add_stats(sub) -> None:
    p = sub.add_parser(
        "stats",
        help="dataset statistics: counts by flight parameter and split, motion states, "
        "collaboration potential",
    )
    p.add_argument("dataroot", type=Path, help="DATAROOT of the dataset")
    add_version_arg(p)
    add_layout_arg(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument(
        "--min-pixels",
        type=positive_int,
        default=20,
        metavar="N",
        help="collaboration potential: visible pixels an ego camera needs to see a vehicle "
        "(default 20)",
    )
    p.add_argument(
        "--square-m",
        type=positive_length,
        default=96.0,
        metavar="M",
        help="collaboration potential: side of the ego's BEV square in metres (default 96), "
        "its forward side with --width-m",
    )
    p.add_argument(
        "--width-m",
        type=positive_length,
        default=None,
        metavar="M",
        help="collaboration potential: lateral side of the ego's BEV rectangle in metres "
        "(default: --square-m, a square; 352 with --square-m 192 is the model's default grid)",
    )
    p.set_defaults(func=cmd_stats)


def cmd_export(args: argparse.Namespace) -> int:
    check_output_folder(args.out)
    from devkit import export_layout

    options = export_layout.ExportOptions(coco_box=args.coco_box, copy_files=args.copy)
    print(
        export_layout.export(
            args.dataroot, args.out, layout=args.layout, version=args.version, options=options
        )
    )
    return 0


def add_export(sub) -> None:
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
        "public DVDET / Where2comm-UAV loaders read them; coco: COCO detection files per split "
        "for 2D detectors",
    )
    p.add_argument(
        "--coco-box",
        choices=("tight", "projected"),
        default="tight",
        help="coco: bbox = the tight box of the visible pixels (default) or the projected 3D box",
    )
    p.add_argument(
        "--copy", action="store_true", help="copy the pictures instead of hard-linking them"
    )
    add_version_arg(p)
    p.set_defaults(func=cmd_export)


def cmd_view(args: argparse.Namespace) -> int:
    if args.out is not None:
        check_output_file(args.out, args.force)
    from devkit import rerun_view

    with progress_bar("view", "sample", delay=1.0) as on_progress:
        out = rerun_view.view(
            args.dataroot,
            args.scene,
            args.predictions,
            args.out,
            version=args.version,
            layout=args.layout,
            serve=args.serve,
            on_progress=on_progress,
        )
    if out is not None:
        print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB); open it with: rerun {out}")
    elif args.serve:
        print("serving the Rerun web viewer (Ctrl-C stops it)")
        _wait_until_interrupted()
    return 0


def _wait_until_interrupted() -> None:
    import time

    while True:
        time.sleep(3600)


def add_view(sub) -> None:
    p = sub.add_parser("view", help="a flight in the Rerun 3D viewer (extra: viewer)")
    p.add_argument("dataroot", type=Path, help="DATAROOT of the dataset")
    p.add_argument("--scene", default=None, help="scene (flight) name (default: the first)")
    p.add_argument(
        "--predictions",
        type=Path,
        default=None,
        help="nuScenes detection-results JSON with an ego field per box (cpuav evaluate's)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="write a .rrd file instead of spawning the viewer (open it with `rerun F.rrd`)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument(
        "--serve",
        action="store_true",
        help="serve Rerun's web viewer instead of spawning the native one",
    )
    add_version_arg(p)
    add_layout_arg(p)
    p.set_defaults(func=cmd_view)


#: Parser builders in the order ``cpuav --help`` lists them.
ADD_PARSERS = (
    add_generate,
    add_merge,
    add_validate,
    add_preview,
    add_render,
    add_stats,
    add_export,
    add_view,
)
