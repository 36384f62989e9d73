"""Atomic file writes: nothing half-written is ever left under a final name."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from coperception_uavs.core.errors import DiskFullError

TMP_SUFFIX = ".partial"
#: errno values meaning "no room": a full disk or an exhausted quota.
_NO_SPACE = frozenset({errno.ENOSPC, errno.EDQUOT})


def _default_mode() -> int:
    """0o666 under the process umask: what ``open()`` would have given (mkstemp gives 0o600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_MODE = _default_mode()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success.

    The temporary file is removed whatever happens. A full disk, met anywhere from creating it to
    renaming it (the caller's writes included), raises :class:`DiskFullError` naming ``path``.
    """
    final = Path(path)
    tmp_path: Path | None = None
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=TMP_SUFFIX, dir=final.parent)
        os.close(fd)
        tmp_path = Path(tmp)
        yield tmp_path
        os.chmod(tmp_path, _MODE)
        os.replace(tmp_path, final)
    except OSError as e:
        if e.errno in _NO_SPACE:
            raise DiskFullError(f"disk full: no space left to write {final}") from e
        raise
    finally:
        if tmp_path is not None and tmp_path.exists():
            tmp_path.unlink()


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def dumps_json(obj: Any) -> str:
    """Canonical JSON (stable key order from the objects, fixed indent) for byte-identical output."""
    return json.dumps(obj, indent=1, ensure_ascii=False, allow_nan=False) + "\n"


def write_json(path: str | os.PathLike, obj: Any) -> None:
    write_text(path, dumps_json(obj))


def read_json(path: str | os.PathLike) -> Any:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def remove_partials(root: str | os.PathLike) -> int:
    """Delete leftovers of interrupted atomic writes under ``root``; return how many."""
    count = 0
    for p in Path(root).rglob(f"*{TMP_SUFFIX}"):
        p.unlink()
        count += 1
    return count
