"""Plots of evaluation rows: the performance–bandwidth trade-off, the multi-round comparison
and the robustness to localisation noise. Matplotlib (Agg), PNG, each written atomically.

The rows are :class:`model.results.rows.ResultRow` (the devkit sits below the model, so it reads
them through the :class:`PlotRow` protocol, each row's ``style`` the colour and marker that the
method registry gives it); ``name`` says how a row's series is called in the legend
(:func:`model.results.rows.naming`: one series per run, each its own entry). Where runs of one
method share its colour, the later ones are shaded darker and lighter. Every AP axis starts at
0, so that the height of a point is its AP and gaps between methods are not magnified; points at
0 are drawn whole, over the axis. What sends nothing (no collaboration) has no place on a
log-bytes axis: the trade-off draws it as a horizontal reference line at its AP. The legend
sits outside the axes, on the right.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from coperception_uavs.core.io import atomic_path


class Style(Protocol):
    """How a method is drawn: a matplotlib colour and marker."""

    color: str
    marker: str


class PlotRow(Protocol):
    """What a plot reads of a result row."""

    @property
    def title(self) -> str: ...
    @property
    def budgeted(self) -> bool: ...
    @property
    def style(self) -> Style: ...

    method: str
    variant: str
    budget: float
    rounds: int
    smoothing: bool
    loc_noise_m: float
    latency_ms: float
    paper_log2_bytes: float
    honest_log2_bytes: float
    ap50: float


COMM_LABEL = "communication volume per frame (log2 bytes)"
TRADEOFF_LABEL = (
    "communication per frame (log2 bytes)\nfilled: the paper's convention, hollow: honest bytes"
)
AP_LABEL = "AP@0.5 (%)"
#: How much a further run of one method is mixed towards black, white, black, ...
SHADES = (0.0, -0.4, 0.4, -0.65, 0.65)

Name = Callable[[PlotRow], str]


def _title(row: PlotRow) -> str:
    return row.title


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.4, 4.4), dpi=110, layout="constrained")
    ax.grid(alpha=0.3)
    return plt, fig, ax


def _save(plt, fig, ax, path: Path, xlabel: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(AP_LABEL)
    heights = [np.asarray(line.get_ydata(), float) for line in ax.lines]
    heights += [np.asarray(c.get_offsets(), float).reshape(-1, 2)[:, 1] for c in ax.collections]
    values = np.concatenate([np.zeros(1), *heights])
    top = float(np.nanmax(values)) if np.isfinite(values).any() else 0.0
    ax.set_ylim(0, max(1.0, 1.1 * top))  # an empty plot still reads 0 to 1
    for artist in [*ax.lines, *ax.collections]:
        artist.set_clip_on(False)  # a marker at AP 0 is drawn whole, over the axis
        artist.set_zorder(max(artist.get_zorder(), 3))  # above the spines (2.5)
    if ax.get_legend_handles_labels()[0]:
        fig.legend(loc="outside right upper", fontsize=8)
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
        and r.latency_ms == 0
        and r.rounds == rounds
        and r.smoothing == smoothing
        and r.budget > 0  # a zero-budget control sends nothing
    ]
    return sorted(chosen, key=lambda r: r.paper_log2_bytes)


def _series(rows: Sequence[PlotRow], name: Name) -> dict[str, list[PlotRow]]:
    """Rows by series name, the names sorted."""
    series: dict[str, list[PlotRow]] = {}
    for row in rows:
        series.setdefault(name(row), []).append(row)
    return dict(sorted(series.items()))


def series_colours(series: dict[str, list[PlotRow]]) -> dict[str, tuple[float, float, float]]:
    """An RGB colour per series: its method's registry colour, shaded (:data:`SHADES`) for each
    further series of that colour; where a shade would repeat a colour (black cannot darken),
    the next one that does not."""
    from matplotlib.colors import to_rgb

    colours: dict[str, tuple[float, float, float]] = {}
    seen: dict[tuple[float, float, float], int] = {}
    for title, own in series.items():
        base = to_rgb(own[0].style.color)
        k = seen[base] = seen.get(base, -1) + 1
        shades = [SHADES[(k + i) % len(SHADES)] for i in range(len(SHADES))]
        tried = [_shaded(base, sign * shade) for shade in shades for sign in (1, -1)]
        colours[title] = next((c for c in tried if c not in colours.values()), tried[0])
    return colours


def _shaded(base: tuple[float, float, float], shade: float) -> tuple[float, float, float]:
    """``base`` moved ``|shade|`` of the way to black (``shade`` < 0) or to white."""
    target = 0.0 if shade < 0 else 1.0
    return tuple(float(c + abs(shade) * (target - c)) for c in base)


def _draw(ax, rows: Sequence[PlotRow], bytes_field: str, style: str, **kwargs) -> None:
    """A line of ``rows`` (AP against their ``bytes_field``), if there are any."""
    if rows:
        ax.plot([getattr(r, bytes_field) for r in rows], [_ap(r) for r in rows], style, **kwargs)


def tradeoff(rows: Sequence[PlotRow], path: Path, name: Name = _title) -> None:
    """AP@0.5 against log2 communication: each budgeted series' curve (filter on, and off
    dashed), the other methods as points (noise-free, one round, no ablation variants); each
    in the paper's byte convention (filled) and in honest bytes (hollow, dotted). A method that
    sends nothing is a dashed horizontal line at its AP, in its colour."""
    plt, fig, ax = _figure()
    points = _series(
        [
            r
            for r in rows
            if not r.budgeted and not r.variant and r.loc_noise_m == 0 and r.rounds == 1
        ],
        name,
    )
    curves, off = _series(_curve(rows), name), _series(_curve(rows, smoothing=False), name)
    colour = series_colours({**off, **curves, **points})
    silent = {t: own for t, own in points.items() if all(r.paper_log2_bytes <= 0 for r in own)}
    for title, own in silent.items():
        label = f"{title} (sends nothing)"
        ax.axhline(_ap(own[0]), color=colour[title], linestyle="--", linewidth=1.4, label=label)
    points = {t: own for t, own in points.items() if t not in silent}
    for title in sorted({*curves, *off}):
        own, c = curves.get(title, []), colour[title]
        marker = (own or off[title])[0].style.marker
        _draw(ax, own, "paper_log2_bytes", "-", marker=marker, color=c, label=title)
        honest = sorted(
            (r for r in own if r.honest_log2_bytes > 0), key=lambda r: r.honest_log2_bytes
        )
        style = dict(color=c, marker=marker, markerfacecolor="none", alpha=0.7)
        _draw(ax, honest, "honest_log2_bytes", ":", label=f"{title}, honest bytes", **style)
        style = dict(color=c, alpha=0.6, label=f"{title}, no filter")
        _draw(ax, off.get(title, []), "paper_log2_bytes", "x--", **style)
    for title, own in points.items():
        marker = own[0].style.marker
        ax.scatter(
            [r.paper_log2_bytes for r in own],
            [_ap(r) for r in own],
            s=50,
            marker=marker,
            color=colour[title],
            label=title,
            zorder=4,
        )
        honest = [r for r in own if r.honest_log2_bytes > 0]
        ax.scatter(
            [r.honest_log2_bytes for r in honest],
            [_ap(r) for r in honest],
            s=50,
            marker=marker,
            facecolors="none",
            edgecolors=[colour[title]],
            zorder=4,
        )
    _save(plt, fig, ax, path, TRADEOFF_LABEL)


def multiround(rows: Sequence[PlotRow], path: Path, name: Name = _title) -> None:
    """Each budgeted series' AP@0.5 against communication for each number of rounds."""
    plt, fig, ax = _figure()
    for rounds in sorted({r.rounds for r in rows if r.budgeted}):
        plural = "s" if rounds > 1 else ""
        for title, own in _series(_curve(rows, rounds), name).items():
            x, y = [r.paper_log2_bytes for r in own], [_ap(r) for r in own]
            ax.plot(x, y, "o-", label=f"{title}, {rounds} round{plural}")
    _save(plt, fig, ax, path, COMM_LABEL)


def locnoise(rows: Sequence[PlotRow], path: Path, name: Name = _title) -> None:
    """AP@0.5 against the localisation-noise std, per series (one round, filter on, its
    largest budget)."""
    plt, fig, ax = _figure()
    rows = [r for r in rows if r.latency_ms == 0]
    chosen = _series([r for r in rows if not r.variant and r.rounds == 1 and r.smoothing], name)
    colour = series_colours(chosen)
    for title, own in chosen.items():
        budget = max(r.budget for r in own)
        own = sorted((r for r in own if r.budget == budget), key=lambda r: r.loc_noise_m)
        if len(own) > 1:
            x, y = [r.loc_noise_m for r in own], [_ap(r) for r in own]
            ax.plot(x, y, "-", marker=own[0].style.marker, color=colour[title], label=title)
    _save(plt, fig, ax, path, "localisation noise std (m)")


def latency(rows: Sequence[PlotRow], path: Path, name: Name = _title) -> None:
    """AP@0.5 against the age of the neighbours' messages, per series (one round, filter on
    where it applies, no localisation noise, its largest budget; late fusion included)."""
    plt, fig, ax = _figure()
    chosen = _series(
        [
            r
            for r in rows
            if not r.variant
            and r.rounds == 1
            and (r.smoothing or not r.budgeted)
            and r.loc_noise_m == 0
        ],
        name,
    )
    colour = series_colours(chosen)
    for title, own in chosen.items():
        budget = max(r.budget for r in own)
        own = sorted((r for r in own if r.budget == budget), key=lambda r: r.latency_ms)
        if len(own) > 1:
            x, y = [r.latency_ms for r in own], [_ap(r) for r in own]
            ax.plot(x, y, "-", marker=own[0].style.marker, color=colour[title], label=title)
    _save(plt, fig, ax, path, "age of the neighbours' messages (ms)")


PLOTS = {"tradeoff.png": tradeoff, "multiround.png": multiround, "locnoise.png": locnoise}
#: Drawn only where some row has a latency.
LATENCY_PLOT = "latency.png"


def write_plots(rows: Sequence[PlotRow], out_dir: str | Path, name: Name = _title) -> list[Path]:
    """Every plot of :data:`PLOTS` into ``out_dir`` (and :data:`LATENCY_PLOT` where a row has a
    latency), its series named by ``name`` (default: the row's title); returns their paths."""
    out = Path(out_dir)
    plots = dict(PLOTS)
    if any(r.latency_ms > 0 for r in rows):
        plots[LATENCY_PLOT] = latency
    for file_name, draw in plots.items():
        draw(rows, out / file_name, name)
    return [out / file_name for file_name in plots]
