"""The paper's Figure 5 drawn from plain arrays (``model.scoring.explain.Explanation.arrays``).

Eight panels: (a) the ego's and (b) a neighbour's camera view, (c) the neighbour's confidence
map C, (d) the ego's request map R, (e) the neighbour → ego selection mask M, (f) the fusion's
attention on the neighbour with the cells of M that reached the ego outlined, (g) the ego's
detections without and (h) with collaboration, against the ground truth. BEV panels are drawn
in their grid's layout (forward up, left to the left: row 0 is the forward edge), each with a
scale bar and, where the arrays hold the agents' headings (``heading_rad``), a north arrow; colour
bars stand beside their map at its height, and the detection panels say which boxes are the
ground truth and which the predictions (opacity: score).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from coperception_uavs.core import geometry
from coperception_uavs.core.io import atomic_path, write_bytes
from devkit.evaluate import bev_corners

#: Arrays :func:`draw_explanation` reads.
REQUIRED = (
    "ego_image",
    "neighbour_image",
    "confidence",
    "request",
    "mask",
    "mask_in_ego",
    "attention",
    "before_boxes",
    "before_scores",
    "after_boxes",
    "after_scores",
    "gt_boxes",
    "range_m",
    "m_per_cell",
    "ego",
    "neighbour",
    "agent_ids",
    "camera",
    "budget",
    "sample_token",
)
GT_COLOUR, PREDICTION_COLOUR = "#2ca02c", "#d62728"
#: Scale bar lengths to choose from (m): the longest within a quarter of the panel's width.
SCALE_BARS_M = (5, 10, 20, 25, 50, 100, 200, 500)


def _box_cells(boxes: np.ndarray, grid: geometry.Grid) -> np.ndarray:
    """<float: n, 4, 2> (col, row) drawing coordinates of the corners of <n, 7> BEV boxes."""
    corners = bev_corners(np.asarray(boxes, dtype=np.float64).reshape(-1, 7))  # [n, 4, 2]
    cells = grid.to_cells(corners.reshape(-1, 2)).reshape(-1, 4, 2)  # (row, col)
    return cells[..., ::-1]


def _bev(ax, image: np.ndarray, title: str, cmap: str, scaled: bool = True) -> None:
    """A BEV map in its grid's layout; ``scaled``: colours span the map's own range (an
    untrained model's confidence is tiny everywhere), with a colour bar of the map's height."""
    image = np.asarray(image, dtype=np.float64)
    rows, cols = image.shape
    low, high = (image.min(), max(image.max(), image.min() + 1e-6)) if scaled else (0.0, 1.0)
    shown = ax.imshow(image, cmap=cmap, vmin=low, vmax=high, extent=(0, cols, rows, 0))
    if scaled:
        bar = ax.figure.colorbar(shown, cax=ax.inset_axes((1.03, 0.0, 0.04, 1.0)))
        bar.ax.tick_params(labelsize=7)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def _scale_bar(ax, cols: int, m_per_cell: float) -> None:
    """A bar of :data:`SCALE_BARS_M` metres in the panel's lower left corner."""
    from matplotlib.font_manager import FontProperties
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    fits = [m for m in SCALE_BARS_M if m <= 0.25 * cols * m_per_cell]
    metres = fits[-1] if fits else SCALE_BARS_M[0]
    bar = AnchoredSizeBar(
        ax.transData,
        metres / m_per_cell,
        f"{metres:g} m",
        "lower left",
        pad=0.3,
        borderpad=0.4,
        sep=2,
        frameon=True,
        size_vertical=0.012 * cols,
        fontproperties=FontProperties(size=7),
    )
    bar.patch.set_alpha(0.8)
    ax.add_artist(bar)


def _north_arrow(ax, heading_rad: float, rows: int, cols: int) -> None:
    """An arrow to the north in the upper right corner of a BEV panel (``rows`` × ``cols``
    cells) of an agent heading ``heading_rad`` (from the global +x, east, towards +y, north):
    in its grid north is (sin h) forward and (cos h) to the left, so (−cos h, sin h) in
    (right, up), and (−cos h, −sin h) in (column, row)."""
    direction = np.array([-np.cos(heading_rad), -np.sin(heading_rad)])
    size = 0.08 * min(rows, cols)
    centre = np.array([cols - 2.4 * size, 2.4 * size])
    from matplotlib import patheffects

    arrow = ax.annotate(
        "",
        xy=tuple(centre + size * direction),
        xytext=tuple(centre - size * direction),
        arrowprops=dict(arrowstyle="-|>", color="black", lw=1.6, mutation_scale=12),
    )
    arrow.arrow_patch.set_path_effects([patheffects.withStroke(linewidth=4, foreground="white")])
    ax.text(
        *(centre + 1.8 * size * direction),
        "N",
        ha="center",
        va="center",
        fontsize=8,
        fontweight="bold",
        bbox=dict(boxstyle="circle,pad=0.15", fc="white", ec="none", alpha=0.8),
    )


def _detections(ax, arrays: Mapping[str, np.ndarray], which: str, grid: geometry.Grid) -> int:
    """Boxes of ``which`` (before / after) over the ground truth; returns how many boxes."""
    from matplotlib.patches import Patch, Polygon

    rows, cols = grid.shape
    ax.imshow(np.ones(grid.shape), cmap="gray", vmin=0, vmax=1.2, extent=(0, cols, rows, 0))
    for corners in _box_cells(arrays["gt_boxes"], grid):
        ax.add_patch(Polygon(corners, closed=True, fill=False, ec=GT_COLOUR, lw=1.8))
    boxes = _box_cells(arrays[f"{which}_boxes"], grid)
    for corners, score in zip(boxes, arrays[f"{which}_scores"], strict=True):
        ax.add_patch(
            Polygon(
                corners,
                closed=True,
                fill=False,
                ec=PREDICTION_COLOUR,
                lw=1.8,
                alpha=float(np.clip(0.7 + score, 0.7, 1.0)),
            )
        )
    ax.legend(
        handles=[
            Patch(fill=False, ec=GT_COLOUR, lw=1.8, label="ground truth"),
            Patch(fill=False, ec=PREDICTION_COLOUR, lw=1.8, label="prediction (opacity: score)"),
        ],
        loc="upper center",
        bbox_to_anchor=(0.5, 0.0),
        ncols=2,
        fontsize=8,
        frameon=False,
    )
    ax.set_xlim(0, cols)
    ax.set_ylim(rows, 0)
    ax.set_xticks([])
    ax.set_yticks([])
    return len(boxes)


def _title(arrays: Mapping[str, np.ndarray]) -> str:
    ids = np.asarray(arrays["agent_ids"])
    ego, neighbour = int(arrays["ego"]), int(arrays["neighbour"])
    return (
        f"sample {arrays['sample_token']}: ego UAV {ids[ego]}, neighbour UAV {ids[neighbour]}, "
        f"budget {float(arrays['budget']):g} of the cells, {int(np.sum(arrays['mask']))} sent"
    )


def draw_explanation(arrays: Mapping[str, np.ndarray], out: str | Path) -> Path:
    """Write Figure 5 of ``arrays`` as a PNG at ``out`` (atomically); returns ``out``."""
    plt, fig = explanation_figure(arrays)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return Path(out)


def explanation_figure(arrays: Mapping[str, np.ndarray]):
    """(pyplot, the figure) of Figure 5 of ``arrays``, not yet written."""
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise ValueError(f"explanation arrays lack {', '.join(missing)}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # width_m: absent from figures of square-only versions (0 = square)
    width_m = float(arrays["width_m"]) if "width_m" in arrays else 0.0
    grid = geometry.Grid(float(arrays["range_m"]), float(arrays["m_per_cell"]), width_m=width_m)
    fig, axes = plt.subplots(2, 4, figsize=(17, 8.4), dpi=100, layout="constrained")
    camera = str(arrays["camera"])
    for ax, key, label in (
        (axes[0, 0], "ego_image", "(a) ego"),
        (axes[0, 1], "neighbour_image", "(b) neighbour"),
    ):
        ax.imshow(arrays[key])
        ax.set_title(f"{label}, CAM_{camera}", fontsize=9)
        ax.axis("off")
    _bev(axes[0, 2], arrays["confidence"], "(c) neighbour's confidence C", "viridis")
    _bev(axes[0, 3], arrays["request"], "(d) ego's request R = 1 − C", "magma")
    _bev(
        axes[1, 0],
        arrays["mask"],
        "(e) selection M, neighbour → ego (its grid; white: sent)",
        "gray",
        scaled=False,
    )
    _bev(axes[1, 1], arrays["attention"], "(f) attention on the neighbour (ego grid)", "inferno")
    row_centres, col_centres = np.arange(grid.rows) + 0.5, np.arange(grid.cols) + 0.5
    landed = np.asarray(arrays["mask_in_ego"], dtype=np.float64)
    if landed.any():
        axes[1, 1].contour(
            col_centres, row_centres, landed, levels=[0.5], colors="cyan", linewidths=0.8
        )
    before = _detections(axes[1, 2], arrays, "before", grid)
    after = _detections(axes[1, 3], arrays, "after", grid)
    gt = len(np.asarray(arrays["gt_boxes"]).reshape(-1, 7))
    axes[1, 2].set_title(f"(g) no collaboration: {before} boxes, {gt} GT", fontsize=9)
    axes[1, 3].set_title(f"(h) Where2comm: {after} boxes, {gt} GT", fontsize=9)
    ego, neighbour = int(arrays["ego"]), int(arrays["neighbour"])
    for ax, agent in zip(axes.flat[2:], (neighbour, ego, neighbour, ego, ego, ego), strict=True):
        _scale_bar(ax, grid.cols, grid.m_per_cell)
        if "heading_rad" in arrays:  # absent from figures made before the headings were kept
            heading = float(np.asarray(arrays["heading_rad"])[agent])
            _north_arrow(ax, heading, grid.rows, grid.cols)
    fig.suptitle(_title(arrays), fontsize=10)
    return plt, fig


def write_arrays(arrays: Mapping[str, np.ndarray], out: str | Path) -> Path:
    """The arrays a figure drew as an ``.npz`` (uncompressed), written atomically."""
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v) for k, v in arrays.items()})
    write_bytes(Path(out), buffer.getvalue())
    return Path(out)
