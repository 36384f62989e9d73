"""Where the tables of a dataset are: its version folder (``DATAROOT/v1.0-<name>``)."""

from __future__ import annotations

import os
from pathlib import Path

from coperception_uavs.core.errors import DatasetError
from coperception_uavs.core.schema import NUSCENES_TABLES


def find_version_dir(dataroot: str | os.PathLike, version: str | None = None) -> Path:
    """The folder ``DATAROOT/<version>`` holding the tables; the only one if ``version`` is None.

    :raises DatasetError: ``dataroot`` is not a dataset, or holds several versions and none is named.
    """
    root = Path(dataroot)
    if not root.is_dir():
        raise DatasetError(f"not a dataset: {root} is not a directory")
    if version is not None:
        if not _holds_tables(root / version):
            raise DatasetError(f"not a dataset: {root / version} holds no nuScenes table")
        return root / version
    found = sorted(p for p in root.iterdir() if p.is_dir() and _holds_tables(p))
    if not found:
        raise DatasetError(f"not a dataset: no version folder with nuScenes tables under {root}")
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise DatasetError(
            f"{root} holds several versions ({names}); choose one with --version (or version=)"
        )
    return found[0]


def _holds_tables(folder: Path) -> bool:
    return folder.is_dir() and any(
        (folder / f"{t}.json").is_file() for t in (*NUSCENES_TABLES, "splits")
    )
