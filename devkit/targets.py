"""CenterNet targets in a UAV's BEV grid: encoding (boxes → heatmap and regression slots) and
decoding (heatmap peaks → boxes), side by side so the two stay each other's inverse.

BEV boxes are <float: n, 7> rows ``(x, y, z, w, l, h, yaw)`` in the UAV-aligned BEV frame
(:func:`coperception_uavs.core.geometry.bev_to_global`); the grid is a ``forward_left``
:class:`coperception_uavs.core.geometry.Grid`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from coperception_uavs.core import geometry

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
    k, (rows, cols) = cfg.max_objects, grid.shape
    heatmap = np.zeros((cfg.num_classes, rows, cols), dtype=np.float32)  # [C, Hb, Wb]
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
            out["indices"][i] = row * cols + col
            out["mask"][i] = True
            out["classes"][i] = cls
    out["heatmap"] = heatmap
    return out


# --------------------------------------------------------------------------- decoding
class Detections(NamedTuple):
    """Decoded boxes of one BEV map, best score first.

    ``boxes`` <float32: n, 7> (x, y, z, w, l, h, yaw) in the map's BEV frame, ``scores``
    <float32: n>, ``classes`` <int64: n>.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    classes: torch.Tensor


def _cells_to_xy_affine(grid: geometry.Grid, device: torch.device) -> tuple[torch.Tensor, ...]:
    """``grid.to_xy`` as ``xy = origin + cells @ basis`` (it is affine), <float64> on ``device``."""
    probe = grid.to_xy(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    origin = torch.as_tensor(probe[0], dtype=torch.float64, device=device)  # [2]
    basis = torch.as_tensor(probe[1:] - probe[0], dtype=torch.float64, device=device)  # [2, 2]
    return origin, basis


def _check_maps(heatmap_probs: torch.Tensor, **regression: tuple[torch.Tensor, int]) -> None:
    if heatmap_probs.dim() != 4:
        raise ValueError(f"heatmap_probs must be [N, C, H, W], got {tuple(heatmap_probs.shape)}")
    n, _, h, w = heatmap_probs.shape
    for name, (tensor, channels) in regression.items():
        if tuple(tensor.shape) != (n, channels, h, w):
            raise ValueError(
                f"{name} must be [{n}, {channels}, {h}, {w}], got {tuple(tensor.shape)}"
            )


def decode_detections(
    heatmap_probs: torch.Tensor,
    offset: torch.Tensor,
    log_size: torch.Tensor,
    z: torch.Tensor,
    rot: torch.Tensor,
    grid: geometry.Grid,
    max_detections: int = 100,
    score_threshold: float = 0.1,
    pool_kernel: int = 3,
) -> list[Detections]:
    """Boxes of each map from CenterNet outputs: the exact inverse of :func:`build_targets`.

    Peaks are cells equal to the max of their ``pool_kernel`` neighbourhood (per class); the top
    ``max_detections`` over all classes and cells that score at least ``score_threshold`` become
    boxes, centre = the peak cell + its ``offset``, sizes ``exp(log_size)``, yaw
    ``atan2(sin, cos)``.

    :param heatmap_probs: <float: N, C, H, W> class probabilities (after the sigmoid).
    :param offset: <float: N, 2, H, W> (row, col) offset of the centre inside its cell.
    :param log_size: <float: N, 3, H, W> log (w, l, h); ``z``: <N, 1, H, W>; ``rot``: <N, 2, H, W>
        (cos, sin yaw).
    :param grid: the BEV grid of the maps (``grid.shape`` == (H, W)).
    :return: one :class:`Detections` per map, in the BEV frame.
    """
    _check_maps(heatmap_probs, offset=(offset, 2), log_size=(log_size, 3), z=(z, 1), rot=(rot, 2))
    n, c, h, w = heatmap_probs.shape
    if (h, w) != grid.shape:
        raise ValueError(f"maps are {h}x{w} cells but the grid has {grid.rows}x{grid.cols}")
    if pool_kernel < 1 or pool_kernel % 2 == 0:
        raise ValueError(f"pool_kernel must be a positive odd number, got {pool_kernel}")
    if max_detections < 1:
        raise ValueError(f"max_detections must be >= 1, got {max_detections}")
    probs = heatmap_probs.detach().float()
    pooled = F.max_pool2d(probs, pool_kernel, stride=1, padding=pool_kernel // 2)
    peaks = torch.where(probs == pooled, probs, -1.0)  # [N, C, H, W]; non-peaks never pass
    scores, flat = peaks.reshape(n, -1).topk(min(max_detections, c * h * w), dim=1)  # [N, k]
    classes, cell_index = flat // (h * w), flat % (h * w)

    def gather(maps: torch.Tensor) -> torch.Tensor:  # [N, Ch, H, W] -> [N, k, Ch]
        index = cell_index[:, None, :].expand(-1, maps.shape[1], -1)
        return maps.detach().reshape(n, maps.shape[1], -1).gather(2, index).transpose(1, 2)

    rows_cols = torch.stack([cell_index // w, cell_index % w], dim=-1).double()  # [N, k, 2]
    origin, basis = _cells_to_xy_affine(grid, probs.device)
    xy = origin + (rows_cols + gather(offset).double()) @ basis  # [N, k, 2]
    cos_sin = gather(rot).double()
    yaw = torch.remainder(torch.atan2(cos_sin[..., 1], cos_sin[..., 0]) + np.pi, 2 * np.pi) - np.pi
    boxes = torch.cat(
        [xy, gather(z).double(), gather(log_size).double().exp(), yaw[..., None]], dim=-1
    ).float()  # [N, k, 7]
    keep = scores >= score_threshold  # [N, k]
    return [
        Detections(boxes[i][keep[i]], scores[i][keep[i]], classes[i][keep[i]]) for i in range(n)
    ]


def bev_boxes_to_global(
    boxes: np.ndarray | torch.Tensor, ego_to_global: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BEV boxes <float: n, 7> of the UAV at ``ego_to_global`` <4, 4> in the global frame; the
    inverse of :func:`boxes_to_bev`.

    :return: centres <float64: n, 3>, sizes ``wlh`` <float64: n, 3>, rotations <float64: n, 4>
        (canonical ``[w, x, y, z]`` quaternions about +z).
    """
    if isinstance(boxes, torch.Tensor):
        boxes = boxes.detach().cpu().numpy()
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 7:
        raise ValueError(f"boxes must be <n, 7>, got shape {boxes.shape}")
    to_global = geometry.bev_to_global(ego_to_global)
    frame_yaw = np.arctan2(to_global[1, 0], to_global[0, 0])
    centres = geometry.transform_points(to_global, boxes[:, :3])
    yaw = geometry.wrap_angle(boxes[:, 6] + frame_yaw)
    zeros = np.zeros_like(yaw)
    quats = geometry.quat_normalize(
        np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], axis=1)
    )  # [n, 4], the rotation about +z of :func:`geometry.yaw_quat`
    return centres, boxes[:, 3:6].copy(), quats
