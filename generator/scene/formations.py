"""Discipline-formation shapes: where each UAV sits in the formation frame (pure numpy).

The formation frame has x forward and y left; every shape is centred on the reference point and
keeps neighbours ``spacing_m`` apart.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np


def _centred(offsets: np.ndarray) -> np.ndarray:
    return offsets - offsets.mean(axis=0)


def line_abreast(num_uavs: int, spacing_m: float) -> np.ndarray:
    """Side by side across the direction of flight; UAV 0 on the left. <float: N, 2>."""
    y = spacing_m * ((num_uavs - 1) / 2 - np.arange(num_uavs))
    return np.stack([np.zeros(num_uavs), y], axis=1) + 0.0


def column(num_uavs: int, spacing_m: float) -> np.ndarray:
    """One behind the other along the direction of flight; UAV 0 in front. <float: N, 2>."""
    x = spacing_m * ((num_uavs - 1) / 2 - np.arange(num_uavs))
    return np.stack([x, np.zeros(num_uavs)], axis=1) + 0.0


def wedge(num_uavs: int, spacing_m: float) -> np.ndarray:
    """A V with UAV 0 at the apex; the others alternate left/right, 45° back. <float: N, 2>."""
    k = np.arange(num_uavs)
    rank = (k + 1) // 2
    side = np.where(k % 2 == 1, 1.0, -1.0)
    d = spacing_m * math.sqrt(0.5)
    return _centred(np.stack([-rank * d, side * rank * d], axis=1))


def cross(num_uavs: int, spacing_m: float) -> np.ndarray:
    """UAV 0 in the centre, the others on four arms (front, left, back, right). <float: N, 2>."""
    k = np.arange(1, num_uavs)
    arm = (k - 1) % 4
    rank = (k - 1) // 4 + 1
    directions = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    arms = spacing_m * rank[:, None] * directions[arm]
    return _centred(np.concatenate([np.zeros((1, 2)), arms], axis=0))


def circle(num_uavs: int, spacing_m: float) -> np.ndarray:
    """Evenly on a circle whose chord between neighbours is the spacing. <float: N, 2>."""
    if num_uavs == 1:
        return np.zeros((1, 2))
    radius = spacing_m / (2.0 * math.sin(math.pi / num_uavs))
    angle = 2.0 * np.pi * np.arange(num_uavs) / num_uavs
    return radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)


#: Discipline-formation shapes: (num_uavs, spacing_m) -> offsets <float: N, 2> in the formation frame
#: (x forward, y left), centred on the reference point, neighbours ``spacing_m`` apart.
FORMATION_SHAPES: dict[str, Callable[[int, float], np.ndarray]] = {
    "line_abreast": line_abreast,
    "column": column,
    "wedge": wedge,
    "cross": cross,
    "circle": circle,
}
