"""What an evaluation leaves in its results directory: results.json, table.md and the plots.
``cpuav evaluate`` and the benchmarks write them here, the doc tables read them back."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from coperception_uavs.core import io
from model.results.plots import write_plots
from model.results.rows import RESULTS, ResultRow, ordered
from model.results.tables import format_table


def write_results(rows: Sequence[ResultRow], out_dir: str | Path, *, plots: bool = True) -> None:
    """``out_dir/results.json`` (``{"rows": [...]}``, non-finite values as null),
    ``out_dir/table.md`` (every row, in :func:`model.results.rows.row_order`) and, with
    ``plots``, the plots (:func:`model.results.plots.write_plots`), each written atomically."""
    out = Path(out_dir)
    io.write_json(out / RESULTS, {"rows": [row.to_dict() for row in rows]})
    io.write_text(out / "table.md", format_table(ordered(rows)))
    if plots:
        write_plots(rows, out)
