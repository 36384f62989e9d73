"""Plots of evaluation rows: the performance–bandwidth trade-off, the multi-round comparison
and the robustness to localisation noise. Matplotlib (Agg), PNG, each written atomically.

The rows are :class:`model.results.rows.ResultRow` (the devkit sits below the model, so it reads
them through the :class:`PlotRow` protocol). Every AP axis starts at 0, so that the height of
a point is its AP and gaps between methods are not magnified.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from coperception_uavs.core.io import atomic_path


class PlotRow(Protocol):
    """What a plot reads of a result row."""

    @property
    def title(self) -> str: ...
    @property
    def budgeted(self) -> bool: ...

    method: str
    variant: str
    budget: float
    rounds: int
    smoothing: bool
    loc_noise_m: float
    paper_log2_bytes: float
    honest_log2_bytes: float
    ap50: float


COMM_LABEL = "communication volume per frame (log2 bytes)"
TRADEOFF_LABEL = (
    "communication per frame (log2 bytes; filled: the paper's convention, hollow: honest bytes)"
)
AP_LABEL = "AP@0.5 (%)"


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    ax.grid(alpha=0.3)
    return plt, fig, ax


def _save(plt, fig, ax, path: Path, xlabel: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(AP_LABEL)
    heights = [np.asarray(line.get_ydata(), float) for line in ax.lines]
    heights += [np.asarray(points.get_offsets(), float)[:, 1] for points in ax.collections]
    values = np.concatenate([np.zeros(1), *heights])
    top = float(np.nanmax(values)) if np.isfinite(values).any() else 0.0
    ax.set_ylim(0, max(1.0, 1.1 * top))  # an empty plot still reads 0 to 1
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def _ap(row: PlotRow) -> float:
    return 100.0 * float(row.ap50)


def _curve(rows: Sequence[PlotRow], rounds: int = 1, smoothing: bool = True) -> list[PlotRow]:
    """The budgeted methods' noise-free rows (no ablation variant) of one round count and
    filter setting, sorted by communication."""
    chosen = [
        r
        for r in rows
        if r.budgeted
        and not r.variant
        and r.loc_noise_m == 0
        and r.rounds == rounds
        and r.smoothing == smoothing
        and r.budget > 0  # a zero-budget control sends nothing
    ]
    return sorted(chosen, key=lambda r: r.paper_log2_bytes)


def _line(ax, rows: Sequence[PlotRow], style: str, **kwargs) -> None:
    for title in sorted({r.title for r in rows}):
        own = [r for r in rows if r.title == title]
        label = kwargs.pop("label", title)
        ax.plot(
            [r.paper_log2_bytes for r in own], [_ap(r) for r in own], style, label=label, **kwargs
        )


def tradeoff(rows: Sequence[PlotRow], path: Path) -> None:
    """AP@0.5 against log2 communication: the budgeted method's curve from one model (filter on
    and off), the others as points (noise-free, one round, no ablation variants); each in the
    paper's byte convention (filled) and in honest bytes (hollow, dotted)."""
    plt, fig, ax = _figure()
    curve = _curve(rows)
    _line(ax, curve, "o-", color="tab:red", zorder=3)
    if curve:
        ax.plot(
            [r.honest_log2_bytes for r in curve],
            [_ap(r) for r in curve],
            "o:",
            color="tab:red",
            markerfacecolor="none",
            alpha=0.7,
            zorder=3,
            label=f"{curve[0].title}, honest bytes",
        )
    off = _curve(rows, smoothing=False)
    if off:
        _line(ax, off, "x--", color="tab:red", alpha=0.6, label=f"{off[0].title}, no filter")
    points = [
        r for r in rows if not r.budgeted and not r.variant and r.loc_noise_m == 0 and r.rounds == 1
    ]
    for title in sorted({r.title for r in points}):
        own = [r for r in points if r.title == title]
        paper = ax.scatter(
            [r.paper_log2_bytes for r in own],
            [_ap(r) for r in own],
            s=50,
            marker="s",
            label=title,
            zorder=4,
        )
        honest = [r for r in own if r.honest_log2_bytes > 0]
        ax.scatter(
            [r.honest_log2_bytes for r in honest],
            [_ap(r) for r in honest],
            s=50,
            marker="s",
            facecolors="none",
            edgecolors=paper.get_facecolor(),
            zorder=4,
        )
    _save(plt, fig, ax, path, TRADEOFF_LABEL)


def multiround(rows: Sequence[PlotRow], path: Path) -> None:
    """The budgeted method's AP@0.5 against communication for each number of rounds."""
    plt, fig, ax = _figure()
    for rounds in sorted({r.rounds for r in rows if r.budgeted}):
        curve = _curve(rows, rounds)
        if curve:
            plural = "s" if rounds > 1 else ""
            _line(ax, curve, "o-", label=f"{curve[0].title}, {rounds} round{plural}")
    _save(plt, fig, ax, path, COMM_LABEL)


def locnoise(rows: Sequence[PlotRow], path: Path) -> None:
    """AP@0.5 against the localisation-noise std, per method (one round, filter on, its
    largest budget)."""
    plt, fig, ax = _figure()
    for title in sorted({r.title for r in rows if not r.variant}):
        own = [r for r in rows if r.title == title and r.rounds == 1 and r.smoothing]
        budget = max((r.budget for r in own), default=1.0)
        own = sorted((r for r in own if r.budget == budget), key=lambda r: r.loc_noise_m)
        if len(own) > 1:
            ax.plot([r.loc_noise_m for r in own], [_ap(r) for r in own], "o-", label=title)
    _save(plt, fig, ax, path, "localisation noise std (m)")


PLOTS = {"tradeoff.png": tradeoff, "multiround.png": multiround, "locnoise.png": locnoise}


def write_plots(rows: Sequence[PlotRow], out_dir: str | Path) -> list[Path]:
    """Every plot of :data:`PLOTS` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    for name, draw in PLOTS.items():
        draw(rows, out / name)
    return [out / name for name in PLOTS]
