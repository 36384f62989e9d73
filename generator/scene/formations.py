"""Discipline-formation shapes: where each UAV sits in the formation frame (pure numpy).

The formation frame has x forward and y left; every shape is centred on the reference point and
keeps neighbours ``spacing_m`` apart: every UAV's nearest neighbour is exactly one spacing away,
for any number of UAVs. A line abreast, a column or a wedge of more than :data:`RANK_SIZE` UAVs
repeats in ranks one spacing apart (a deeper swarm, not a longer one): at 40 m spacing, 16 of
them reach 92-96 m from the centre where a line of 5 reaches 80 m and a line of 16 would reach
300 m. A cross grows its four arms and a circle its radius.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np


def _centred(offsets: np.ndarray) -> np.ndarray:
    return offsets - offsets.mean(axis=0)


#: Most UAVs in one line, column or wedge; more fly in further ranks behind (or beside) it.
RANK_SIZE = 5


def reach_m(offsets: np.ndarray) -> float:
    """How far the formation's farthest UAV is from its centre (metres)."""
    return float(np.linalg.norm(offsets, axis=1).max())


def _ranks(num_uavs: int, spacing_m: float) -> np.ndarray:
    """Ranks of up to RANK_SIZE UAVs side by side (y), one spacing behind each other (x), each
    rank centred; the first rank in front, UAV 0 on its left. <float: N, 2>."""
    k = np.arange(num_uavs)
    rank, place = k // RANK_SIZE, k % RANK_SIZE
    in_rank = np.minimum(RANK_SIZE, num_uavs - rank * RANK_SIZE)
    y = spacing_m * ((in_rank - 1) / 2 - place)
    return _centred(np.stack([-spacing_m * rank, y], axis=1)) + 0.0


def line_abreast(num_uavs: int, spacing_m: float) -> np.ndarray:
    """Side by side across the direction of flight, UAV 0 on the left; beyond RANK_SIZE UAVs,
    further lines one spacing behind. <float: N, 2>."""
    return _ranks(num_uavs, spacing_m)


def column(num_uavs: int, spacing_m: float) -> np.ndarray:
    """One behind the other along the direction of flight, UAV 0 in front; beyond RANK_SIZE
    UAVs, further columns one spacing to the right. <float: N, 2>."""
    behind, across = _ranks(num_uavs, spacing_m).T
    return np.stack([across, behind], axis=1) + 0.0


def wedge(num_uavs: int, spacing_m: float) -> np.ndarray:
    """A V with UAV 0 at the apex, the others alternating left/right 45° back; beyond RANK_SIZE
    UAVs, further Vs nest behind it, each apex one spacing behind the previous V's first pair
    and its first pair one spacing behind the previous V's tips. <float: N, 2>."""
    k = np.arange(num_uavs)
    group, member = k // RANK_SIZE, k % RANK_SIZE
    rank = (member + 1) // 2
    side = np.where(member % 2 == 1, 1.0, -1.0)
    d = spacing_m * math.sqrt(0.5)
    return _centred(np.stack([-rank * d - group * 2 * d, side * rank * d], axis=1))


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


def largest_swarm(shape: str, spacing_m: float, max_reach_m: float, most: int) -> int:
    """The most UAVs (at most ``most``; 0 if not even one) that ``shape`` holds at ``spacing_m``
    without its reach exceeding ``max_reach_m``."""
    fits = [
        n
        for n in range(1, most + 1)
        if reach_m(FORMATION_SHAPES[shape](n, spacing_m)) <= max_reach_m
    ]
    return max(fits, default=0)
