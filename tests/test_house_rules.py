"""House rules that no linter enforces (docs/architecture.md, "Conventions"): every Python file
is as `ruff format` writes it, with no marker that exempts lines from it, and at most 500 lines
long after formatting."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 500


def _python_files() -> list[Path]:
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "*.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return [ROOT / name for name in listed if (ROOT / name).is_file()]


def test_no_file_is_longer_than_the_limit() -> None:
    long = {
        str(p.relative_to(ROOT)): n
        for p in _python_files()
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES
    }
    assert long == {}


def test_no_line_is_exempt_from_the_formatter() -> None:
    markers = ("# fmt: " + "skip", "# fmt: " + "off")
    exempt = [
        str(p.relative_to(ROOT))
        for p in _python_files()
        if any(m in p.read_text(encoding="utf-8") for m in markers)
    ]
    assert exempt == []
