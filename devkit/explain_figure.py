"""The paper's Figure 5 drawn from plain arrays (``model.scoring.explain.Explanation.arrays``).

Eight panels: (a) the ego's and (b) a neighbour's camera view, (c) the neighbour's confidence
map C, (d) the ego's request map R, (e) the neighbour → ego selection mask M, (f) the fusion's
attention on the neighbour with the cells of M that reached the ego outlined, (g) the ego's
detections without and (h) with collaboration, against the ground truth. BEV panels are drawn
in their grid's layout (forward up, left to the left: row 0 is the forward edge).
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


def _box_cells(boxes: np.ndarray, grid: geometry.Grid) -> np.ndarray:
    """<float: n, 4, 2> (col, row) drawing coordinates of the corners of <n, 7> BEV boxes."""
    corners = bev_corners(np.asarray(boxes, dtype=np.float64).reshape(-1, 7))  # [n, 4, 2]
    cells = grid.to_cells(corners.reshape(-1, 2)).reshape(-1, 4, 2)  # (row, col)
    return cells[..., ::-1]


def _bev(ax, image: np.ndarray, title: str, cmap: str, scaled: bool = True) -> None:
    """A BEV map in its grid's layout; ``scaled``: colours span the map's own range (an
    untrained model's confidence is tiny everywhere), with a colour bar."""
    image = np.asarray(image, dtype=np.float64)
    rows, cols = image.shape
    low, high = (image.min(), max(image.max(), image.min() + 1e-6)) if scaled else (0.0, 1.0)
    shown = ax.imshow(image, cmap=cmap, vmin=low, vmax=high, extent=(0, cols, rows, 0))
    if scaled:
        ax.figure.colorbar(shown, ax=ax, fraction=0.046, pad=0.02)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def _detections(ax, arrays: Mapping[str, np.ndarray], which: str, grid: geometry.Grid) -> int:
    """Boxes of ``which`` (before / after) over the ground truth; returns how many boxes."""
    from matplotlib.patches import Polygon

    rows, cols = grid.shape
    ax.imshow(np.ones(grid.shape), cmap="gray", vmin=0, vmax=1.2, extent=(0, cols, rows, 0))
    for corners in _box_cells(arrays["gt_boxes"], grid):
        ax.add_patch(Polygon(corners, closed=True, fill=False, ec=GT_COLOUR, lw=1.6))
    boxes = _box_cells(arrays[f"{which}_boxes"], grid)
    for corners, score in zip(boxes, arrays[f"{which}_scores"], strict=True):
        ax.add_patch(
            Polygon(
                corners,
                closed=True,
                fill=False,
                ec=PREDICTION_COLOUR,
                lw=1.0,
                alpha=float(np.clip(0.3 + score, 0.3, 1.0)),
            )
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
    fig.suptitle(_title(arrays), fontsize=10)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return Path(out)


def write_arrays(arrays: Mapping[str, np.ndarray], out: str | Path) -> Path:
    """The arrays a figure drew as an ``.npz`` (uncompressed), written atomically."""
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v) for k, v in arrays.items()})
    write_bytes(Path(out), buffer.getvalue())
    return Path(out)
