"""The clearance rule of a flight: how far the UAVs keep from the town's solids.

No solid within ``clearance_m`` (horizontally) of a UAV may reach ``altitude - clearance_m``.
Routes are checked against the town's obstacle raster at samples at most ``_CLEAR_SLACK_M`` of
flight apart (so the check holds between them), and a route that is not clear can move into the
largest square that is clear by construction.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sized
from typing import Protocol

import numpy as np
from scipy import ndimage

from coperception_uavs.core.geometry import Grid
from generator.scene.routes import Motion, planar_states

MIN_ROOM_M = 10.0  # smallest half-size of the box a discipline reference point may roam
_CLEAR_SLACK_M = 1.0  # the most a UAV flies between two samples of the clearance check
_OBSTACLE_M_PER_PX = 2.0  # raster of the town's solids used by the clearance check


class ObstacleMap(Protocol):
    """What planning reads of a town (:class:`generator.scene.town.Town` is one)."""

    @property
    def extent_m(self) -> float: ...

    @property
    def solids(self) -> Sized: ...

    def obstacle_heights(self, m_per_px: float = 2.0) -> np.ndarray: ...

    def max_obstacle_height(
        self, xy: np.ndarray, radius_m: float, m_per_px: float = 2.0
    ) -> np.ndarray: ...


class Clearance:
    """The clearance rule of one flight: no solid within ``clearance_m`` (horizontally) of a UAV
    may reach ``ceiling = altitude - clearance_m``. Inactive over a town without solids."""

    def __init__(self, town: ObstacleMap, altitude_m: float, clearance_m: float) -> None:
        self.town, self.clearance_m = town, clearance_m
        self.ceiling = altitude_m - clearance_m
        self.active = len(town.solids) > 0

    def keeps(
        self, formation: str, motions: tuple[Motion, ...], offsets: np.ndarray, duration_s: float
    ) -> bool:
        """Whether every UAV stays clear over [0, duration_s + 1 s]: a dense check whose samples
        are at most ``_CLEAR_SLACK_M`` of flight apart, so that it holds between them too."""
        if not self.active:
            return True
        reach = float(np.linalg.norm(offsets, axis=1).max())
        # A UAV's speed is at most the motion's peak speed plus the yaw rate times its arm.
        top_speed = max(
            (m.speed_mps + m.surge_m * m.surge_rad_s) * (1.0 + 1.05 * m.route.max_curvature * reach)
            for m in motions
        )
        dt = _CLEAR_SLACK_M / top_speed
        times = np.arange(0.0, duration_s + 1.0 + dt, dt)
        xy = planar_states(formation, motions, offsets, times)[0]
        radius = self.clearance_m + _CLEAR_SLACK_M / 2
        heights = self.town.max_obstacle_height(xy.reshape(-1, 2), radius, _OBSTACLE_M_PER_PX)
        return bool(np.all(heights < self.ceiling))

    def square(
        self, lo: np.ndarray, hi: np.ndarray, reach: float
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The largest square in the box [lo, hi] where every point is clear of the solids by
        ``clearance_m + reach`` (a loop there keeps a formation of that radius clear by
        construction), as (lo, hi); None if its half-size is below ``MIN_ROOM_M``."""
        res = _OBSTACLE_M_PER_PX
        grid = Grid(float(self.town.extent_m), res, "north_up")
        columns = np.arange(self._free_m.shape[0]) + 0.5
        # x of the column centres; the y of the rows is their reverse (a square raster).
        centres = grid.to_xy(np.stack([np.zeros_like(columns), columns], axis=1))[:, 0]
        # From a cell centre to the nearest solid, both within half a cell diagonal of theirs.
        ok = self._free_m > self.clearance_m + reach + math.sqrt(2.0) * res
        inside_x = (centres - res / 2 >= lo[0]) & (centres + res / 2 <= hi[0])
        inside_y = (centres[::-1] - res / 2 >= lo[1]) & (centres[::-1] + res / 2 <= hi[1])
        ok &= np.outer(inside_y, inside_x)
        rings = ndimage.distance_transform_cdt(np.pad(ok, 1), metric="chessboard")[1:-1, 1:-1]
        row, col = np.unravel_index(np.argmax(rings), rings.shape)
        half_size = (rings[row, col] - 0.5) * res
        if half_size < MIN_ROOM_M:
            return None
        centre = np.array([centres[col], centres[::-1][row]])
        return centre - half_size, centre + half_size

    @functools.cached_property
    def _free_m(self) -> np.ndarray:
        """<float: P, P> distance from each cell centre to the nearest cell a too tall solid touches."""
        blocked = self.town.obstacle_heights(_OBSTACLE_M_PER_PX) >= self.ceiling
        if not blocked.any():
            return np.full(blocked.shape, np.inf)
        return ndimage.distance_transform_edt(~blocked) * _OBSTACLE_M_PER_PX
