"""Closed routes and motion along them (pure numpy).

A route is a closed, periodic uniform cubic B-spline (C2: smooth position, heading and yaw rate),
parametrised by arc length. A B-spline stays inside the convex hull of its control points, so
keeping the control points inside a box keeps the whole route inside it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

#: Uniform cubic B-spline basis (rows: τ^0..τ^3 coefficients of the four control-point weights).
_BSPLINE = (
    np.array(
        [[1.0, 4.0, 1.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [3.0, -6.0, 3.0, 0.0], [-1.0, 3.0, -3.0, 1.0]]
    )
    / 6.0
)
_TABLE_PER_SEGMENT = 64
#: 3-point Gauss–Legendre rule on [0, 1]: arc length of a table interval to ~1e-12 relative.
_GAUSS_X = 0.5 + 0.5 * np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])
_GAUSS_W = np.array([5.0, 8.0, 5.0]) / 18.0


@dataclass(frozen=True, eq=False)
class Route:
    """A closed route: periodic uniform cubic B-spline over ``control`` <float: K, 2>, arc-length table."""

    control: np.ndarray  # <float: K, 2>
    table_u: np.ndarray  # <float: M> spline parameter samples in [0, K]
    table_s: np.ndarray  # <float: M> arc length at table_u

    @classmethod
    def through(cls, control: np.ndarray) -> Route:
        """Route over control points <float: K, 2> (K >= 4)."""
        control = np.asarray(control, dtype=float)
        u = np.linspace(0.0, len(control), len(control) * _TABLE_PER_SEGMENT + 1)
        route = cls(control, u, np.zeros_like(u))
        pieces = route._arc(u[:-1], u[1:])
        return cls(control, u, np.concatenate([[0.0], np.cumsum(pieces)]))

    @property
    def length(self) -> float:
        return float(self.table_s[-1])

    @functools.cached_property
    def max_curvature(self) -> float:
        """Largest |curvature| at the table's samples (64 per segment: within a few % of the true one)."""
        _, d1, d2 = self._derivatives(self.table_u)
        cross = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
        return float(np.max(cross / np.linalg.norm(d1, axis=1) ** 3))

    def _derivatives(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, d/du and d²/du² <float: T, 2> at spline parameters <float: T>."""
        k = len(self.control)
        seg = np.floor(u).astype(int)
        tau = u - seg
        idx = (seg[:, None] + np.arange(-1, 3)) % k
        pts = self.control[idx]  # [T, 4, 2]
        zero, one = np.zeros_like(tau), np.ones_like(tau)
        powers = np.stack(
            [
                np.stack([one, tau, tau**2, tau**3], axis=-1),
                np.stack([zero, one, 2 * tau, 3 * tau**2], axis=-1),
                np.stack([zero, zero, 2 * one, 6 * tau], axis=-1),
            ]
        )  # [3, T, 4]: d^m/du^m of the monomials
        p, d1, d2 = np.einsum("mtk,tkd->mtd", powers @ _BSPLINE, pts)
        return p, d1, d2

    def _arc(self, u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
        """Arc length <T> from u0 to u1 <T> within one table interval (Gauss–Legendre)."""
        nodes = u0[:, None] + (u1 - u0)[:, None] * _GAUSS_X  # [T, 3]
        speed = np.linalg.norm(self._derivatives(nodes.ravel())[1], axis=1).reshape(nodes.shape)
        return (u1 - u0) * (speed @ _GAUSS_W)

    def _parameter(self, s: np.ndarray) -> np.ndarray:
        """Spline parameter <T> at arc lengths <T> in [0, length]: table guess + Newton steps."""
        k = np.clip(np.searchsorted(self.table_s, s, side="right") - 1, 0, len(self.table_s) - 2)
        u = np.interp(s, self.table_s, self.table_u)
        for _ in range(2):
            error = self.table_s[k] + self._arc(self.table_u[k], u) - s
            u = u - error / np.linalg.norm(self._derivatives(u)[1], axis=1)
        return u

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position <T, 2>, unit tangent <T, 2> and signed curvature <T> at arc lengths <T> (any real)."""
        p, d1, d2 = self._derivatives(self._parameter(np.mod(s, self.length)))
        speed = np.linalg.norm(d1, axis=1)
        curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed**3
        return p, d1 / speed[:, None], curvature


@dataclass(frozen=True, eq=False)
class Motion:
    """Progress along a route: s(t) = s0 + v·t + a·sin(ω·t + φ), speed v + a·ω·cos(ω·t + φ) > 0."""

    route: Route
    s0: float
    speed_mps: float
    surge_m: float = 0.0
    surge_rad_s: float = 0.0
    surge_phase: float = 0.0

    def state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position <T, 2>, unit tangent <T, 2>, curvature <T> and speed <T> at times <T>."""
        arg = self.surge_rad_s * t + self.surge_phase
        s = self.s0 + self.speed_mps * t + self.surge_m * np.sin(arg)
        speed = self.speed_mps + self.surge_m * self.surge_rad_s * np.cos(arg)
        p, tangent, curvature = self.route.at(s)
        return p, tangent, curvature, speed


def planar_states(
    formation: str, motions: tuple[Motion, ...], offsets: np.ndarray, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """xy <T, N, 2>, yaw <T, N> and horizontal velocity <T, N, 2> at times <T>."""
    states = [m.state(times) for m in motions]  # per motion: [T, 2], [T, 2], [T], [T]
    p, tangent, curvature, speed = (np.stack(x, axis=1) for x in zip(*states, strict=True))
    yaw = np.arctan2(tangent[..., 1], tangent[..., 0])
    velocity = speed[..., None] * tangent
    if formation == "dynamic":
        return p, yaw, velocity
    c, s = np.cos(yaw), np.sin(yaw)  # [T, 1]: the formation's heading
    ox, oy = offsets[:, 0], offsets[:, 1]
    arm = np.stack([c * ox - s * oy, s * ox + c * oy], axis=-1)  # [T, N, 2] offsets in global
    yaw_rate = (speed * curvature)[..., None]
    arm_velocity = yaw_rate * np.stack([-arm[..., 1], arm[..., 0]], axis=-1)
    yaws = np.broadcast_to(yaw, arm.shape[:2])
    return p + arm, yaws, velocity + arm_velocity
