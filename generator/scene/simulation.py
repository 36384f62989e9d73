"""The driving vehicles' simulation, one fixed step at a time (pure numpy + rng).

IDM car following along lanes and intersection connectors, intersections granted to
non-conflicting movements only (longest-waiting first), random stops, and a collision guard that
holds back any vehicle near an intersection whose next pose would touch another one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from coperception_uavs.config import TrafficConfig
from generator.scene.intersections import (
    SIZE_CLASSES,
    Paths,
    build_paths,
    intersection_tables,
    overlapping,
    pose_on,
)
from generator.scene.town import Town
from generator.scene.vehicles import Driving, Parked

log = logging.getLogger(__name__)

DT_S = 0.1
MIN_GAP_M = 2.0  # bumper to bumper, never less between consecutive vehicles of a lane
STOPPED_MPS = 0.3
_IDM_S0, _IDM_T, _IDM_A, _IDM_B = 2.5, 1.2, 1.5, 2.5
_MAX_BRAKE = 8.0
_REQUEST_M = 25.0  # a vehicle asks for the intersection when its front is this close
_GUARD_PAD_M = 0.2  # inflation of every footprint in the collision guard


@dataclass(frozen=True, eq=False)
class RoadNetwork:
    """What a simulation of a town never changes: its lane graph, movement paths and
    intersection tables (``conflicts`` and the lanes' waiting ``setback``)."""

    town: Town
    paths: Paths
    conflicts: np.ndarray
    setback: np.ndarray

    @classmethod
    def of(cls, town: Town) -> RoadNetwork:
        paths = build_paths(town)
        conflicts, setback = intersection_tables(paths)
        return cls(town, paths, conflicts, setback)


class Simulation:
    """Mutable state of the driving vehicles, stepped ``DT_S`` at a time: intersection grants,
    IDM car following, stop plans and the :class:`CollisionGuard`."""

    def __init__(
        self,
        network: RoadNetwork,
        driving: Driving,
        parked: Parked,
        cfg: TrafficConfig,
        rng: np.random.Generator,
    ) -> None:
        self.town, self.paths, self.cfg, self.rng = network.town, network.paths, cfg, rng
        vehicles, lane, s = driving.vehicles, driving.lane, driving.s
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
        self.last_from = np.full(self.paths.num_lanes, -1)  # holder that came from each lane
        big = (self.length > SIZE_CLASSES[0][0]) | (2 * self.half[:, 1] > SIZE_CLASSES[0][1])
        self.size_class = big.astype(int)
        self.conflicts, self.setback = network.conflicts, network.setback
        self.guard = CollisionGuard(self.town, parked, self.half)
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
        p = self.paths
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
        while len(near):
            movers = self.guard.movers(xy, yaw, near, moved)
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


class CollisionGuard:
    """Footprint overlap tests of the vehicles the guard checks, against every driving vehicle
    and the parked ones near an intersection (only those can meet a checked vehicle)."""

    def __init__(self, town: Town, parked: Parked, driving_half: np.ndarray) -> None:
        node_dist = np.linalg.norm(parked.xy[:, None] - town.nodes[None], axis=-1).min(
            axis=1, initial=np.inf
        )
        keep = node_dist < 45.0
        self._parked_xy, self._parked_yaw = parked.xy[keep], parked.yaw[keep]
        self._half = np.concatenate([driving_half, parked.half[keep]]) + _GUARD_PAD_M
        self._radius = np.hypot(self._half[:, 0], self._half[:, 1])

    def movers(
        self, xy: np.ndarray, yaw: np.ndarray, near: np.ndarray, moved: np.ndarray
    ) -> np.ndarray:
        """Moving driving vehicles <int: M> whose footprint at (``xy`` <D, 2>, ``yaw`` <D>)
        touches another one, among the pairs of a ``near`` vehicle."""
        n, half, radius = len(xy), self._half, self._radius
        all_xy = np.concatenate([xy, self._parked_xy])
        all_yaw = np.concatenate([yaw, self._parked_yaw])
        d2 = np.sum((all_xy[near][:, None] - all_xy[None]) ** 2, axis=-1)
        close = d2 < (radius[near][:, None] + radius[None]) ** 2
        close[np.arange(len(near)), near] = False
        a, j = np.nonzero(close)
        i = near[a]
        hit = overlapping(all_xy[i], all_yaw[i], half[i], all_xy[j], all_yaw[j], half[j])
        pair = np.concatenate([i[hit], j[hit]])
        return np.unique(pair[pair < n][moved[pair[pair < n]]])
