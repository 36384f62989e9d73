"""The tables docs embed, generated from committed results (and checked against them).

A table in a Markdown file is a block between two marker comments naming the table and the
results directory it comes from (relative to a root, the repository's)::

    <!-- generated:begin table3 from=docs/results/paper -->
    | method | ... |
    <!-- generated:end table3 -->

The directory holds what one benchmark run wrote: ``results.json`` (the rows,
:mod:`model.results.outputs`), ``timings.json`` (step → seconds), ``env.json`` (the commit, the
versions and the machine) and, where the run decided claims, ``claims.json``
(:mod:`model.results.claims`). Tables are pure functions of those files (:data:`TABLES`), so a
block either equals its regeneration or is stale (``python -m benchmarks.results_tables``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from model.results.claims import claims_table
from model.results.evidence import CLAIMS, Claim, read_claims
from model.results.rows import (
    RESULTS,
    ResultRow,
    first_seed,
    full_budget_rows,
    headline,
    naming,
    ordered,
    read_results,
    row_order,
    sighted_rows,
    table3_rows,
    table3_setting,
)
from model.results.tables import (
    AP50,
    AP50_CI,
    AP70,
    BUDGET,
    DOC_COLUMNS,
    HONEST_LOG2,
    SELECTION,
    Column,
    breakdown_table,
    env_table,
    percent,
    rows_table,
    timings_table,
)

TIMINGS, ENV = "timings.json", "env.json"
BLOCK = re.compile(
    r"<!-- generated:begin (?P<name>[\w-]+) from=(?P<source>\S+) -->\n"
    r"(?P<body>.*?)<!-- generated:end (?P=name) -->",
    re.DOTALL,
)
MARKER = re.compile(r"<!-- generated:(begin|end) ")


class TablesError(ValueError):
    """A block that cannot be generated (unknown table, missing results, broken markers)."""


@dataclass(frozen=True)
class Results:
    """One results directory's files, read once."""

    path: Path
    rows: list[ResultRow]
    timings: dict[str, float]
    env: dict[str, Any]
    claims: list[Claim]

    @classmethod
    def read(cls, path: Path) -> Results:
        missing = [n for n in (RESULTS, TIMINGS, ENV) if not (path / n).is_file()]
        if missing:
            raise TablesError(f"{path}: lacks {', '.join(missing)}")
        claims = read_claims(path / CLAIMS) if (path / CLAIMS).is_file() else []
        return cls(
            path,
            read_results(path / RESULTS),
            json.loads((path / TIMINGS).read_text()),
            json.loads((path / ENV).read_text()),
            claims,
        )


def table3(results: Results) -> str:
    """The paper's Table 3 setting (one round, no noise, filter on), ablation variants
    included: one line per method, variant, run and budget."""
    chosen = (r for r in results.rows if table3_setting(r) and not r.blind_ego)
    return rows_table(DOC_COLUMNS, ordered(chosen, by_noise=False))


def blind(results: Results) -> str:
    """Every row scored with each ego's own cameras dropped (full map, one round)."""
    chosen = (r for r in results.rows if r.blind_ego and headline(r))
    return rows_table(DOC_COLUMNS, ordered(chosen, by_noise=False))


def rounds(results: Results) -> str:
    """Where2comm with 2+ rounds (no noise, filter on), the zero-budget controls included."""
    chosen = [
        r
        for r in results.rows
        if r.method == "where2comm"
        and r.rounds > 1
        and r.loc_noise_m == 0
        and not r.variant
        and not r.blind_ego
        and headline(r)
    ]
    return rows_table(DOC_COLUMNS, ordered(chosen, by_noise=False))


def dynamic(results: Results) -> str:
    """Every row of the dynamic-formation test set (reported apart from the headline)."""
    return rows_table(
        DOC_COLUMNS, ordered((r for r in results.rows if r.test_set == "dynamic"), by_noise=False)
    )


def swarm(results: Results) -> str:
    """The swarm-size axis (``benchmarks.collab_axes``): every row of the test sets ``N=n``, by
    N, with the directed edges that carried bytes and the recall of the GT only a neighbour
    sees (per sample, from the extras)."""
    chosen = [r for r in results.rows if r.test_set.startswith("N=")]
    columns = (
        Column("N", "---:", lambda r: r.test_set.removeprefix("N=")),
        Column("method", "---", lambda r: r.title),
        BUDGET,
        SELECTION,
        AP50,
        AP50_CI,
        HONEST_LOG2,
        Column("edges", "---:", lambda r: f"{r.extras['edges']:.1f}"),
        Column("recall, neighbour-only GT", "---:", _extra("recall_neighbour_only")),
        Column("neighbour-only share of GT", "---:", _extra("neighbour_only_share")),
        Column("frames", "---:", lambda r: str(r.num_frames)),
    )
    ordered_rows = sorted(chosen, key=lambda r: (int(r.test_set[2:]), row_order(r)))
    return rows_table(columns, ordered_rows)


def latency(results: Results) -> str:
    """:func:`latency_table` of every row of the latency test set."""
    return latency_table([r for r in results.rows if r.test_set == "latency"])


def latency_table(chosen: list[ResultRow]) -> str:
    """AP@0.5 and honest bytes against the age of the neighbours' messages, a run named beside
    its method where several runs share one (``benchmarks.latency_training``'s report too)."""
    name = naming(chosen)
    columns = (
        Column("method", "---", name),
        Column("Δ (ms)", "---:", lambda r: f"{r.latency_ms:g}"),
        AP50,
        AP50_CI,
        HONEST_LOG2,
        Column("frames", "---:", lambda r: str(r.num_frames)),
    )
    return rows_table(columns, sorted(chosen, key=row_order))


#: the budget, besides the full map, at which the README's summary shows each budgeted method
SUMMARY_SMALL_BUDGET = 0.01


def summary(results: Results) -> str:
    """The README's figures: each method once at its full map in the Table 3 setting (first
    seed), every budgeted one also at :data:`SUMMARY_SMALL_BUDGET`; beside its AP, the AP@0.5
    of the same checkpoint with each ego's own cameras dropped, the recall of the GT that only
    a neighbour sees, and its honest bytes."""
    small = [
        r
        for r in sighted_rows(table3_rows(results.rows))
        if first_seed(r) and r.budgeted and r.budget == SUMMARY_SMALL_BUDGET
    ]
    chosen = ordered([*full_budget_rows(results.rows), *small])
    blind_ap = {
        (r.method, r.run, r.budget): r.ap50
        for r in results.rows
        if r.blind_ego and table3_setting(r)
    }
    columns = (
        Column("method", "---", lambda r: r.title),
        BUDGET,
        AP50,
        AP50_CI,
        AP70,
        Column(
            "AP@0.5, ego blind",
            "---:",
            lambda r: percent(blind_ap.get((r.method, r.run, r.budget))),
        ),
        Column("recall, GT only a neighbour sees", "---:", _extra("recall_neighbour_only")),
        HONEST_LOG2,
    )
    return rows_table(columns, chosen)


def _extra(key: str) -> Callable[[ResultRow], str]:
    return lambda row: percent(row.extras.get(key))


def by_group(group: str) -> Callable[[Results], str]:
    """AP@0.5 per value of a breakdown (``by_town`` ...) at full budget, one round, no noise."""
    return lambda results: breakdown_table(results.rows, group, titles=False, gt=False)


TABLES: dict[str, Callable[[Results], str]] = {
    "table3": table3,
    "rounds": rounds,
    "dynamic": dynamic,
    "blind": blind,
    "claims": lambda results: claims_table(results.claims, evidence=False),
    "timings": lambda results: timings_table(results.timings),
    "env": lambda results: env_table(results.env),
    "swarm": swarm,
    "latency": latency,
    "summary": summary,
    **{g: by_group(g) for g in ("by_town", "by_altitude", "by_formation", "by_visibility")},
}


def _blocks(text: str) -> list[re.Match[str]]:
    blocks = list(BLOCK.finditer(text))
    if len(MARKER.findall(text)) != 2 * len(blocks):
        raise TablesError("unbalanced or malformed generated:begin/end markers")
    return blocks


def render_block(name: str, source: str, root: Path) -> str:
    """The whole block (markers included) of table ``name`` from results ``root/source``."""
    if name not in TABLES:
        raise TablesError(f"unknown table {name!r}; known: {', '.join(TABLES)}")
    body = TABLES[name](Results.read(root / source))
    return f"<!-- generated:begin {name} from={source} -->\n{body}<!-- generated:end {name} -->"


def regenerate(text: str, root: Path) -> str:
    """``text`` with every generated block rewritten from its results; the rest untouched."""
    _blocks(text)
    return BLOCK.sub(lambda m: render_block(m["name"], m["source"], root), text)


def stale_blocks(text: str, root: Path) -> list[str]:
    """``NAME from=DIR`` of every block that differs from its regeneration."""
    return [
        f"{m['name']} from={m['source']}"
        for m in _blocks(text)
        if m[0] != render_block(m["name"], m["source"], root)
    ]


def sources(text: str) -> set[str]:
    """The results directories the blocks of ``text`` name."""
    return {m["source"] for m in _blocks(text)}
