"""Run every check of a dataset version and gather the problems into a :class:`Report`.

A table that is missing or malformed is the root cause of everything that depends on it: it is
reported once (by :func:`load_tables`), and the checks that need it are skipped and listed as such
instead of each reporting the same hole once per record.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from nuscenes.nuscenes import NuScenes

from devkit import layouts
from devkit.validate import files, projection, records
from devkit.validate.files import Progress
from devkit.validate.tables import TABLES, Tables, load_tables
from devkit.version_folder import find_version_dir

_MAX_LISTED = 200  # problems shown by Report.format()


def check_devkit_load(t: Tables) -> list[str]:
    """The official devkit must open the dataset (it asserts on, e.g., missing map files)."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            NuScenes(version=t.version_dir.name, dataroot=str(t.dataroot), verbose=False)
    except Exception as e:  # noqa: BLE001 — any failure of the devkit's loader is the finding
        return [
            f"{t.version_dir.name}/: nuscenes-devkit cannot load the dataset: {type(e).__name__}: {e}"
        ]
    return []


class Check(NamedTuple):
    """A named check and the tables it reads; it is skipped when one of them is broken."""

    name: str
    run: Callable[[Tables], list[str]]
    needs: frozenset[str] = frozenset()


_CAMERAS = frozenset({"sample_data", "calibrated_sensor", "sensor", "ego_pose"})
#: Every check, in report order. The file check runs separately (it reports progress).
CHECKS: tuple[Check, ...] = (
    Check("fields", records.check_fields),
    Check("unique tokens", records.check_unique_tokens),
    Check("references", records.check_references),
    Check("sample chains", records.check_sample_chains, frozenset({"scene", "sample"})),
    Check(
        "sample_data chains",
        records.check_sample_data_chains,
        frozenset({"scene", "sample", "sample_data", "calibrated_sensor", "sensor"}),
    ),
    Check(
        "annotation chains",
        records.check_annotation_chains,
        frozenset({"instance", "sample_annotation"}),
    ),
    Check("sample contents", records.check_sample_contents, _CAMERAS | {"sample"}),
    Check("values", records.check_values),
    Check("file names", records.check_paths),
    Check(
        "image annotations",
        records.check_image_annotations,
        frozenset(
            {"image_annotations", "sample_data", "sample_annotation", "instance", "category"}
        ),
    ),
    Check("splits", records.check_splits, frozenset({"scene"})),
    Check("projection", projection.check_projection, _CAMERAS | {"sample_annotation"}),
    Check("devkit load", check_devkit_load, frozenset(TABLES)),
)


@dataclass(frozen=True)
class Report:
    """Outcome of :func:`validate`: problem lines, record counts, checks skipped for a root cause."""

    dataroot: Path
    version: str
    problems: list[str]
    summary: dict[str, int]
    skipped: dict[str, list[str]] = field(default_factory=dict)  # check -> broken tables it needs
    layout: str = layouts.OURS

    @property
    def ok(self) -> bool:
        return not self.problems

    def format(self) -> str:
        """Human-readable report: a verdict line, the counts, then up to 200 problem lines."""
        verdict = "OK" if self.ok else f"{len(self.problems)} problem(s)"
        counts = ", ".join(f"{n} {name}" for name, n in self.summary.items())
        first = f"validate {self.dataroot} ({self.version}): {verdict} (layout {self.layout})"
        lines = [first, f"  {counts}"]
        lines += [f"  - {p}" for p in self.problems[:_MAX_LISTED]]
        if len(self.problems) > _MAX_LISTED:
            lines.append(f"  ... and {len(self.problems) - _MAX_LISTED} more")
        if self.skipped:
            skipped = "; ".join(f"{c} (needs {', '.join(t)})" for c, t in self.skipped.items())
            lines.append(f"  not checked until the broken tables are fixed: {skipped}")
        return "\n".join(lines)


def validate(
    dataroot: str | os.PathLike,
    version: str | None = None,
    progress: Progress | None = None,
    layout: str | None = None,
) -> Report:
    """Check the dataset under ``dataroot``; see :data:`CHECKS` and :func:`files.check_files`.

    :param version: the version folder; required when ``dataroot`` holds several.
    :param progress: called as ``progress(done, total)`` while the files are checked.
    :param layout: the dataset's layout (:mod:`devkit.layouts`); None: detected. It decides
        which extension files and sidecars are required, the split names and the pose frames.
    :raises DatasetError: ``dataroot`` is not a dataset at all (no version folder with tables),
        a layout that cannot be told, or a named one that the data contradict.
    """
    root = Path(dataroot)
    version_dir = find_version_dir(root, version)
    tables, problems = load_tables(root, version_dir)
    channels = {s.get("channel") for s in tables.records["sensor"]}
    tables.layout = layouts.resolve(
        version_dir, {c for c in channels if isinstance(c, str)}, layout
    )
    problems += tables.missing_files()
    skipped: dict[str, list[str]] = {}
    required = layouts.REQUIRED_FILES[tables.layout]
    not_in_layout = {n for n in tables.absent if f"{n}.json" not in required}
    for check in CHECKS:
        broken = sorted(check.needs & tables.broken)
        if broken and set(broken) <= not_in_layout:
            continue  # checks a table that this layout does not have
        if broken:
            skipped[check.name] = [f"{name}.json" for name in broken]
        else:
            problems += check.run(tables)
    problems += _file_problems(tables, progress)
    summary = {
        name: len(tables.records[name])
        for name in ("scene", "sample", "sample_data", "sample_annotation", "instance")
    }
    summary["files checked"] = len(files.file_jobs(tables))
    return Report(root, version_dir.name, problems, summary, skipped, tables.layout)


def _file_problems(t: Tables, progress: Progress | None) -> list[str]:
    """:func:`files.check_files`, less the absent sidecars that the layout does not require
    (:data:`devkit.layouts.REQUIRED_SIDECARS`): those are checked where they are there."""
    required = layouts.REQUIRED_SIDECARS[t.layout]
    optional = tuple(f"_{kind}.png" for kind in files.SIDECARS if kind not in required)
    absent = {
        job.name
        for job in files.file_jobs(t)
        if job.name.endswith(optional) and not (t.dataroot / job.name).exists()
    }
    problems = files.check_files(t, progress)
    return [p for p in problems if p.split(": ", 1)[0] not in absent]
