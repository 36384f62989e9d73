"""Which rows the plots draw; the drawing is :mod:`devkit.plots`'s."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from devkit import plots as drawing
from model.results.rows import ResultRow, headline, naming, sighted_rows


def plotted_rows(rows: Sequence[ResultRow]) -> list[ResultRow]:
    """The rows of the headline test set, every run of every method (each run is its own curve
    or point: a seeded benchmark's seeds, ``cpuav evaluate``'s checkpoints), the egos sighted
    where any row is (:func:`~model.results.rows.sighted_rows`)."""
    return [r for r in sighted_rows(rows) if headline(r)]


def write_plots(rows: Sequence[ResultRow], out_dir: str | Path) -> list[Path]:
    """The trade-off, multi-round and localisation-noise plots of :func:`plotted_rows` into
    ``out_dir`` (:data:`devkit.plots.PLOTS`), a run named beside its method where several runs
    share one (:func:`model.results.rows.naming`); returns their paths."""
    chosen = plotted_rows(rows)
    return drawing.write_plots(chosen, out_dir, name=naming(chosen))
