"""CenterNet targets in a UAV's BEV grid: encoding (boxes → heatmap and regression slots) and
decoding (heatmap peaks → boxes), side by side so the two stay each other's inverse.

BEV boxes are <float: n, 7> rows ``(x, y, z, w, l, h, yaw)`` in the UAV-aligned BEV frame
(:func:`coperception_uavs.geometry.bev_to_global`); the grid is a ``forward_left``
:class:`coperception_uavs.geometry.Grid`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from coperception_uavs import geometry

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TargetConfig:
    """How boxes become targets: class count, regression slots, Gaussian radius rule."""

    num_classes: int
    max_objects: int = 128
    gaussian_min_overlap: float = 0.7
    gaussian_min_radius: int = 2


def boxes_to_bev(
    centers: np.ndarray, wlh: np.ndarray, yaw: np.ndarray, ego_to_global: np.ndarray
) -> np.ndarray:
    """Global boxes (centres <n, 3>, sizes <n, 3>, yaw <n>) as <float64: n, 7> (x, y, z, w, l, h, yaw)
    in the BEV frame of the UAV at ``ego_to_global``; yaw wrapped to [-pi, pi)."""
    to_bev = geometry.invert_transform(geometry.bev_to_global(ego_to_global))
    local_yaw = np.arctan2(to_bev[1, 0], to_bev[0, 0])
    xyz = geometry.transform_points(to_bev, np.asarray(centers, dtype=np.float64).reshape(-1, 3))
    yaw = geometry.wrap_angle(np.asarray(yaw, dtype=np.float64) + local_yaw)
    return np.concatenate([xyz, np.asarray(wlh, dtype=np.float64).reshape(-1, 3), yaw[:, None]], 1)


def gaussian_radius(height: float, width: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius (in cells) for a ``height`` × ``width`` box, as in CenterNet/CenterPoint."""
    b1 = height + width
    c1 = width * height * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + np.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (height + width)
    c2 = (1 - min_overlap) * width * height
    r2 = (b2 + np.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (height + width)
    c3 = (min_overlap - 1) * width * height
    r3 = (b3 + np.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return float(min(r1, r2, r3))


def draw_gaussian(heatmap: np.ndarray, row: int, col: int, radius: int) -> None:
    """Splat a Gaussian (sigma = diameter / 6, peak exactly 1) at a cell of <float: H, W>, by max."""
    diameter = 2 * radius + 1
    offsets = np.arange(-radius, radius + 1, dtype=np.float64)
    sigma = diameter / 6
    gaussian = np.exp(-(offsets[:, None] ** 2 + offsets[None, :] ** 2) / (2 * sigma**2))
    h, w = heatmap.shape
    top, bottom = min(row, radius), min(h - row, radius + 1)
    left, right = min(col, radius), min(w - col, radius + 1)
    window = heatmap[row - top : row + bottom, col - left : col + right]
    patch = gaussian[radius - top : radius + bottom, radius - left : radius + right]
    np.maximum(window, patch.astype(heatmap.dtype), out=window)


def build_targets(
    boxes: np.ndarray, classes: np.ndarray, grid: geometry.Grid, cfg: TargetConfig
) -> dict[str, np.ndarray]:
    """CenterNet targets of one ego from its BEV boxes <float: n, 7> (on the grid) and classes <n>.

    Returns ``heatmap`` <float32: C, Hb, Wb>, and for K = ``cfg.max_objects`` slots ``offset``
    <float32: K, 2> (row, col offset of the centre inside its cell, in [0, 1)), ``log_size``
    <float32: K, 3> (log w, l, h), ``rot`` <float32: K, 2> (cos, sin yaw), ``z`` <float32: K, 1>,
    ``indices`` <int64: K> (row · Wb + col), ``mask`` <bool: K>, ``classes`` <int64: K>.
    Boxes beyond K are left out of the slots (not of the heatmap).
    """
    k, size = cfg.max_objects, grid.size
    heatmap = np.zeros((cfg.num_classes, size, size), dtype=np.float32)  # [C, Hb, Wb]
    out = {
        "offset": np.zeros((k, 2), np.float32),
        "log_size": np.zeros((k, 3), np.float32),
        "rot": np.zeros((k, 2), np.float32),
        "z": np.zeros((k, 1), np.float32),
        "indices": np.zeros(k, np.int64),
        "mask": np.zeros(k, bool),
        "classes": np.zeros(k, np.int64),
    }
    if len(boxes) > k:
        log.warning(
            "%d boxes exceed max_objects=%d; the extra ones get no regression slot", len(boxes), k
        )
    cells = grid.to_cells(boxes[:, :2])
    for i, (box, cls, cell) in enumerate(zip(boxes, classes, cells, strict=True)):
        row, col = np.floor(cell).astype(np.int64)
        footprint = box[4] / grid.m_per_cell, box[3] / grid.m_per_cell  # l, w in cells
        radius = max(
            cfg.gaussian_min_radius, int(gaussian_radius(*footprint, cfg.gaussian_min_overlap))
        )
        draw_gaussian(heatmap[cls], int(row), int(col), radius)
        if i < k:
            out["offset"][i] = cell - (row, col)
            out["log_size"][i] = np.log(box[3:6])
            out["rot"][i] = np.cos(box[6]), np.sin(box[6])
            out["z"][i] = box[2]
            out["indices"][i] = row * size + col
            out["mask"][i] = True
            out["classes"][i] = cls
    out["heatmap"] = heatmap
    return out
