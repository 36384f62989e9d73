"""devkit.explain_figure as a reader sees it: colour bars no taller than their map, a legend of
ground truth against predictions, boxes that show, a scale bar and a north arrow on BEV maps."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.patches import Polygon
from matplotlib.text import Annotation
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from devkit.explain_figure import explanation_figure

ROWS, COLS = 24, 44  # a wide grid, as the detection grid is


def _arrays(rng: np.random.Generator) -> dict[str, np.ndarray]:
    maps = {k: rng.random((ROWS, COLS)) for k in ("confidence", "request", "attention")}
    boxes = np.array([[10.0, 5.0, 0.0, 4.5, 1.9, 1.6, 0.3], [-20.0, -8.0, 0.0, 9.0, 2.5, 3.0, 1.2]])
    return {
        **maps,
        "ego_image": rng.integers(0, 255, (30, 40, 3), dtype=np.uint8),
        "neighbour_image": rng.integers(0, 255, (30, 40, 3), dtype=np.uint8),
        "mask": (rng.random((ROWS, COLS)) > 0.9).astype(float),
        "mask_in_ego": (rng.random((ROWS, COLS)) > 0.9).astype(float),
        "before_boxes": boxes[:1],
        "before_scores": np.array([0.02]),
        "after_boxes": boxes,
        "after_scores": np.array([0.01, 0.6]),
        "gt_boxes": boxes,
        "range_m": np.array(48.0),
        "m_per_cell": np.array(2.0),
        "width_m": np.array(88.0),
        "ego": np.array(0),
        "neighbour": np.array(1),
        "agent_ids": np.array([3, 7]),
        "camera": np.array("BOTTOM"),
        "budget": np.array(0.05),
        "sample_token": np.array("t" * 32),
        "heading_rad": np.array([0.0, np.pi / 2]),
    }


@pytest.fixture()
def figure():
    plt, fig = explanation_figure(_arrays(np.random.default_rng(0)))
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    yield fig, canvas.get_renderer()
    plt.close(fig)


def _panels(fig):
    return [ax for ax in fig.axes if ax.get_title()]


def test_colour_bars_stand_within_their_map_s_height_and_the_figure(figure) -> None:
    fig, renderer = figure
    bars = [(ax, child) for ax in _panels(fig) for child in ax.child_axes]
    assert len(bars) == 3  # confidence, request, attention
    for ax, bar in bars:
        panel, box = ax.get_window_extent(renderer), bar.get_window_extent(renderer)
        assert box.y0 >= panel.y0 - 1 and box.y1 <= panel.y1 + 1, ax.get_title()
        assert box.x1 <= fig.bbox.x1 and box.x0 >= panel.x1 - 1, ax.get_title()


def test_detection_panels_tell_ground_truth_from_predictions_in_visible_lines(figure) -> None:
    fig, _ = figure
    detections = [ax for ax in _panels(fig) if ax.get_title().startswith(("(g)", "(h)"))]
    assert len(detections) == 2
    for ax in detections:
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels[0] == "ground truth" and labels[1].startswith("prediction")
        boxes = [p for p in ax.patches if isinstance(p, Polygon)]
        assert boxes and all(
            p.get_linewidth() >= 1.5 and (p.get_alpha() or 1.0) >= 0.5 for p in boxes
        )


def test_every_bev_panel_has_a_scale_bar_and_a_north_arrow(figure) -> None:
    fig, renderer = figure
    bev = [ax for ax in _panels(fig) if not ax.get_title().startswith(("(a)", "(b)"))]
    assert len(bev) == 6
    arrows = {}
    for ax in bev:
        (bar,) = [a for a in ax.artists if isinstance(a, AnchoredSizeBar)]
        assert bar.txt_label.get_text() == "20 m"  # the longest within a quarter of 88 m
        (arrow,) = [t for t in ax.texts if isinstance(t, Annotation)]
        (north,) = [t for t in ax.texts if t.get_text() == "N"]
        panel = ax.get_window_extent(renderer)
        for drawn in (arrow, north, bar):
            assert panel.contains(*drawn.get_window_extent(renderer).min), ax.get_title()
            assert panel.contains(*drawn.get_window_extent(renderer).max), ax.get_title()
        # on the screen (y up): the head of the arrow less its tail
        step = ax.transData.transform(arrow.xy) - ax.transData.transform(arrow.xyann)
        arrows[ax.get_title()[:3]] = step / np.linalg.norm(step)
    # the ego heads east (north to its left), the neighbour north (north ahead: up)
    assert np.allclose(arrows["(d)"], [-1, 0]) and np.allclose(arrows["(c)"], [0, 1])
