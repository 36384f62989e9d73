"""Checks of the files the tables reference: present, inside DATAROOT, decodable, complete, sized.

Only headers and the last bytes are read (a JPEG must end with EOI, a PNG with IEND), so a full
dataset is checked at disk speed. Progress goes to an optional ``progress(done, total)`` callback;
the terminal (a progress bar) belongs to the CLI.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from PIL import Image, UnidentifiedImageError

from devkit import images
from devkit.validate.tables import Tables
from devkit.validate.values import path_problem

#: ``progress(done, total)``: called after each file checked.
Progress = Callable[[int, int], None]

SIDECARS: tuple[str, ...] = ("seg", "inst", "depth")
_MODES = {
    "jpg": {"RGB"},
    "seg": {"P"},
    "inst": {"I;16", "I;16B", "I"},
    "depth": {"I;16", "I;16B", "I"},
}


class FileJob(NamedTuple):
    """One referenced file: who references it, its name, expected (width, height) and modes."""

    owner: str
    name: str
    size: tuple[int, int] | None
    modes: set[str] | None


def image_problem(path: Path, size: tuple[int, int] | None, modes: set[str] | None) -> str | None:
    """Why the image at ``path`` is unusable: missing, undecodable, truncated, wrong size or mode."""
    try:
        with Image.open(path) as im:
            found, fmt, mode = im.size, im.format, im.mode
    except FileNotFoundError:
        return "missing"
    except (OSError, UnidentifiedImageError, ValueError) as e:
        return f"does not decode ({e})"
    if size is not None and found != tuple(size):
        return f"size {found[0]}x{found[1]}, expected {size[0]}x{size[1]}"
    if modes is not None and mode not in modes:
        return f"pixel mode {mode}, expected {'/'.join(sorted(modes))}"
    if not images.is_complete(_tail(path, images.TAIL_BYTES), fmt):
        return "truncated (no end-of-image marker)"
    return None


def _tail(path: Path, size: int) -> bytes:
    """The last ``size`` bytes of the file at ``path`` (all of a shorter one)."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        f.seek(max(0, f.tell() - size))
        return f.read()


def escape_problem(dataroot: Path, name: str) -> str | None:
    """Why ``DATAROOT/name`` resolves (through symlinks) to a place outside DATAROOT, or None."""
    target = (dataroot / name).resolve()
    if target.is_relative_to(dataroot.resolve()):
        return None
    return f"resolves to {target}, outside DATAROOT (a symbolic link)"


def file_jobs(t: Tables) -> list[FileJob]:
    """Every file the tables reference (names that fail :func:`path_problem` are left out)."""
    jobs = []
    for sd in t.records["sample_data"]:
        name = sd.get("filename")
        if path_problem(name):
            continue
        size = (sd.get("width"), sd.get("height"))
        owner = f"sample_data {sd['token']}"
        jobs.append(FileJob(owner, name, size, _MODES["jpg"]))
        if sd.get("is_key_frame") is False:
            continue  # a sweep: its picture only, no ground truth beside it
        stem = name.rsplit(".", 1)[0]
        jobs += [FileJob(owner, f"{stem}_{kind}.png", size, _MODES[kind]) for kind in SIDECARS]
    px = t.bev.get("size_px")
    bev_size = (px, px) if isinstance(px, int) else None
    for rec in t.records["bev_map"]:
        if not path_problem(rec.get("filename")):
            jobs.append(FileJob(f"bev_map {rec['token']}", rec["filename"], bev_size, {"P"}))
    for rec in t.records["map"]:
        if not path_problem(rec.get("filename")):
            jobs.append(FileJob(f"map {rec['token']}", rec["filename"], _map_size(rec), None))
    return jobs


def _map_size(rec: dict[str, Any]) -> tuple[int, int] | None:
    extent, res = rec.get("extent_m"), rec.get("resolution_m")
    if isinstance(extent, int | float) and isinstance(res, int | float) and res > 0:
        n = round(extent / res)
        return n, n
    return None


def check_files(t: Tables, progress: Progress | None = None) -> list[str]:
    """Each referenced file (:func:`file_jobs`) stays inside DATAROOT and is a sound image."""
    problems = []
    jobs = file_jobs(t)
    for done, job in enumerate(jobs, start=1):
        why = escape_problem(t.dataroot, job.name) or image_problem(
            t.dataroot / job.name, job.size, job.modes
        )
        if why:
            problems.append(f"{job.name}: {why} ({job.owner})")
        if progress is not None:
            progress(done, len(jobs))
    return problems
