"""The docs read as a product. No heading of a page in docs/ names a commit or a stage of the
work (a commit goes beside the figure it produced). No file cites a document the repository lacks: every Markdown file that a .py or .md file
names by its path (``docs/model.md``, ``../README.md``), by an upper-case name (``README.md``)
or through a Markdown link exists (the bare lower-case names of files a command writes, such as
``report.md``, are outputs, not citations)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: A path ending in the Markdown suffix, with or without folders.
MD_PATH = re.compile(r"(?<![\w/.$-])((?:\.{1,2}/)?[\w./-]*\w\.md)\b")
#: The target of a Markdown link: ``[text](target.md)`` or ``[text](target.md#section)``.
MD_LINK = re.compile(r"\]\(([^)#\s]+\.md)(?:#[^)]*)?\)")
#: A commit (7 to 40 hex digits, a digit among them) or a stage of the work, in a heading.
COMMIT_OR_STAGE = re.compile(
    r"\b(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b|\b(session|stage|stop|issue)s?\b", re.IGNORECASE
)


def tracked_sources(root: Path) -> list[Path]:
    """The .py and .md files git tracks or would track under ``root``."""
    listed = subprocess.run(
        ["git", "-C", str(root), "ls-files", "-co", "--exclude-standard", "*.py", "*.md"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return [root / name for name in listed if (root / name).is_file()]


def citations(text: str, top_dirs: set[str], markdown: bool) -> set[str]:
    """The documents ``text`` cites: paths whose first step is a top-level directory of the
    repository or ``.``/``..``, upper-case bare names and, in Markdown, every link target."""
    found = set()
    for ref in MD_PATH.findall(text):
        first = ref.split("/")[0]
        if ("/" in ref and (first in top_dirs or first in (".", ".."))) or (
            "/" not in ref and ref[0].isupper()
        ):
            found.add(ref)
    if markdown:
        found |= {link for link in MD_LINK.findall(text) if "://" not in link}
    return found


def missing_citations(root: Path) -> list[str]:
    """``FILE: REF`` of every cited document that exists neither from the root nor from the
    citing file's folder."""
    top_dirs = {p.name for p in root.iterdir() if p.is_dir()}
    missing = []
    for path in tracked_sources(root):
        for ref in sorted(citations(path.read_text(), top_dirs, path.suffix == ".md")):
            if not ((root / ref).is_file() or (path.parent / ref).is_file()):
                missing.append(f"{path.relative_to(root).as_posix()}: {ref}")
    return missing


#: The suffix, kept apart so that this file cites none of the documents its cases make up.
MD = ".md"


def test_citations_are_found() -> None:
    text = f"see docs/model{MD}, DESIGN{MD} and [a](x{MD}#y); writes report{MD} to out/report{MD}"
    cited = {f"docs/model{MD}", f"DESIGN{MD}"}
    assert citations(text, {"docs"}, markdown=True) == cited | {f"x{MD}"}
    assert citations(text, {"docs"}, markdown=False) == cited
    assert citations(f"../README{MD} ./a{MD}", set(), markdown=False) == {
        f"../README{MD}",
        f"./a{MD}",
    }


def test_a_missing_document_is_reported(tmp_path: Path) -> None:
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / f"here{MD}").write_text(f"[there](there{MD}), docs/here{MD}\n")
    (tmp_path / "code.py").write_text(f'"""Frames (DESIGN{MD}); docs/here{MD}."""\n')
    assert missing_citations(tmp_path) == [f"code.py: DESIGN{MD}", f"docs/here{MD}: there{MD}"]


def test_every_cited_document_exists() -> None:
    assert missing_citations(ROOT) == []


def headings_naming_commits(text: str) -> list[str]:
    """The Markdown headings of ``text`` (outside code blocks) that name a commit or a stage."""
    found, fenced = [], False
    for line in text.splitlines():
        fenced ^= line.startswith("```")
        if not fenced and line.startswith("#") and COMMIT_OR_STAGE.search(line):
            found.append(line)
    return found


def test_headings_naming_commits_are_found() -> None:
    text = "# Benchmarks\n## Timings at 8dba3e4\n```\n# a comment\n```\n### Fifth session\n## 2026"
    assert headings_naming_commits(text) == ["## Timings at 8dba3e4", "### Fifth session"]


def test_no_heading_in_docs_names_a_commit_or_a_stage() -> None:
    named = {p.name: headings_naming_commits(p.read_text()) for p in (ROOT / "docs").glob("*.md")}
    assert {page: headings for page, headings in named.items() if headings} == {}
