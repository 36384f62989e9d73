"""Markdown tables of result rows, timings and environments, and the one formatter of
each kind of number in them.

A row table is a tuple of :class:`Column` (header, alignment, the cell of a row), so that the
tables of ``cpuav evaluate`` (:func:`format_table`), of the paper benchmark's report
(:data:`REPORT_COLUMNS`) and of docs/benchmark.md (:data:`DOC_COLUMNS`) share every cell they
have in common. AP are fractions in the rows and percent in the tables; "–" marks a value that
is missing or a setting that does not apply.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from model.communication.messages import log2_bytes
from model.results.rows import ResultRow, full_budget_rows, naming

DASH = "–"


# --------------------------------------------------------------------------- numbers
def percent(value: float | None) -> str:
    """A fraction in percent, two decimals; "–" for None or a non-finite value."""
    return DASH if value is None or not math.isfinite(value) else f"{100 * value:.2f}"


def points(value: float | None) -> str:
    """A difference of fractions in signed percentage points; "n/a" for None or non-finite."""
    return "n/a" if value is None or not math.isfinite(value) else f"{100 * value:+.2f}"


def bytes_in_log2(num_bytes: float | None) -> str:
    """A byte count as its log2 (:func:`model.communication.messages.log2_bytes`), two
    decimals; "–" where nothing was sent."""
    return DASH if not num_bytes or num_bytes <= 0 else f"{log2_bytes(num_bytes):.2f}"


def markdown_table(
    header: Sequence[str], align: Sequence[str], lines: Sequence[Sequence[str]]
) -> str:
    """A Markdown table: the header, the alignment row (``---`` or ``---:`` per column), one
    line per row of cells; ends with a newline."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    return "\n".join(out + ["| " + " | ".join(cells) + " |" for cells in lines]) + "\n"


# --------------------------------------------------------------------------- row tables
@dataclass(frozen=True)
class Column:
    """One column of a row table: its header, its alignment and the cell of a row."""

    header: str
    align: str
    cell: Callable[[ResultRow], str]


def rows_table(columns: Sequence[Column], rows: Sequence[ResultRow]) -> str:
    """One line per row, in the given order."""
    return markdown_table(
        [c.header for c in columns],
        [c.align for c in columns],
        [[c.cell(row) for c in columns] for row in rows],
    )


def _budgeted(text: Callable[[ResultRow], str]) -> Callable[[ResultRow], str]:
    """``text(row)`` where the budget applies (the method sends selected cells), else "–"."""
    return lambda row: text(row) if row.budgeted else DASH


def ap_interval(row: ResultRow, key: str = "ap50") -> str:
    """``[low, high]`` in percent of the bootstrap interval the row's extras hold, else "–"."""
    if f"{key}_low" not in row.extras:
        return DASH
    return f"[{percent(row.extras[f'{key}_low'])}, {percent(row.extras[f'{key}_high'])}]"


def _paper_log2(row: ResultRow) -> str:
    return f"{row.paper_log2_bytes:.2f}" if row.paper_log2_bytes > 0 else DASH


def _selection(row: ResultRow) -> str:
    names = {"topk": "top-k", "receiver_topk": "top-k per receiver"}
    return names.get(row.selection) or f"> {row.threshold:g}"


TITLE = Column("method", "---", lambda r: r.title)
RUN = Column("run", "---", lambda r: r.run or DASH)
BUDGET = Column("budget", "---:", _budgeted(lambda r: f"{r.budget:g}"))
SELECTION = Column("selection", "---", _budgeted(_selection))
ROUNDS = Column("rounds", "---:", lambda r: str(r.rounds))
FILTER = Column("filter", "---", _budgeted(lambda r: "on" if r.smoothing else "off"))
NOISE = Column("noise (m)", "---:", lambda r: f"{r.loc_noise_m:g}")
PAPER_LOG2 = Column("paper log2 bytes", "---:", _paper_log2)
HONEST_LOG2 = Column("honest log2 bytes", "---:", lambda r: bytes_in_log2(r.honest_bytes))
AP30 = Column("AP@0.3", "---:", lambda r: percent(r.ap30))
AP50 = Column("AP@0.5", "---:", lambda r: percent(r.ap50))
AP50_CI = Column("95 % CI", "---", ap_interval)
AP70 = Column("AP@0.7", "---:", lambda r: percent(r.ap70))
LATENCY = Column("Latency (ms)", "---:", lambda r: f"{r.latency_ms:g}")

#: ``cpuav evaluate``'s table.md and printed table: every setting spelled out, honest bytes
#: in bytes.
EVALUATE_COLUMNS = (
    Column("Method", "---", TITLE.cell),
    Column("Budget (share of cells)", "---:", BUDGET.cell),
    Column("Rounds", "---:", ROUNDS.cell),
    Column("Gaussian filter", "---:", FILTER.cell),
    Column("Selection", "---:", SELECTION.cell),
    Column("Loc. noise (m)", "---:", NOISE.cell),
    Column("Comm (log2 bytes)", "---:", _paper_log2),
    Column(
        "Honest bytes",
        "---:",
        lambda r: f"{r.honest_bytes:,.0f}" if r.honest_bytes > 0 else DASH,
    ),
    Column("AP@0.3 (%)", "---:", AP30.cell),
    Column("AP@0.5 (%)", "---:", AP50.cell),
    Column("AP@0.7 (%)", "---:", AP70.cell),
    # Over the GT that some camera of the swarm shows ("–" where the data cannot say).
    Column("AP@0.5, seen GT (%)", "---:", lambda r: percent(r.extras.get("ap50_seen"))),
)
#: The paper benchmark's report.md: the run (seed) and the AP@0.5 interval of every row.
REPORT_COLUMNS = (
    TITLE,
    RUN,
    BUDGET,
    ROUNDS,
    FILTER,
    NOISE,
    PAPER_LOG2,
    HONEST_LOG2,
    AP30,
    AP50,
    AP50_CI,
    AP70,
)
#: docs/benchmark.md's row tables: the registry's method names and the variant column.
DOC_COLUMNS = (
    Column("method", "---", lambda r: r.method),
    Column("variant", "---", lambda r: r.variant or DASH),
    RUN,
    Column("budget", "---", lambda r: f"{r.budget:g}"),
    ROUNDS,
    Column("paper log2 bytes", "---:", lambda r: f"{r.paper_log2_bytes:.2f}"),
    HONEST_LOG2,
    AP50,
    Column("95 % CI", "---:", ap_interval),
    AP70,
)


def format_table(rows: Sequence[ResultRow]) -> str:
    """``cpuav evaluate``'s Markdown table, one line per row in the given order: every row says
    its budget, rounds, filter, selection and noise (and the age of the neighbours' messages
    where a row has one); communication per frame in the paper's log2 bytes and in honest
    bytes; AP in percent (results.json keeps fractions). A method evaluated from several runs
    is named with its run (:func:`model.results.rows.naming`)."""
    method = Column("Method", "---", naming(rows))
    columns = [method, *EVALUATE_COLUMNS[1:]]
    if any(r.latency_ms > 0 for r in rows):  # after the noise: the age of the messages
        columns.insert(columns.index(EVALUATE_COLUMNS[5]) + 1, LATENCY)
    return rows_table(columns, rows)


def breakdown_table(rows: Sequence[ResultRow], group: str, *, titles: bool, gt: bool) -> str:
    """AP@0.5 per value of breakdown ``group`` (``by_town`` ...), one column per method at its
    full budget (:func:`model.results.rows.full_budget_rows`); ``titles``: the methods' display
    names (else the registry's); ``gt``: a last column with the GT boxes of each value."""
    full = full_budget_rows(rows)
    groups = [r.breakdowns.get(group, {}) for r in full]
    keys = sorted({k for g in groups for k in g})
    header = [group.removeprefix("by_"), *(r.title if titles else r.method for r in full)]
    lines = [[k, *(percent(g.get(k, {}).get("ap50")) for g in groups)] for k in keys]
    if gt:
        header.append("GT")
        lines = [
            [*line, str(groups[0].get(k, {}).get("num_gt", 0))]
            for k, line in zip(keys, lines, strict=True)
        ]
    return markdown_table(header, ["---"] + ["---:"] * (len(header) - 1), lines)


def recall_table(rows: Sequence[ResultRow]) -> str:
    """Recall at IoU 0.5 by who sees the GT (the extras of the paper benchmark's full-budget
    rows): the ego's own cameras; only a neighbour's; no camera of the sample's agents. Results
    recorded before the third group existed split the GT in two only, and say so: their second
    group is everything the ego does not see, boxes that no camera sees included."""
    full = full_budget_rows(rows)
    three = all("recall_unseen" in r.extras for r in full)
    if three:
        keys = ("recall_own", "recall_neighbour_only", "recall_unseen", "unseen_share")
        header = (
            "method",
            "recall, seen by the ego",
            "recall, seen only by a neighbour",
            "recall, seen by no camera",
            "share of GT no camera sees",
        )
    else:
        keys = ("recall_own", "recall_neighbour_only", "neighbour_only_share")
        header = (
            "method",
            "recall, seen by the ego",
            "recall, not seen by the ego (no camera included)",
            "share of GT the ego does not see",
        )
    lines = [[r.title, *(f"{100 * r.extras[k]:.1f} %" for k in keys)] for r in full]
    return markdown_table(header, ("---", *("---:",) * len(keys)), lines)


# --------------------------------------------------------------------------- other tables
def timings_table(timings: Mapping[str, float]) -> str:
    """Seconds per step of a run, in the order it ran them."""
    lines = [[step, f"{seconds:.0f}"] for step, seconds in timings.items()]
    return markdown_table(("step", "seconds"), ("---", "---:"), lines)


def env_table(env: Mapping[str, Any]) -> str:
    """The commit, the versions and the machine of a run (``env.json``)."""
    pairs = [("commit", env["commit"] + (" (work tree changed)" if env.get("dirty") else ""))]
    pairs += list(env["versions"].items()) + [(k, str(v)) for k, v in env["machine"].items()]
    return markdown_table(("", ""), ("---", "---"), [[k, v] for k, v in pairs])
