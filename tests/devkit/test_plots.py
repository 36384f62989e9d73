"""devkit.plots as a reader sees it: the trade-off's x label inside the figure, points at AP 0
drawn whole, no collaboration as a horizontal reference line, a colour per method."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb

from devkit import plots
from tests.model.test_run_naming import _row

#: A Where2comm sweep (its smallest budget scores 0), late fusion and no collaboration.
ROWS = [
    _row("where2comm", "w2c", 0.0, 8.0, budget=0.001),
    _row("where2comm", "w2c", 0.3, 14.0, budget=0.1),
    _row("where2comm", "w2c", 0.45, 18.0, budget=1.0),
    _row("late_fusion", "late", 0.25, 9.5),
    _row("no_collab", "base", 0.2, 0.0),
]


@pytest.fixture()
def drawn(tmp_path: Path, monkeypatch) -> dict:
    """The figure and axes of each plot, as :func:`plots._save` wrote them."""
    figures = {}
    save = plots._save

    def spy(plt, fig, ax, path, xlabel):
        save(plt, fig, ax, path, xlabel)
        figures[path.name] = (fig, ax)

    monkeypatch.setattr(plots, "_save", spy)
    plots.write_plots(ROWS, tmp_path)
    return figures


def _inside(inner, outer) -> bool:
    return (
        inner.x0 >= outer.x0 - 0.5
        and inner.y0 >= outer.y0 - 0.5
        and inner.x1 <= outer.x1 + 0.5
        and inner.y1 <= outer.y1 + 0.5
    )


def test_the_axis_labels_and_the_legend_lie_inside_the_figure(drawn: dict) -> None:
    for name, (fig, ax) in drawn.items():
        canvas = FigureCanvasAgg(fig)  # the figure as saved (closing it dropped its canvas)
        canvas.draw()
        renderer = canvas.get_renderer()
        for text in (ax.xaxis.label, ax.yaxis.label):
            assert _inside(text.get_window_extent(renderer), fig.bbox), (name, text.get_text())
        for legend in [*fig.legends, *([ax.get_legend()] if ax.get_legend() else [])]:
            assert _inside(legend.get_window_extent(renderer), fig.bbox), name


def test_points_at_ap_zero_are_not_clipped_by_the_axis(drawn: dict) -> None:
    fig, ax = drawn["tradeoff.png"]
    at_zero = [line for line in ax.lines if 0.0 in np.asarray(line.get_ydata(), float)]
    assert at_zero and ax.get_ylim()[0] == 0
    assert all(not a.get_clip_on() and a.get_zorder() > 2.5 for a in [*ax.lines, *ax.collections])


def test_no_collaboration_is_a_horizontal_reference_line(drawn: dict) -> None:
    fig, ax = drawn["tradeoff.png"]
    handles, labels = ax.get_legend_handles_labels()
    legend = dict(zip(labels, handles, strict=True))
    (label,) = [lab for lab in labels if lab.startswith("No Collaboration")]
    line = legend[label]
    assert list(line.get_xdata()) == [0, 1] and list(line.get_ydata()) == [20.0, 20.0]
    assert line.get_transform().contains_branch_seperately(ax.transData) == (False, True)
    offsets = np.concatenate([np.asarray(c.get_offsets()).reshape(-1, 2) for c in ax.collections])
    assert (offsets[:, 0] > 0).all()  # nothing drawn at log2 bytes = 0
    assert ax.get_xlim()[0] > 4  # the sweep spreads over the axis


def test_each_method_has_its_own_colour(drawn: dict) -> None:
    fig, ax = drawn["tradeoff.png"]
    handles, labels = ax.get_legend_handles_labels()
    colours = {}
    for label, handle in zip(labels, handles, strict=True):
        colour = handle.get_color() if hasattr(handle, "get_color") else handle.get_facecolor()
        colours[label.split(",")[0].split(" (")[0]] = to_rgb(np.asarray(colour).ravel()[:3])
    assert set(colours) == {"Where2comm", "Late Fusion", "No Collaboration"}
    assert len(set(colours.values())) == 3


def test_every_series_of_one_method_has_its_own_colour_black_included() -> None:
    """Two seeds of a method get two shades, also for no collaboration's black (which a darker
    shade would leave black)."""
    series = {
        f"{title} ({run})": [_row(method, run, 0.2, 0.0)]
        for method, title in (("no_collab", "No Collaboration"), ("where2comm", "Where2comm"))
        for run in ("seed0", "seed1", "seed2")
    }
    colours = plots.series_colours(series)
    assert len(set(colours.values())) == len(series)
    assert colours["No Collaboration (seed0)"] == (0.0, 0.0, 0.0)
