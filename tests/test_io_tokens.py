"""Atomic writes and deterministic tokens."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from coperception_uavs.core import io
from coperception_uavs.core.tokens import make_token


def test_atomic_write_leaves_nothing_under_the_final_name_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "table.json"
    with pytest.raises(RuntimeError), io.atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed mid-write")
    assert not target.exists()
    assert list(target.parent.iterdir()) == []


def test_atomic_write_replaces_and_is_readable_by_others(tmp_path: Path) -> None:
    target = tmp_path / "a.json"
    io.write_json(target, {"b": 1})
    io.write_json(target, {"b": 2})
    assert io.read_json(target) == {"b": 2}
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


def test_remove_partials(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / f".img.jpg.abc{io.TMP_SUFFIX}").write_bytes(b"")
    (tmp_path / "x" / "img.jpg").write_bytes(b"")
    assert io.remove_partials(tmp_path) == 1
    assert [p.name for p in (tmp_path / "x").iterdir()] == ["img.jpg"]


def test_tokens_are_deterministic_32_hex_and_distinct() -> None:
    a = make_token(0, "sample", 3, 1)
    assert a == make_token(0, "sample", 3, 1)
    assert len(a) == 32 and int(a, 16) >= 0
    others = {
        make_token(1, "sample", 3, 1),
        make_token(0, "scene", 3, 1),
        make_token(0, "sample", 31),
    }
    assert a not in others and len(others) == 3
