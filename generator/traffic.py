"""Vehicles of a town: parked ones on curb and lot spots, driving ones following the lane graph.

Driving vehicles are simulated at a fixed step: IDM car following along lanes and intersection
connectors (cubic Bézier curves from a lane's end to its successor's start; paths and conflict
tables in :mod:`generator.intersections`), intersections granted to non-conflicting movements
only (longest-waiting first), random stops, and a
collision guard that holds back any vehicle near an intersection whose next pose would touch
another one. Poses are recorded every step and interpolated by :meth:`Traffic.state`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from coperception_uavs import geometry, schema
from coperception_uavs.config import TrafficConfig
from generator.intersections import (
    SIZE_CLASSES,
    Paths,
    build_paths,
    intersection_tables,
    overlapping,
    pose_on,
)
from generator.town import Town

log = logging.getLogger(__name__)

DT_S = 0.1
WARMUP_S = 20.0
MIN_GAP_M = 2.0  # bumper to bumper, never less between consecutive vehicles of a lane
STOPPED_MPS = 0.3
_IDM_S0, _IDM_T, _IDM_A, _IDM_B = 2.5, 1.2, 1.5, 2.5
_MAX_BRAKE = 8.0
_REQUEST_M = 25.0  # a vehicle asks for the intersection when its front is this close
_GUARD_PAD_M = 0.2  # inflation of every footprint in the collision guard
_SPAWN_GAP_M = 6.0
PATH_SAMPLES = 48
_UTURN_REACH_M = 8.0

_COLOURS = {
    "car": ((0.92, 0.92, 0.92), (0.08, 0.08, 0.09), (0.65, 0.66, 0.68), (0.40, 0.41, 0.43),
            (0.10, 0.16, 0.40), (0.62, 0.08, 0.08), (0.10, 0.28, 0.16), (0.78, 0.72, 0.58),
            (0.95, 0.80, 0.10)),
    "van": ((0.95, 0.95, 0.95), (0.65, 0.66, 0.68), (0.10, 0.16, 0.40), (0.15, 0.15, 0.16)),
    "truck": ((0.95, 0.95, 0.95), (0.70, 0.12, 0.10), (0.12, 0.25, 0.55), (0.90, 0.45, 0.08),
              (0.20, 0.40, 0.20)),
    "bus": ((0.95, 0.78, 0.10), (0.92, 0.92, 0.92), (0.70, 0.10, 0.10), (0.10, 0.30, 0.60)),
}  # fmt: skip


# --------------------------------------------------------------------------- public data
@dataclass(frozen=True)
class Vehicle:
    """One vehicle of a flight; ``instance`` is 1-based, ``size`` = ``[w, l, h]`` metres."""

    instance: int
    type: str
    category: str
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    parked: bool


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
        return np.array([geometry.yaw_quat(float(a)) for a in self.yaw]).reshape(-1, 4)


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


# --------------------------------------------------------------------------- vehicles
def _draw_vehicles(
    types: list[str], parked: bool, first_instance: int, rng: np.random.Generator
) -> list[Vehicle]:
    out = []
    for k, name in enumerate(types):
        vt = schema.VEHICLE_TYPES[name]
        size = np.asarray(vt.size) * (1 + vt.size_jitter * rng.uniform(-1.0, 1.0, 3))
        palette = _COLOURS[name]
        rgb = np.clip(
            np.asarray(palette[rng.integers(len(palette))]) + rng.uniform(-0.03, 0.03, 3), 0, 1
        )
        out.append(
            Vehicle(
                first_instance + k, name, vt.category, tuple(float(v) for v in size),
                (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0), parked,
            )
        )  # fmt: skip
    return out


def _type_weights(
    cfg: TrafficConfig, fits: tuple[float, float] | None = None
) -> tuple[list[str], np.ndarray]:
    """Vehicle types and normalised weights; with ``fits`` = (length, width) only the types whose
    largest jittered size fits in such a spot (empty if none does)."""
    names = []
    for name, weight in cfg.type_weights.items():
        vt = schema.VEHICLE_TYPES[name]
        w, length = (d * (1 + vt.size_jitter) for d in vt.size[:2])
        if weight > 0 and (fits is None or (length <= fits[0] - 0.4 and w <= fits[1] - 0.2)):
            names.append(name)
    weights = np.array([cfg.type_weights[n] for n in names], dtype=float)
    return names, weights / weights.sum() if len(names) else weights


def _spawn_driving(
    town: Town,
    cfg: TrafficConfig,
    setback: np.ndarray,
    first_instance: int,
    rng: np.random.Generator,
) -> tuple[list[Vehicle], np.ndarray, np.ndarray]:
    """Driving vehicles spread over the lanes, behind their waiting setbacks <float: L>:
    vehicles, lane ids <int: D>, centre arc lengths <float: D>."""
    full = np.array([lane.length for lane in town.lanes])
    count = round(cfg.vehicles_per_km_lane * full.sum() / 1000.0)
    lengths = np.maximum(full - setback, 0.0)
    names, weights = _type_weights(cfg)
    types = [str(t) for t in rng.choice(names, size=count, p=weights)] if count else []
    drafted = _draw_vehicles(types, False, 0, rng)
    per_lane = rng.choice(len(lengths), size=count, p=lengths / lengths.sum()) if count else []
    kept, lane_ids, s = [], [], []
    for lane in range(len(lengths)):
        group = [drafted[k] for k in np.flatnonzero(np.asarray(per_lane) == lane)]
        while (
            group
            and sum(v.size[1] for v in group) + (len(group) + 1) * _SPAWN_GAP_M > lengths[lane]
        ):
            group.pop()
        free = lengths[lane] - sum(v.size[1] for v in group) - (len(group) + 1) * _SPAWN_GAP_M
        offsets = np.sort(rng.uniform(0.0, free, len(group)))
        rear = 0.0
        for v, u in zip(group, offsets, strict=True):
            kept.append(v), lane_ids.append(lane), s.append(u + rear + v.size[1] / 2)
            rear += v.size[1] + _SPAWN_GAP_M
    vehicles = [
        Vehicle(first_instance + k, v.type, v.category, v.size, v.rgba, False)
        for k, v in enumerate(kept)
    ]
    return vehicles, np.array(lane_ids, dtype=int), np.array(s, dtype=float)


def _spawn_parked(
    town: Town, cfg: TrafficConfig, first_instance: int, rng: np.random.Generator
) -> tuple[list[Vehicle], np.ndarray, np.ndarray]:
    """Parked vehicles: vehicles, centres <float: n, 2> and headings <float: n>."""
    curb = [p for p in town.parking if p.kind == "curb"]
    lot = [p for p in town.parking if p.kind == "lot"]
    curb_km = sum(p.length for p in curb) / 1000.0
    n_curb = min(len(curb), round(cfg.parked_per_km_curb * curb_km))
    n_lot = round(cfg.lot_occupancy * len(lot))
    spots = (
        [curb[k] for k in np.sort(rng.choice(len(curb), n_curb, replace=False))] if n_curb else []
    )
    spots += [lot[k] for k in np.sort(rng.choice(len(lot), n_lot, replace=False))] if n_lot else []
    types, used = [], []
    for spot in spots:
        names, weights = _type_weights(cfg, (spot.length, spot.width))
        if names:
            types.append(str(rng.choice(names, p=weights)))
            used.append(spot)
    vehicles = _draw_vehicles(types, True, first_instance, rng)
    xy = np.array([[p.x, p.y] for p in used], dtype=float).reshape(-1, 2)
    return vehicles, xy, np.array([p.yaw for p in used], dtype=float)


# --------------------------------------------------------------------------- simulation
class _Simulation:
    """Mutable state of the driving vehicles (private to :func:`simulate_traffic`)."""

    def __init__(
        self, town: Town, paths: Paths, vehicles: list[Vehicle], lane: np.ndarray, s: np.ndarray,
        parked_xy: np.ndarray, parked_yaw: np.ndarray, parked_half: np.ndarray,
        tables: tuple[np.ndarray, np.ndarray], cfg: TrafficConfig, rng: np.random.Generator,
    ) -> None:  # fmt: skip
        self.town, self.paths, self.cfg, self.rng = town, paths, cfg, rng
        n = len(vehicles)
        self.length = np.array([v.size[1] for v in vehicles], dtype=float).reshape(n)
        self.half = np.column_stack([self.length / 2, [v.size[0] / 2 for v in vehicles]]).reshape(
            n, 2
        )
        heavy = np.array([v.type in ("truck", "bus") for v in vehicles], dtype=bool).reshape(n)
        self.v0 = rng.uniform(*cfg.speed_mps, n) * np.where(heavy, 0.85, 1.0)
        self.v = 0.5 * self.v0
        self.path, self.s = lane.copy(), s.copy()
        self.conn = np.zeros(n, dtype=int)
        self.held = np.full(n, -1)
        self.passed = np.zeros(n, dtype=bool)
        self.stop_front = np.full(n, np.nan)
        self.dwell = np.zeros(n)
        self.wait = np.zeros(n)
        self.reserved = np.full(n, -1)  # connector reserved by a vehicle holding an intersection
        self.last_from = np.full(paths.num_lanes, -1)  # holder that came from each lane
        big = (self.length > SIZE_CLASSES[0][0]) | (2 * self.half[:, 1] > SIZE_CLASSES[0][1])
        self.size_class = big.astype(int)
        self.conflicts, self.setback = tables
        # Only parked vehicles near an intersection can meet a vehicle the guard checks.
        node_dist = np.linalg.norm(parked_xy[:, None] - town.nodes[None], axis=-1).min(
            axis=1, initial=np.inf
        )
        keep = node_dist < 45.0
        self.parked_near = (parked_xy[keep], parked_yaw[keep], parked_half[keep])
        for i in range(n):
            self._enter_lane(i, int(lane[i]))

    def _enter_lane(self, i: int, lane: int) -> None:
        """Chooses the next turn and, with ``stop_probability``, a stop on this lane."""
        succ = self.town.successors[lane]
        self.conn[i] = self.paths.connector[(lane, succ[self.rng.integers(len(succ))])]
        self.stop_front[i] = np.nan
        if self.rng.random() < self.cfg.stop_probability:
            end = self.paths.length[lane] - self.setback[lane] - 1.0
            lo = self.length[i] + 6.0
            mid = self.rng.random() < 0.5 and end - 8.0 > lo
            self.stop_front[i] = self.rng.uniform(lo, end - 8.0) if mid else end
            self.dwell[i] = self.rng.uniform(1.5, 6.0) if mid else self.rng.uniform(1.0, 3.0)

    def pose(
        self, path: np.ndarray | None = None, s: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        return pose_on(self.paths, self.path if path is None else path, self.s if s is None else s)

    def _order(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Same-path leader of each vehicle (-1: none) and, per path, the rear arc length and
        speed of its rearmost vehicle (inf / 0 when empty)."""
        n_paths = len(self.paths.length)
        order = np.lexsort((self.s, self.path))
        ps = self.path[order]
        lead = np.full(len(order), -1)
        same = ps[1:] == ps[:-1]
        lead[order[:-1][same]] = order[1:][same]
        first = np.ones(len(order), dtype=bool)
        first[1:] = ~same
        tail_rear, tail_v = np.full(n_paths, np.inf), np.zeros(n_paths)
        tail_rear[ps[first]] = (self.s - self.length / 2)[order][first]
        tail_v[ps[first]] = self.v[order][first]
        return lead, tail_rear, tail_v

    def _grant(self, lead: np.ndarray, tail_rear: np.ndarray) -> None:
        """Lets front vehicles into their intersection, longest-waiting first, when their movement
        conflicts with no reserved one and the lane beyond has room for them."""
        p = self.paths
        on_lane = self.path < p.num_lanes
        to_end = p.length[self.path] - self.s - self.length / 2
        front = on_lane & (lead < 0) & (to_end < _REQUEST_M)
        self.wait[front & (self.v < STOPPED_MPS)] += DT_S
        room = tail_rear[p.to_lane[self.conn]] >= self.length + 4.0
        cand = np.flatnonzero(front & (self.held < 0) & np.isnan(self.stop_front) & room)
        node = p.end_node[self.path]
        active: dict[int, list[int]] = {}
        for j in np.flatnonzero(self.held >= 0):
            active.setdefault(int(self.held[j]), []).append(j)
        for i in cand[np.lexsort((to_end[cand], -self.wait[cand]))]:
            holders = active.setdefault(int(node[i]), [])
            if holders:
                c = self.conn[i] - p.num_lanes
                table = self.conflicts[self.size_class[i], self.size_class[holders], c]  # <H, C>
                if table[np.arange(len(holders)), self.reserved[holders] - p.num_lanes].any():
                    continue
            self.held[i], self.reserved[i], self.wait[i] = node[i], self.conn[i], 0.0
            self.last_from[self.path[i]] = i
            holders.append(i)

    def _gaps(
        self, lead: np.ndarray, tail_rear: np.ndarray, tail_v: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """Per vehicle: bumper gap to what is ahead, its speed, and the most it may advance."""
        p, n = self.paths, len(self.s)
        length, s = self.length, self.s
        left = p.length[self.path] - s  # centre to the end of the current path
        gap, v_lead, hard = np.full(n, np.inf), np.zeros(n), np.full(n, np.inf)
        has = lead >= 0
        li = lead[has]
        gap[has] = s[li] - s[has] - (length[li] + length[has]) / 2
        v_lead[has], hard[has] = self.v[li], gap[has] - MIN_GAP_M
        on_lane = self.path < p.num_lanes
        granted = on_lane & (self.held == p.end_node[self.path]) & ~self.passed
        # Beyond the path: the rearmost vehicle of the lane after the connector.
        out = np.where(on_lane, p.to_lane[self.conn], p.to_lane[self.path])
        through = ~has & (~on_lane | granted)
        extra = np.where(on_lane, p.length[self.conn], 0.0)
        g = left + extra + tail_rear[out] - length / 2
        gap[through], v_lead[through], hard[through] = (
            g[through],
            tail_v[out][through],
            g[through] - MIN_GAP_M,
        )
        # Not granted: stop at the lane's end, behind the holder if it came from this lane.
        wait = ~has & on_lane & ~granted
        h = self.last_from[np.where(on_lane, self.path, 0)]
        behind = wait & (h >= 0) & (self.path[np.maximum(h, 0)] >= p.num_lanes)
        hb = h[behind]
        g_h = left[behind] + s[hb] - length[hb] / 2 - length[behind] / 2
        gap[behind], hard[behind] = g_h, g_h - MIN_GAP_M
        setback = self.setback[np.where(on_lane, self.path, 0)]
        self._virtual(gap, v_lead, hard, wait, left - setback - length / 2 - 0.5)
        planned = on_lane & ~np.isnan(self.stop_front)
        self._virtual(gap, v_lead, hard, planned, self.stop_front - s - length / 2)
        return gap, v_lead, hard

    @staticmethod
    def _virtual(
        gap: np.ndarray, v_lead: np.ndarray, hard: np.ndarray, mask: np.ndarray, dist: np.ndarray
    ) -> None:
        """A standing obstacle ``dist`` ahead of the front bumper of the ``mask`` vehicles."""
        d = np.where(mask, np.maximum(dist, 0.0), np.inf)
        closer = d + _IDM_S0 < gap
        gap[closer], v_lead[closer] = d[closer] + _IDM_S0, 0.0
        np.minimum(hard, d, out=hard)

    def _advance(self, gap: np.ndarray, v_lead: np.ndarray, hard: np.ndarray) -> np.ndarray:
        """IDM acceleration; returns the step's advance <float: D> (speeds updated)."""
        v = self.v
        s_star = _IDM_S0 + v * _IDM_T + v * (v - v_lead) / (2 * np.sqrt(_IDM_A * _IDM_B))
        acc = _IDM_A * (
            1 - (v / self.v0) ** 4 - (np.maximum(s_star, 0.0) / np.maximum(gap, 0.1)) ** 2
        )
        v_new = np.maximum(v + np.clip(acc, -_MAX_BRAKE, _IDM_A) * DT_S, 0.0)
        ds = np.clip(0.5 * (v + v_new) * DT_S, 0.0, np.maximum(hard, 0.0))
        self.v = np.minimum(v_new, 2 * ds / DT_S - v + 1e-9).clip(0.0)
        return ds

    def _tentative(self, ds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Path and arc length after advancing ``ds`` (a vehicle moves onto at most one new path)."""
        p = self.paths
        s = self.s + ds
        over = s > p.length[self.path]
        nxt = np.where(self.path < p.num_lanes, self.conn, p.to_lane[self.path])
        path = np.where(over, nxt, self.path)
        return path, np.where(over, s - p.length[self.path], s)

    def _guard(self, ds: np.ndarray) -> np.ndarray:
        """Holds back (``ds = 0``, speed 0) every moving vehicle whose next footprint would touch
        another one. Only vehicles near or inside an intersection are tested: elsewhere lanes are
        parallel, 3.5 m apart, and car following keeps ``MIN_GAP_M`` along each lane."""
        p, n = self.paths, len(ds)
        path_t, s_t = self._tentative(ds)
        xy, yaw = self.pose(path_t, s_t)
        old_xy, old_yaw = self.pose()
        rear_in, front_in = (
            s_t - self.length / 2 < 1.0,
            p.length[path_t] - s_t - self.length / 2 < 1.0,
        )
        near = np.flatnonzero(
            (self.path >= p.num_lanes) | (path_t >= p.num_lanes) | rear_in | front_in
        )
        moved = ds > 0
        parked_xy, parked_yaw, parked_half = self.parked_near
        half = np.concatenate([self.half, parked_half]) + _GUARD_PAD_M
        radius = np.hypot(half[:, 0], half[:, 1])
        while len(near):
            all_xy, all_yaw = np.concatenate([xy, parked_xy]), np.concatenate([yaw, parked_yaw])
            d2 = np.sum((all_xy[near][:, None] - all_xy[None]) ** 2, axis=-1)
            close = d2 < (radius[near][:, None] + radius[None]) ** 2
            close[np.arange(len(near)), near] = False
            a, j = np.nonzero(close)
            i = near[a]
            hit = overlapping(all_xy[i], all_yaw[i], half[i], all_xy[j], all_yaw[j], half[j])
            pair = np.concatenate([i[hit], j[hit]])
            movers = np.unique(pair[pair < n][moved[pair[pair < n]]])
            if len(movers) == 0:
                break
            log.debug("collision guard holds back %d vehicles", len(movers))
            ds[movers], self.v[movers], moved[movers] = 0.0, 0.0, False
            xy[movers], yaw[movers] = old_xy[movers], old_yaw[movers]
        return ds

    def _commit(self, ds: np.ndarray) -> None:
        """Moves the vehicles, switches paths, releases intersections and updates stop plans."""
        p = self.paths
        self.s = self.s + ds
        for i in np.flatnonzero(self.s > p.length[self.path]):
            self.s[i] -= p.length[self.path[i]]
            if self.path[i] < p.num_lanes:
                self.path[i] = self.conn[i]
            else:
                lane = int(p.to_lane[self.path[i]])
                self.path[i], self.passed[i] = lane, True
                self._enter_lane(i, lane)
        on_lane = self.path < p.num_lanes
        release = (self.held >= 0) & self.passed & on_lane & (self.s - self.length / 2 >= 0.5)
        gone = np.flatnonzero(release)
        from_lane = p.from_lane[self.reserved[gone]]
        mine = self.last_from[from_lane] == gone
        self.last_from[from_lane[mine]] = -1
        self.held[gone], self.reserved[gone], self.passed[gone] = -1, -1, False
        planned = on_lane & ~np.isnan(self.stop_front)
        dist = self.stop_front - self.s - self.length / 2
        arrived = planned & (dist < 1.5) & (self.v < STOPPED_MPS)
        self.dwell[arrived] -= DT_S
        self.stop_front[planned & ((arrived & (self.dwell <= 0)) | (dist < -0.5))] = np.nan

    def step(self) -> None:
        lead, tail_rear, tail_v = self._order()
        self._grant(lead, tail_rear)
        ds = self._advance(*self._gaps(lead, tail_rear, tail_v))
        self._commit(self._guard(ds))


def simulate_traffic(
    town: Town, cfg: TrafficConfig, duration_s: float, rng: np.random.Generator
) -> Traffic:
    """Spawns parked and driving vehicles and simulates ``duration_s`` seconds (after a warm-up).

    Vehicles are ordered driving first, then parked; instances are ``1..V`` in that order.
    """
    if duration_s < 0:
        raise ValueError(f"duration_s must be >= 0, got {duration_s}")
    paths = build_paths(town)
    tables = intersection_tables(paths)
    driving, lane, s = _spawn_driving(town, cfg, tables[1], 1, rng)
    parked, parked_xy, parked_yaw = _spawn_parked(town, cfg, len(driving) + 1, rng)
    parked_half = np.array([[v.size[1] / 2, v.size[0] / 2] for v in parked], dtype=float).reshape(
        -1, 2
    )
    steps, warm = int(np.ceil(duration_s / DT_S - 1e-9)), round(WARMUP_S / DT_S)
    n = len(driving)
    xy = np.empty((steps + 1, n + len(parked), 2))
    yaw = np.empty((steps + 1, n + len(parked)))
    xy[:, n:], yaw[:, n:] = parked_xy, parked_yaw
    if n:
        sim = _Simulation(
            town, paths, driving, lane, s, parked_xy, parked_yaw, parked_half, tables, cfg, rng
        )
        for k in range(warm + steps + 1):
            if k >= warm:
                xy[k - warm, :n], yaw[k - warm, :n] = sim.pose()
            if k < warm + steps:
                sim.step()
    return Traffic(tuple(driving + parked), float(duration_s), DT_S, xy, yaw)
