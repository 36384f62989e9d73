"""``cpuav list-samples`` and the ``--sample`` argument of ``explain``: a sample by its index in
that list, by ``SCENE/FRAME`` (the frame's index in its flight), or by its token."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NamedTuple

from coperception_uavs.cli.args import add_version_arg
from coperception_uavs.cli.dataset_commands import add_layout_arg
from coperception_uavs.core.errors import UserError

#: What ``--sample`` takes, for the help texts.
SAMPLE_FORMS = "INDEX|SCENE/FRAME|TOKEN"


class SampleRow(NamedTuple):
    index: int
    scene: str
    frame: int
    token: str


def sample_rows(data: Path, version: str | None, layout: str | None = None) -> list[SampleRow]:
    """Every sample of the dataset: flights in scene-table order, frames in time order."""
    from devkit.dataset import CoUAVs

    db = CoUAVs(data, version, layout=layout)
    pairs = [
        (scene["name"], token) for scene in db.nusc.scene for token in db.samples(scene["name"])
    ]
    frames: dict[str, int] = {}
    rows = []
    for index, (scene, token) in enumerate(pairs):
        frames[scene] = frames.get(scene, -1) + 1
        rows.append(SampleRow(index, scene, frames[scene], token))
    return rows


def sample_token(data: Path, version: str | None, text: str) -> str:
    """The token of the sample ``--sample`` names (:data:`SAMPLE_FORMS`).

    :raises UserError: no such sample; the line says how to list them.
    """
    rows = sample_rows(data, version)
    listed = f"`cpuav list-samples {data}` lists them"
    if text.isdigit():
        if int(text) < len(rows):
            return rows[int(text)].token
        raise UserError(f"--sample {text}: {data} has samples 0..{len(rows) - 1}; {listed}")
    scene, slash, frame = text.rpartition("/")
    if slash and frame.isdigit():
        frames = [row.token for row in rows if row.scene == scene]
        if not frames:
            scenes = ", ".join(dict.fromkeys(row.scene for row in rows))
            raise UserError(f"--sample {text}: no scene {scene!r} in {data} (have: {scenes})")
        if int(frame) < len(frames):
            return frames[int(frame)]
        raise UserError(f"--sample {text}: {scene} has frames 0..{len(frames) - 1}; {listed}")
    if any(row.token == text for row in rows):
        return text
    raise UserError(f"--sample {text!r}: no such sample in {data}; {listed}")


def cmd_list_samples(args: argparse.Namespace) -> int:
    rows = sample_rows(args.dataroot, args.version, args.layout)
    width = max([len("scene"), *(len(row.scene) for row in rows)])
    print(f"{'index':>5}  {'scene':<{width}}  {'frame':>5}  token")
    for row in rows:
        print(f"{row.index:>5}  {row.scene:<{width}}  {row.frame:>5}  {row.token}")
    return 0


def add_list_samples(sub) -> None:
    p = sub.add_parser(
        "list-samples",
        help="every sample's index, scene, frame and token (what explain --sample takes)",
    )
    p.add_argument("dataroot", type=Path, help="DATAROOT of the dataset")
    add_version_arg(p)
    add_layout_arg(p)
    p.set_defaults(func=cmd_list_samples)
