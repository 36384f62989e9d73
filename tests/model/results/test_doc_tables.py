"""model.results.doc_tables: docs/benchmark.md's tables agree with the results they name."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from model.results import doc_tables as dt
from tests.result_rows import result_row

ROOT = Path(__file__).resolve().parents[3]


def _row(method: str, **values) -> dict:
    """A results.json row of ``method``: ``values`` over a full-budget one-round row of nothing
    sent (:func:`tests.result_rows.result_row`)."""
    return result_row(method, **values).to_dict()


ROWS = [
    _row(
        "where2comm",
        budget=0.01,
        paper_log2_bytes=18.85,
        honest_bytes=2**19.6,
        ap50=0.3777,
        ap70=0.0951,
        extras={"ap50_low": 0.351, "ap50_high": 0.4012},
        breakdowns={"by_town": {"downtown": {"ap50": 0.58}}},
    ),
    _row(
        "no_collab",
        ap50=0.3627,
        ap70=0.0836,
        breakdowns={"by_town": {"downtown": {"ap50": 0.5316}, "suburb": {"ap50": 0.6957}}},
    ),
    _row(
        "where2comm",
        rounds=2,
        paper_log2_bytes=25.0,
        honest_bytes=2**25.5,
        ap50=0.99,
        ap70=0.9,
    ),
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
    (results / dt.RESULTS).write_text(json.dumps({"rows": ROWS}))
    (results / dt.TIMINGS).write_text(json.dumps({"generate": 327.4, "train": 1399.0}))
    (results / dt.ENV).write_text(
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
    text = (ROOT / "docs" / "benchmark.md").read_text()
    assert dt.stale_blocks(text, ROOT) == []
    committed = {
        p.parent.relative_to(ROOT).as_posix()
        for p in (ROOT / "docs" / "results").glob(f"**/{dt.RESULTS}")
    }
    assert committed <= dt.sources(text), "committed results that no table of benchmark.md shows"
    readme = (ROOT / "README.md").read_text()
    assert "<!-- generated:begin summary from=docs/results/paper -->" in readme
    assert dt.stale_blocks(readme, ROOT) == []


def test_the_summary_shows_each_method_once_with_its_blind_ego_ap_and_recall() -> None:
    """One line per method at its full map (first seed, Table 3 setting), the budgeted ones at
    1/100 too; the blind-ego AP comes from the same checkpoint's blind row."""
    extras = {"ap50_low": 0.1, "ap50_high": 0.3, "recall_neighbour_only": 0.125}
    rows = [
        result_row("where2comm", run="seed0", log2=25.0, ap50=0.2, extras=extras),
        result_row("where2comm", run="seed0", log2=19.0, budget=0.01, ap50=0.15),
        result_row("where2comm", run="seed0", log2=21.0, budget=0.1),  # not a summary budget
        result_row("where2comm", run="seed1", log2=25.0, ap50=0.9),  # the second seed
        result_row("where2comm", run="seed0", log2=26.0, rounds=2),  # not the Table 3 setting
        result_row("where2comm", run="seed0", log2=25.0, ap50=0.05, blind_ego=True),
        result_row("no_collab", run="seed0", ap50=0.1, ap70=0.02),
        result_row("late_fusion", log2=15.0, ap50=0.12, test_set="dynamic"),  # not the headline
    ]
    lines = dt.summary(dt.Results(Path("."), rows, {}, {}, [])).splitlines()
    assert lines[2:] == [
        "| No Collaboration | – | 10.00 | – | 2.00 | – | – | – |",
        "| Where2comm | 0.01 | 15.00 | – | 12.50 | – | – | 19.00 |",
        "| Where2comm | 1 | 20.00 | [10.00, 30.00] | 12.50 | 5.00 | 12.50 | 25.00 |",
    ]


def test_stale_blocks_are_found_and_regenerated_in_place(repo: Path) -> None:
    text = (repo / "bench.md").read_text()
    assert dt.stale_blocks(text, repo) == [
        "table3 from=docs/results/run1",
        "timings from=docs/results/run1",
    ]
    fresh = dt.regenerate(text, repo)
    assert dt.stale_blocks(fresh, repo) == []
    assert dt.regenerate(fresh, repo) == fresh
    assert EXPECTED_TABLE3 in fresh  # the 2-round row is not of the Table 3 setting
    assert "| generate | 327 |\n| train | 1399 |\n" in fresh
    assert fresh.startswith("# Bench\n\nProse stays.\n\n") and "\n\nMore prose.\n\n" in fresh
    # a number changed in the results makes the committed table stale
    rows = json.loads((repo / "docs/results/run1" / dt.RESULTS).read_text())
    rows["rows"][1]["ap50"] = 0.3628
    (repo / "docs/results/run1" / dt.RESULTS).write_text(json.dumps(rows))
    assert dt.stale_blocks(fresh, repo) == ["table3 from=docs/results/run1"]


def test_rounds_dynamic_and_claims_tables(repo: Path) -> None:
    results_dir = repo / "docs/results/run1"
    rows = json.loads((results_dir / dt.RESULTS).read_text())["rows"]
    rows.append(dict(rows[1], test_set="dynamic", ap50=0.25))
    (results_dir / dt.RESULTS).write_text(json.dumps({"rows": rows}))
    (results_dir / dt.CLAIMS).write_text(
        json.dumps(
            {
                "claims": [
                    {
                        "statement": "gain",
                        "decision": "holds",
                        "estimate": 0.05,
                        "low": 0.01,
                        "high": 0.09,
                        "evidence": "a − b",
                    },
                    {
                        "statement": "share of the ceiling",
                        "decision": "not established",
                        "estimate": 0.5,
                        "low": None,
                        "high": None,
                        "evidence": "of the gain (a share, not AP)",
                    },
                ]
            }
        )
    )
    results = dt.Results.read(results_dir)
    assert dt.rounds(results).splitlines()[2].startswith("| where2comm | – | – | 1 | 2 | 25.00 |")
    dynamic = dt.dynamic(results).splitlines()
    assert len(dynamic) == 3 and "| 25.00 |" in dynamic[2]
    assert "36.27" in dt.table3(results) and "25.00" not in dt.table3(results)
    assert dt.TABLES["claims"](results).splitlines()[2:] == [
        "| gain | holds | +5.00 | [+1.00, +9.00] |",
        "| share of the ceiling | not established | 0.50 | – |",
    ]


def test_breakdown_and_environment_tables(repo: Path) -> None:
    results = dt.Results.read(repo / "docs/results/run1")
    assert dt.TABLES["by_town"](results) == (
        "| town | no_collab |\n|---|---:|\n| downtown | 53.16 |\n| suburb | 69.57 |\n"
    )
    assert "| commit | abc123 |\n| python | 3.11.2 |\n| cores | 2 |\n" in dt.TABLES["env"](results)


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
    with pytest.raises(dt.TablesError, match=message):
        dt.stale_blocks(block, repo)


def test_swarm_and_latency_tables() -> None:
    """The swarm table orders by N as a number (10 after 5); the latency table names each run
    of a method that has several, and leaves out every other test set."""

    def row(method: str, **values) -> dt.ResultRow:
        extras = {"ap50_low": 0.1, "ap50_high": 0.3, "edges": 20.0}
        extras |= {"recall_neighbour_only": 0.5, "neighbour_only_share": 0.25}
        return result_row(method, ap50=0.2, num_frames=40, extras=extras, **values)

    rows = [
        row("where2comm", test_set="N=10", honest_bytes=2.0**27),
        row("no_collab", test_set="N=5"),
        row("where2comm", test_set="latency", run="fresh", latency_ms=400.0),
        row("where2comm", test_set="latency", run="latency-robust", latency_ms=0.0),
        row("no_collab", test_set="latency", run="benchmark", latency_ms=100.0),
        row("no_collab", test_set="discipline"),
    ]
    results = dt.Results(Path("."), rows, {}, {}, [])
    swarm = dt.swarm(results).splitlines()
    assert swarm[2].startswith("| 5 | No Collaboration | – | – | 20.00 | [10.00, 30.00] | – |")
    assert swarm[3].startswith("| 10 | Where2comm | 1 | top-k | 20.00 | [10.00, 30.00] | 27.00 |")
    assert swarm[3].endswith("| 50.00 | 25.00 | 40 |") and len(swarm) == 4
    latency = dt.latency(results).splitlines()
    assert [line.split(" | ")[:2] for line in latency[2:]] == [
        ["| No Collaboration", "100"],
        ["| Where2comm (fresh)", "400"],
        ["| Where2comm (latency-robust)", "0"],
    ]
