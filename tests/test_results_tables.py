"""benchmarks/results_tables.py: docs/benchmark.md's tables agree with the results they name."""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import results_tables as rt

ROWS = [
    {
        "method": "where2comm",
        "variant": "",
        "budget": 0.01,
        "rounds": 1,
        "smoothing": True,
        "loc_noise_m": 0.0,
        "paper_log2_bytes": 18.85,
        "honest_bytes": 2**19.6,
        "ap50": 0.3777,
        "ap70": 0.0951,
        "extras": {"ap50_low": 0.351, "ap50_high": 0.4012},
        "breakdowns": {"by_town": {"downtown": {"ap50": 0.58}}},
    },
    {
        "method": "no_collab",
        "variant": "",
        "budget": 1.0,
        "rounds": 1,
        "smoothing": True,
        "loc_noise_m": 0.0,
        "paper_log2_bytes": 0.0,
        "honest_bytes": 0.0,
        "ap50": 0.3627,
        "ap70": 0.0836,
        "extras": {},
        "breakdowns": {"by_town": {"downtown": {"ap50": 0.5316}, "suburb": {"ap50": 0.6957}}},
    },
    {
        "method": "where2comm",
        "variant": "",
        "budget": 1.0,
        "rounds": 2,
        "smoothing": True,
        "loc_noise_m": 0.0,
        "paper_log2_bytes": 25.0,
        "honest_bytes": 2**25.5,
        "ap50": 0.99,
        "ap70": 0.9,
    },
]
EXPECTED_TABLE3 = """\
| method | variant | run | budget | rounds | paper log2 bytes | honest log2 bytes | AP@0.5 | 95 % CI | AP@0.7 |
|---|---|---|---|---:|---:|---:|---:|---:|---:|
| no_collab | – | – | 1 | 1 | 0.00 | – | 36.27 | – | 8.36 |
| where2comm | – | – | 0.01 | 1 | 18.85 | 19.60 | 37.77 | [35.10, 40.12] | 9.51 |
"""


@pytest.fixture()
def repo(tmp_path: Path) -> Path:
    """A repository root with one results directory and a Markdown file of two blocks."""
    results = tmp_path / "docs" / "results" / "run1"
    results.mkdir(parents=True)
    (results / rt.RESULTS).write_text(json.dumps({"rows": ROWS}))
    (results / rt.TIMINGS).write_text(json.dumps({"generate": 327.4, "train": 1399.0}))
    (results / rt.ENV).write_text(
        json.dumps(
            {
                "commit": "abc123",
                "dirty": False,
                "versions": {"python": "3.11.2"},
                "machine": {"cores": 2},
            }
        )
    )
    (tmp_path / "bench.md").write_text(
        "# Bench\n\nProse stays.\n\n"
        "<!-- generated:begin table3 from=docs/results/run1 -->\n| stale |\n"
        "<!-- generated:end table3 -->\n\nMore prose.\n\n"
        "<!-- generated:begin timings from=docs/results/run1 -->\n"
        "<!-- generated:end timings -->\n"
    )
    return tmp_path


def test_the_docs_tables_agree_with_the_committed_results() -> None:
    text = (rt.ROOT / "docs" / "benchmark.md").read_text()
    assert rt.stale_blocks(text) == []
    committed = {
        p.parent.relative_to(rt.ROOT).as_posix()
        for p in (rt.ROOT / "docs" / "results").glob(f"**/{rt.RESULTS}")
    }
    assert committed <= rt.sources(text), "committed results that no table of benchmark.md shows"


def test_stale_blocks_are_found_and_regenerated_in_place(repo: Path) -> None:
    text = (repo / "bench.md").read_text()
    assert rt.stale_blocks(text, repo) == [
        "table3 from=docs/results/run1",
        "timings from=docs/results/run1",
    ]
    fresh = rt.regenerate(text, repo)
    assert rt.stale_blocks(fresh, repo) == []
    assert rt.regenerate(fresh, repo) == fresh
    assert EXPECTED_TABLE3 in fresh  # the 2-round row is not of the Table 3 setting
    assert "| generate | 327 |\n| train | 1399 |\n" in fresh
    assert fresh.startswith("# Bench\n\nProse stays.\n\n") and "\n\nMore prose.\n\n" in fresh
    # a number changed in the results makes the committed table stale
    rows = json.loads((repo / "docs/results/run1" / rt.RESULTS).read_text())
    rows["rows"][1]["ap50"] = 0.3628
    (repo / "docs/results/run1" / rt.RESULTS).write_text(json.dumps(rows))
    assert rt.stale_blocks(fresh, repo) == ["table3 from=docs/results/run1"]


def test_rounds_dynamic_and_claims_tables(repo: Path) -> None:
    results_dir = repo / "docs/results/run1"
    rows = json.loads((results_dir / rt.RESULTS).read_text())["rows"]
    rows.append(dict(rows[1], test_set="dynamic", ap50=0.25))
    (results_dir / rt.RESULTS).write_text(json.dumps({"rows": rows}))
    (results_dir / rt.CLAIMS).write_text(
        json.dumps(
            {
                "claims": [
                    {
                        "statement": "gain",
                        "decision": "holds",
                        "estimate": 0.05,
                        "low": 0.01,
                        "high": 0.09,
                    },
                    {
                        "statement": "share of the ceiling",
                        "decision": "not established",
                        "estimate": 0.5,
                        "low": None,
                        "high": None,
                    },
                ]
            }
        )
    )
    results = rt.Results.read(results_dir)
    assert rt.rounds(results).splitlines()[2].startswith("| where2comm | – | – | 1 | 2 | 25.00 |")
    dynamic = rt.dynamic(results).splitlines()
    assert len(dynamic) == 3 and "| 25.00 |" in dynamic[2]
    assert "36.27" in rt.table3(results) and "25.00" not in rt.table3(results)
    assert rt.claims(results).splitlines()[2:] == [
        "| gain | holds | +5.00 | [+1.00, +9.00] |",
        "| share of the ceiling | not established | 0.50 | – |",
    ]


def test_breakdown_and_environment_tables(repo: Path) -> None:
    results = rt.Results.read(repo / "docs/results/run1")
    assert rt.TABLES["by_town"](results) == (
        "| town | no_collab |\n|---|---:|\n| downtown | 53.16 |\n| suburb | 69.57 |\n"
    )
    assert "| commit | abc123 |\n| python | 3.11.2 |\n| cores | 2 |\n" in rt.env(results)


@pytest.mark.parametrize(
    "block, message",
    [
        (
            "<!-- generated:begin nosuch from=docs/results/run1 -->\n<!-- generated:end nosuch -->",
            "unknown table",
        ),
        (
            "<!-- generated:begin table3 from=docs/results/none -->\n<!-- generated:end table3 -->",
            "lacks results.json",
        ),
        ("<!-- generated:begin table3 from=docs/results/run1 -->\nno end\n", "unbalanced"),
    ],
)
def test_broken_blocks_are_errors(repo: Path, block: str, message: str) -> None:
    with pytest.raises(rt.TablesError, match=message):
        rt.stale_blocks(block, repo)


def test_the_command_rewrites_then_checks(repo: Path) -> None:
    command = [
        sys.executable,
        str(rt.ROOT / "benchmarks" / "results_tables.py"),
        str(repo / "bench.md"),
        "--root",
        str(repo),
    ]
    env = {**os.environ, "PYTHONPATH": str(rt.ROOT)}
    check = subprocess.run([*command, "--check"], capture_output=True, text=True, env=env)
    assert check.returncode == 1 and "stale block table3" in check.stderr
    assert subprocess.run(command, env=env).returncode == 0
    assert subprocess.run([*command, "--check"], env=env).returncode == 0


def test_environment_names_the_commit_versions_and_machine(tmp_path: Path) -> None:
    path = rt.write_env(tmp_path)
    env = json.loads(path.read_text())
    head = subprocess.run(
        ["git", "-C", str(rt.ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert env["commit"] == head
    assert env["versions"]["python"] == platform.python_version()
    for name in rt.PACKAGES:
        assert env["versions"][name] == importlib.metadata.version(name)
    machine = env["machine"]
    assert machine["cores"] == len(os.sched_getaffinity(0)) and machine["cores_present"] >= 1
    assert machine["memory_gib"] > 0 and machine["cpu_model"]
