"""Vehicles of a town over a flight: parked ones on curb and lot spots, driving ones following
the lane graph, their poses recorded every step and interpolated by :meth:`Traffic.state`.

Spawning lives in :mod:`generator.scene.vehicles`, the fixed-step simulation (IDM car following,
intersection queues and giving way, random stops, the collision guard) in
:mod:`generator.scene.simulation`, and the movement paths and conflict tables in
:mod:`generator.scene.intersections`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import geometry
from coperception_uavs.core.config import TrafficConfig
from generator.scene.network import RoadNetwork
from generator.scene.signals import plan_signals
from generator.scene.simulation import DT_S, STOPPED_MPS, Simulation
from generator.scene.town import Town
from generator.scene.vehicles import Vehicle, spawn_driving, spawn_parked

__all__ = ["DT_S", "WARMUP_S", "Traffic", "Vehicle", "VehicleStates", "simulate_traffic"]

WARMUP_S = 20.0


# --------------------------------------------------------------------------- public data
@dataclass(frozen=True, eq=False)
class VehicleStates:
    """Vehicle poses at one time, in :attr:`Traffic.vehicles` order."""

    xy: np.ndarray  # <float: V, 2>
    yaw: np.ndarray  # <float: V>
    velocity: np.ndarray  # <float: V, 3>
    attribute: tuple[str, ...]

    @property
    def speed(self) -> np.ndarray:
        """<float: V> metres per second."""
        return np.linalg.norm(self.velocity, axis=1)

    def centers(self, vehicles: tuple[Vehicle, ...]) -> np.ndarray:
        """Box centres <float: V, 3> (vehicles stand on the ground, z = h / 2)."""
        h = np.array([v.size[2] for v in vehicles], dtype=float).reshape(-1)
        return np.column_stack([self.xy, h / 2]) if len(vehicles) else np.zeros((0, 3))

    def quaternions(self) -> np.ndarray:
        """Yaw rotations <float: V, 4> as ``[w, x, y, z]``."""
        return geometry.yaw_quat(self.yaw).reshape(-1, 4)


@dataclass(frozen=True, eq=False)
class Traffic:
    """Recorded trajectories: ``xy`` <float: T, V, 2> and ``yaw`` <float: T, V> at ``k * dt``."""

    vehicles: tuple[Vehicle, ...]
    duration_s: float
    dt: float
    xy: np.ndarray
    yaw: np.ndarray

    def state(self, t: float) -> VehicleStates:
        """Poses at time ``t`` in ``[0, duration_s]``: linear interpolation between recorded steps;
        velocity is the derivative of that motion (central difference exactly at a step)."""
        if not -1e-9 <= t <= self.duration_s + 1e-9:
            raise ValueError(f"t = {t} outside [0, {self.duration_s}]")
        steps = self.xy.shape[0]
        if steps == 1:
            xy, yaw, vel = self.xy[0], self.yaw[0], np.zeros_like(self.xy[0])
        else:
            f = min(max(t / self.dt, 0.0), steps - 1.0)
            i = min(int(np.floor(f)), steps - 2)
            w = f - i
            xy = self.xy[i] * (1 - w) + self.xy[i + 1] * w
            yaw = geometry.wrap_angle(
                self.yaw[i] + geometry.wrap_angle(self.yaw[i + 1] - self.yaw[i]) * w
            )
            if w == 0.0 and i > 0:
                vel = (self.xy[i + 1] - self.xy[i - 1]) / (2 * self.dt)
            else:
                vel = (self.xy[i + 1] - self.xy[i]) / self.dt
        velocity = np.column_stack([vel, np.zeros(len(vel))])
        speed = np.linalg.norm(vel, axis=1)
        attribute = tuple(
            "vehicle.parked"
            if v.parked
            else ("vehicle.stopped" if sp < STOPPED_MPS else "vehicle.moving")
            for v, sp in zip(self.vehicles, speed, strict=True)
        )
        return VehicleStates(np.array(xy), np.array(yaw), velocity, attribute)


def simulate_traffic(
    town: Town, cfg: TrafficConfig, duration_s: float, rng: np.random.Generator
) -> Traffic:
    """Spawns parked and driving vehicles and simulates ``duration_s`` seconds (after a warm-up).

    Vehicles are ordered driving first, then parked; instances are ``1..V`` in that order.
    """
    if duration_s < 0:
        raise ValueError(f"duration_s must be >= 0, got {duration_s}")
    network = RoadNetwork.of(town)
    driving = spawn_driving(town, cfg, network.setback, 1, rng)
    parked = spawn_parked(town, cfg, len(driving.vehicles) + 1, rng, network.swept)
    steps, warm = int(np.ceil(duration_s / DT_S - 1e-9)), round(WARMUP_S / DT_S)
    n = len(driving.vehicles)
    xy = np.empty((steps + 1, n + len(parked.vehicles), 2))
    yaw = np.empty((steps + 1, n + len(parked.vehicles)))
    xy[:, n:], yaw[:, n:] = parked.xy, parked.yaw
    if n:
        sim = Simulation(network, driving, parked, plan_signals(town, cfg), cfg, rng)
        for k in range(warm + steps + 1):
            if k >= warm:
                xy[k - warm, :n], yaw[k - warm, :n] = sim.pose()
            if k < warm + steps:
                sim.step()
    return Traffic(tuple(driving.vehicles + parked.vehicles), float(duration_s), DT_S, xy, yaw)
