"""The one check of an output path, run by every command before any work.

A command's ``--out`` is a folder (or, for ``view``, a file) that may not exist yet: the check
finds the nearest part of it that does, and refuses, in one line, a path that lies under a file,
a folder given where a file is wanted (and the reverse), a file that exists (unless ``--force``),
and a place this process cannot write, found by creating and removing an empty file there, so
that a read-only folder is named at once rather than by a failed write of an internal file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from coperception_uavs.core.errors import UserError


def check_output_folder(path: Path, option: str = "--out") -> None:
    """Refuse ``path`` as the folder a command writes into, unless it is one or can become one.

    :raises UserError: one line naming ``option`` and the path.
    """
    if path.exists() and not path.is_dir():
        raise UserError(f"{option} {path} is a file; name a folder")
    _check_writable(path, option)


def check_output_file(path: Path, force: bool, option: str = "--out") -> None:
    """Refuse ``path`` as the file a command writes, unless it can be written: an existing one
    only with ``force``.

    :raises UserError: one line naming ``option`` and the path.
    """
    if path.is_dir():
        raise UserError(f"{option} {path} is a folder; name a file")
    if path.exists() and not force:
        raise UserError(f"{option} {path} exists; pass --force to overwrite it")
    _check_writable(path.parent, option, shown=path)


def _check_writable(folder: Path, option: str, shown: Path | None = None) -> None:
    """``folder`` exists, or can be made, and this process can create files in it."""
    shown = folder if shown is None else shown
    existing = folder.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UserError(f"{option} {shown}: cannot make it, {existing} is a file")
    try:
        fd, probe = tempfile.mkstemp(prefix=".cpuav-write-check.", dir=existing)
    except OSError as e:
        raise UserError(f"{option} {shown}: cannot write in {existing} ({e.strerror})") from None
    os.close(fd)
    os.unlink(probe)
