"""The typed result row of one evaluated setting, and the files made of rows (results.json,
table.md). Rows feed the tables, the plots (:mod:`devkit.plots`) and the benchmark's claims."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from coperception_uavs.core import io
from devkit.evaluate import json_safe
from model.methods.registry import METHODS

#: The AP breakdowns a row keeps (keys of :func:`devkit.evaluate.evaluate_frames`).
BREAKDOWNS = ("by_visibility", "by_altitude", "by_formation", "by_town")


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
    (empty: the only one).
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

    @property
    def title(self) -> str:
        """The method's name in tables and plots, with its variant."""
        title = METHODS[self.method].title if self.method in METHODS else self.method
        return f"{title} {self.variant}" if self.variant else title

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


def _order(row: ResultRow) -> tuple:
    rank = list(METHODS).index(row.method) if row.method in METHODS else len(METHODS)
    return (
        rank,
        row.method,
        row.variant,
        row.run,
        row.loc_noise_m,
        row.rounds,
        not row.smoothing,
        row.paper_log2_bytes,
    )


def table3_rows(rows: Sequence[ResultRow]) -> list[ResultRow]:
    """The rows of the paper's Table 3 setting (no localisation noise, one round, the Gaussian
    filter on, no ablation variant), ordered as the paper: by method, then by bandwidth."""
    chosen = [
        r for r in rows if r.loc_noise_m == 0 and r.rounds == 1 and r.smoothing and not r.variant
    ]
    return sorted(chosen, key=_order)


def _percent(value: float) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{100 * value:.2f}"


def _cells(row: ResultRow) -> list[str]:
    budgeted = row.budgeted
    selection = "top-k" if row.selection == "topk" else f"> {row.threshold:g}"
    return [
        row.title,
        f"{row.budget:g}" if budgeted else "–",
        str(row.rounds),
        ("on" if row.smoothing else "off") if budgeted else "–",
        selection if budgeted else "–",
        f"{row.loc_noise_m:g}",
        f"{row.paper_log2_bytes:.2f}" if row.paper_log2_bytes > 0 else "–",
        f"{row.honest_bytes:,.0f}" if row.honest_bytes > 0 else "–",
        _percent(row.ap30),
        _percent(row.ap50),
        _percent(row.ap70),
        _percent(row.extras.get("ap50_seen")),
    ]


TABLE_HEADER = (
    "| Method | Budget (share of cells) | Rounds | Gaussian filter | Selection | Loc. noise (m) "
    "| Comm (log2 bytes) | Honest bytes | AP@0.3 (%) | AP@0.5 (%) | AP@0.7 (%) "
    "| AP@0.5, seen GT (%) |"
)


def format_table(rows: Sequence[ResultRow]) -> str:
    """Markdown table, one line per row in the given order: every row says its budget, rounds,
    filter, selection and noise; communication per frame in the paper's log2 bytes and in
    honest bytes ("–" where nothing is sent or a setting does not apply); AP in percent
    (results.json keeps fractions), last over the GT that some camera of the swarm shows ("–"
    where the data cannot say)."""
    lines = [TABLE_HEADER, "|---|" + "---:|" * 11]
    lines += ["| " + " | ".join(_cells(row)) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_results(rows: Sequence[ResultRow], out_dir: str | Path) -> None:
    """``out_dir/results.json`` (``{"rows": [...]}``, non-finite values as null) and
    ``out_dir/table.md`` (every row, in method order), each written atomically."""
    out = Path(out_dir)
    io.write_json(out / "results.json", {"rows": [row.to_dict() for row in rows]})
    io.write_text(out / "table.md", format_table(sorted(rows, key=_order)))


def read_results(path: str | Path) -> list[ResultRow]:
    """The rows of a ``results.json`` written by :func:`write_results`."""
    return [ResultRow.from_dict(r) for r in io.read_json(Path(path))["rows"]]
