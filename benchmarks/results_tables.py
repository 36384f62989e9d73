"""docs/benchmark.md's result tables, generated from committed results (and checked against them).

A table in a Markdown file is a block between two marker comments naming the table and the
results directory it comes from (relative to the repository root)::

    <!-- generated:begin table3 from=docs/results/paper -->
    | Method | ... |
    <!-- generated:end table3 -->

The directory holds what one benchmark run wrote: ``results.json`` (``{"rows": [...]}``, typed
result rows as dicts: ``method``, ``variant``, ``budget``, ``rounds``, ``smoothing``,
``loc_noise_m``, ``paper_log2_bytes``, ``honest_bytes``, ``ap50``, ``ap70``, ``breakdowns``
(``by_town`` ...) and ``extras``, where a bootstrap interval of :mod:`devkit.uncertainty` is
``extras["ap50_low"]``, ``extras["ap50_high"]``), ``timings.json`` (step → seconds) and
``env.json`` (:func:`environment`). Tables are pure functions of those files (:data:`TABLES`),
so a block either equals its regeneration or is stale::

    python benchmarks/results_tables.py docs/benchmark.md           # rewrite every block
    python benchmarks/results_tables.py docs/benchmark.md --check   # exit 1 naming stale ones

``tests/test_results_tables.py`` runs the check on docs/benchmark.md. :func:`write_env` is what
the benchmark calls to record the commit, the versions and the machine beside its results.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import os
import platform
import re
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coperception_uavs.core import io

ROOT = Path(__file__).resolve().parents[1]
RESULTS, TIMINGS, ENV, CLAIMS = "results.json", "timings.json", "env.json", "claims.json"
#: Distributions whose versions env.json records.
PACKAGES = ("torch", "numpy", "mujoco", "nuscenes-devkit")
BLOCK = re.compile(
    r"<!-- generated:begin (?P<name>[\w-]+) from=(?P<source>\S+) -->\n"
    r"(?P<body>.*?)<!-- generated:end (?P=name) -->",
    re.DOTALL,
)
MARKER = re.compile(r"<!-- generated:(begin|end) ")
#: Method order of the paper's Table 3 (methods it does not list come after, by name).
TABLE3_ORDER = (
    "no_collab",
    "late_fusion",
    "when2com",
    "v2vnet",
    "v2xvit",
    "disconet",
    "where2comm",
    "early_fusion",
)


#: The test set the headline tables come from (the paper benchmark's discipline flights).
HEADLINE_TEST_SET = "discipline"


class TablesError(ValueError):
    """A block that cannot be generated (unknown table, missing results, broken markers)."""


# --------------------------------------------------------------------------- the machine
def _git(repo: Path, *args: str) -> str:
    done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else ""


def _cpu_model() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _gpu() -> str | None:
    import torch

    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else None


def environment(repo: Path = ROOT) -> dict[str, Any]:
    """The commit (and whether the work tree had changes), the versions of Python and of
    :data:`PACKAGES`, and the machine: cores usable and present, memory, CPU model, GPU."""
    versions = {"python": platform.python_version()}
    versions.update({name: importlib.metadata.version(name) for name in PACKAGES})
    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return {
        "commit": _git(repo, "rev-parse", "HEAD"),
        "dirty": bool(_git(repo, "status", "--porcelain", "--untracked-files=no")),
        "versions": versions,
        "machine": {
            "cores": len(os.sched_getaffinity(0)),
            "cores_present": os.cpu_count(),
            "memory_gib": round(memory / 2**30, 1),
            "cpu_model": _cpu_model(),
            "gpu": _gpu(),
            "system": f"{platform.system()} {platform.release()} {platform.machine()}",
        },
    }


def write_env(out_dir: str | Path, repo: Path = ROOT) -> Path:
    """``out_dir/env.json`` of :func:`environment` (atomically)."""
    path = Path(out_dir) / ENV
    io.write_text(path, json.dumps(environment(repo), indent=1) + "\n")
    return path


# --------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class Results:
    """One results directory's files, read once."""

    path: Path
    rows: list[dict[str, Any]]
    timings: dict[str, float]
    env: dict[str, Any]
    claims: list[dict[str, Any]]

    @classmethod
    def read(cls, path: Path) -> Results:
        missing = [n for n in (RESULTS, TIMINGS, ENV) if not (path / n).is_file()]
        if missing:
            raise TablesError(f"{path}: lacks {', '.join(missing)}")
        rows = json.loads((path / RESULTS).read_text())["rows"]
        claims = (
            json.loads((path / CLAIMS).read_text())["claims"] if (path / CLAIMS).is_file() else []
        )
        return cls(
            path, rows, *(json.loads((path / n).read_text()) for n in (TIMINGS, ENV)), claims
        )


def _percent(value: float | None) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{100 * value:.2f}"


def _interval(row: Mapping[str, Any], key: str) -> str:
    extras = row.get("extras") or {}
    if f"{key}_low" not in extras:
        return "–"
    return f"[{_percent(extras[f'{key}_low'])}, {_percent(extras[f'{key}_high'])}]"


def _headline(row: Mapping[str, Any]) -> bool:
    """A row of the headline test set (rows without a ``test_set`` name belong to it)."""
    return row.get("test_set", "") in ("", HEADLINE_TEST_SET)


def _table3_setting(row: Mapping[str, Any]) -> bool:
    """One round, no localisation noise, the Gaussian filter on (the paper's Table 3), on the
    headline test set."""
    return (
        row.get("rounds", 1) == 1
        and row.get("loc_noise_m", 0) == 0
        and row.get("smoothing", True)
        and _headline(row)
    )


def _log2(num_bytes: float | None) -> str:
    return "–" if not num_bytes else f"{math.log2(num_bytes):.2f}"


def _table(header: Sequence[str], align: str, lines: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    return "\n".join(out + ["| " + " | ".join(cells) + " |" for cells in lines]) + "\n"


def _method_rank(method: str) -> tuple[int, str]:
    return (TABLE3_ORDER.index(method) if method in TABLE3_ORDER else len(TABLE3_ORDER), method)


def table3(results: Results) -> str:
    """The paper's Table 3 setting (one round, no noise, filter on): one line per method,
    variant and budget, paper bytes (log2), honest bytes (log2), AP@0.5 with its interval."""
    chosen = [r for r in results.rows if _table3_setting(r)]
    return _rows_table(chosen)


def _rows_table(chosen: list[dict[str, Any]]) -> str:
    """One line per row: method, variant, run (seed), budget, rounds, bytes in both
    conventions (log2), AP@0.5 with its interval, AP@0.7."""
    chosen = sorted(
        chosen,
        key=lambda r: (
            _method_rank(r["method"]),
            r.get("variant") or "",
            r.get("run") or "",
            r.get("rounds", 1),
            r.get("paper_log2_bytes", 0),
        ),
    )
    lines = [
        [
            r["method"],
            r.get("variant") or "–",
            r.get("run") or "–",
            f"{r.get('budget', 1.0):g}",
            str(r.get("rounds", 1)),
            f"{r.get('paper_log2_bytes', 0.0):.2f}",
            _log2(r.get("honest_bytes")),
            _percent(r.get("ap50")),
            _interval(r, "ap50"),
            _percent(r.get("ap70")),
        ]
        for r in chosen
    ]
    header = (
        "method",
        "variant",
        "run",
        "budget",
        "rounds",
        "paper log2 bytes",
        "honest log2 bytes",
        "AP@0.5",
        "95 % CI",
        "AP@0.7",
    )
    return _table(header, ("---",) * 4 + ("---:",) * 6, lines)


def rounds(results: Results) -> str:
    """Where2comm with 2+ rounds (no noise, filter on), the zero-budget controls included."""
    chosen = [
        r
        for r in results.rows
        if r["method"] == "where2comm"
        and r.get("rounds", 1) > 1
        and r.get("loc_noise_m", 0) == 0
        and not r.get("variant")
        and _headline(r)
    ]
    return _rows_table(chosen)


def dynamic(results: Results) -> str:
    """Every row of the dynamic-formation test set (reported apart from the headline)."""
    return _rows_table([r for r in results.rows if r.get("test_set") == "dynamic"])


def claims(results: Results) -> str:
    """The decided claims and targets of claims.json (AP differences in points)."""

    def number(value: float | None, share: bool) -> str:
        if value is None:
            return "n/a"
        return f"{value:.2f}" if share else f"{100 * value:+.2f}"

    lines = []
    for c in results.claims:
        share = "ceiling" in c["statement"]
        interval = (
            "–" if c["low"] is None else f"[{number(c['low'], share)}, {number(c['high'], share)}]"
        )
        lines.append([c["statement"], c["decision"], number(c["estimate"], share), interval])
    return _table(
        ("claim", "decision", "estimate", "95 % CI"), ("---", "---", "---:", "---"), lines
    )


def timings(results: Results) -> str:
    """Seconds per step of the run, in the order it ran them."""
    lines = [[step, f"{seconds:.0f}"] for step, seconds in results.timings.items()]
    return _table(("step", "seconds"), ("---", "---:"), lines)


def env(results: Results) -> str:
    """The commit, the versions and the machine of the run."""
    e = results.env
    pairs = [("commit", e["commit"] + (" (work tree changed)" if e.get("dirty") else ""))]
    pairs += list(e["versions"].items()) + [(k, str(v)) for k, v in e["machine"].items()]
    return _table(("", ""), ("---", "---"), [[k, v] for k, v in pairs])


def by_group(group: str) -> Callable[[Results], str]:
    """AP@0.5 per value of a breakdown (``by_town`` ...) at full budget, one round, no noise."""

    def table(results: Results) -> str:
        full = [
            r
            for r in results.rows
            if _table3_setting(r)
            and r.get("budget", 1.0) == 1.0
            and not r.get("variant")
            and r.get("run", "") in ("", "seed0")
        ]
        full.sort(key=lambda r: _method_rank(r["method"]))
        groups = [(r.get("breakdowns") or {}).get(group, {}) for r in full]
        keys = sorted({k for g in groups for k in g})
        lines = [[k] + [_percent(g.get(k, {}).get("ap50")) for g in groups] for k in keys]
        return _table(
            (group.removeprefix("by_"), *(r["method"] for r in full)),
            ("---",) + ("---:",) * len(full),
            lines,
        )

    return table


TABLES: dict[str, Callable[[Results], str]] = {
    "table3": table3,
    "rounds": rounds,
    "dynamic": dynamic,
    "claims": claims,
    "timings": timings,
    "env": env,
    **{g: by_group(g) for g in ("by_town", "by_altitude", "by_formation", "by_visibility")},
}


# --------------------------------------------------------------------------- blocks
def _blocks(text: str) -> list[re.Match[str]]:
    blocks = list(BLOCK.finditer(text))
    if len(MARKER.findall(text)) != 2 * len(blocks):
        raise TablesError("unbalanced or malformed generated:begin/end markers")
    return blocks


def render_block(name: str, source: str, root: Path) -> str:
    """The whole block (markers included) of table ``name`` from results ``source``."""
    if name not in TABLES:
        raise TablesError(f"unknown table {name!r}; known: {', '.join(TABLES)}")
    body = TABLES[name](Results.read(root / source))
    return f"<!-- generated:begin {name} from={source} -->\n{body}<!-- generated:end {name} -->"


def regenerate(text: str, root: Path = ROOT) -> str:
    """``text`` with every generated block rewritten from its results; the rest untouched."""
    _blocks(text)
    return BLOCK.sub(lambda m: render_block(m["name"], m["source"], root), text)


def stale_blocks(text: str, root: Path = ROOT) -> list[str]:
    """``NAME from=DIR`` of every block that differs from its regeneration."""
    return [
        f"{m['name']} from={m['source']}"
        for m in _blocks(text)
        if m[0] != render_block(m["name"], m["source"], root)
    ]


def sources(text: str) -> set[str]:
    """The results directories the blocks of ``text`` name."""
    return {m["source"] for m in _blocks(text)}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("markdown", type=Path, help="file with generated blocks")
    parser.add_argument("--check", action="store_true", help="exit 1 if a block is stale")
    parser.add_argument("--root", type=Path, default=ROOT, help="where from=DIR is relative to")
    args = parser.parse_args(argv)
    text = args.markdown.read_text()
    try:
        if args.check:
            stale = stale_blocks(text, args.root)
            for block in stale:
                print(f"{args.markdown}: stale block {block}", file=sys.stderr)
            return 1 if stale else 0
        io.write_text(args.markdown, regenerate(text, args.root))
    except TablesError as e:
        print(f"{args.markdown}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
