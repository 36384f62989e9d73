"""The typed result row of one evaluated setting, the order and the selections every table
shares, and reading the file of rows, results.json (:mod:`model.results.outputs` writes it).

Rows feed the tables (:mod:`model.results.tables`), the plots (:mod:`model.results.plots`), the
paper's claims (:mod:`model.results.claims`) and the tables docs embed
(:mod:`model.results.doc_tables`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from coperception_uavs.core import io
from devkit.evaluate import json_safe
from model.methods.registry import METHODS, PlotStyle

#: The AP breakdowns a row keeps (keys of :func:`devkit.evaluate.evaluate_frames`).
BREAKDOWNS = ("by_visibility", "by_altitude", "by_formation", "by_town")
#: The file of a results directory that holds its rows.
RESULTS = "results.json"
#: The test set the headline tables come from (the paper benchmark's discipline flights).
HEADLINE_TEST_SET = "discipline"


@dataclass(frozen=True)
class ResultRow:
    """One checkpoint scored at one setting.

    ``variant`` names an ablation of ``method`` (say ``"+SPE"``; empty for the method as it
    is), ``run`` the checkpoint it came from. Communication is per frame (one sample, every
    ego), averaged over the frames, in both conventions: ``paper_log2_bytes`` = log2 of the mean
    of the paper's bytes (feature values only, every message of every round; V2VNet one map per
    iteration, late fusion 7 floats per box), ``honest_bytes`` the mean of everything that
    travelled (indices, the confidence / request maps, handshakes, box scores and classes) and
    ``honest_log2_bytes`` its log2, on the paper's axis (:mod:`model.communication.messages`). AP are
    fractions in [0, 1] (NaN without GT). ``blind_ego``: every ego detected with its own cameras
    dropped (only its neighbours' messages could find a box). ``extras``: further per-row measurements (the paper
    benchmark's recall split); ``test_set``: which of several test sets the row was scored on
    (empty: the only one). ``latency_ms``: the age of every neighbour's message (its frame and
    pose Δ ms before the ego's; 0: none), the samples without a frame then left out and counted
    in ``extras["latency_skipped_samples"]``.
    """

    method: str
    budget: float
    rounds: int
    smoothing: bool
    selection: str
    threshold: float | None
    loc_noise_m: float
    paper_log2_bytes: float
    honest_bytes: float
    ap30: float
    ap50: float
    ap70: float
    num_frames: int
    num_gt: int
    variant: str = ""
    run: str = ""
    breakdowns: Mapping[str, Any] = field(default_factory=dict)
    extras: Mapping[str, float] = field(default_factory=dict)
    test_set: str = ""
    honest_log2_bytes: float = 0.0
    blind_ego: bool = False
    latency_ms: float = 0.0

    @property
    def title(self) -> str:
        """The method's name in tables and plots, with its variant."""
        title = METHODS[self.method].title if self.method in METHODS else self.method
        return f"{title} {self.variant}" if self.variant else title

    @property
    def style(self) -> PlotStyle:
        """How plots draw the row's method (grey dots for one the registry does not know)."""
        return METHODS[self.method].style if self.method in METHODS else PlotStyle("tab:gray", "o")

    @property
    def budgeted(self) -> bool:
        """Whether the budget, the rounds and the filter apply (selected cells are sent)."""
        return self.method in METHODS and METHODS[self.method].budgeted

    def to_dict(self) -> dict[str, Any]:
        return json_safe(asdict(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ResultRow:
        """A row from :meth:`to_dict`'s form (JSON null read back as NaN where a float is due)."""
        names = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in names}
        for key in ("ap30", "ap50", "ap70"):
            values[key] = math.nan if values.get(key) is None else values[key]
        return cls(**values)


def naming(rows: Sequence[ResultRow]) -> Callable[[ResultRow], str]:
    """How tables and plots name a row among ``rows``: its title, followed by its run where rows
    of several runs share that title ("Where2comm (w2c)" beside "Where2comm (w2c-long)")."""
    runs: dict[str, set[str]] = {}
    for row in rows:
        runs.setdefault(row.title, set()).add(row.run)

    def name(row: ResultRow) -> str:
        shared = len(runs.get(row.title, ())) > 1
        return f"{row.title} ({row.run})" if shared and row.run else row.title

    return name


def method_rank(method: str) -> int:
    """A method's place in the registry's order (the paper's Table 3); unknown ones come last."""
    return list(METHODS).index(method) if method in METHODS else len(METHODS)


def row_order(row: ResultRow, *, by_noise: bool = True) -> tuple:
    """The order of every table: by method as the paper, then variant, run (seed), noise,
    rounds, the filter (on first), budget and bytes. Without ``by_noise`` (docs/benchmark.md's
    row tables) the noise levels of a run mix, ordered by rounds and bandwidth."""
    return (
        method_rank(row.method),
        row.method,
        row.variant,
        row.run,
        row.loc_noise_m if by_noise else 0.0,
        row.latency_ms,
        row.rounds,
        not row.smoothing,
        row.budget,
        row.paper_log2_bytes,
    )


def ordered(rows: Iterable[ResultRow], *, by_noise: bool = True) -> list[ResultRow]:
    """``rows`` in :func:`row_order`."""
    return sorted(rows, key=lambda row: row_order(row, by_noise=by_noise))


def headline(row: ResultRow) -> bool:
    """A row of the headline test set (a row without a ``test_set`` name belongs to it)."""
    return row.test_set in ("", HEADLINE_TEST_SET)


def table3_setting(row: ResultRow) -> bool:
    """The paper's Table 3 setting: one round, no localisation noise, no latency, the Gaussian
    filter on where it applies, on the headline test set (ablation variants included)."""
    return (
        row.rounds == 1
        and row.loc_noise_m == 0
        and row.latency_ms == 0
        and (row.smoothing or not row.budgeted)
        and headline(row)
    )


def table3_rows(rows: Sequence[ResultRow]) -> list[ResultRow]:
    """The rows of the paper's Table 3 (:func:`table3_setting`, no ablation variant), ordered as
    the paper: by method, then by bandwidth."""
    return ordered(r for r in rows if table3_setting(r) and not r.variant)


def first_seed(row: ResultRow) -> bool:
    """A row of a single run or of a seeded benchmark's first seed."""
    return row.run in ("", "seed0")


def full_budget_rows(rows: Sequence[ResultRow]) -> list[ResultRow]:
    """Every method once at its full budget in the Table 3 setting (first seed, no variant,
    the egos sighted where any row is): the columns of the breakdown and recall tables."""
    chosen = [sighted for sighted in sighted_rows(rows) if table3_setting(sighted)]
    return ordered(r for r in chosen if r.budget == 1.0 and not r.variant and first_seed(r))


def sighted_rows(rows: Sequence[ResultRow]) -> list[ResultRow]:
    """The rows scored with the egos' own cameras on, or every row where all are blind (a
    ``cpuav evaluate --blind-ego`` run)."""
    return [r for r in rows if not r.blind_ego] or list(rows)


def read_results(path: str | Path) -> list[ResultRow]:
    """The rows of a ``results.json`` written by :func:`model.results.outputs.write_results`."""
    return [ResultRow.from_dict(r) for r in io.read_json(Path(path))["rows"]]
