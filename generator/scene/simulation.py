"""The driving vehicles' simulation, one fixed step at a time (pure numpy + rng).

IDM car following along lanes and intersection connectors (a lane's front vehicle follows the
rearmost one on the connectors leaving it, or the lane beyond), intersections shared movement
by movement, random stops, and a collision guard that holds back any vehicle near an
intersection whose next pose would touch another one (a backstop: the rules below keep
footprints apart on their own).

A lane's front vehicle joins its intersection's queue :data:`_REQUEST_M` before its waiting
point, once the lane beyond has room for it and, at a signalised crossing
(:mod:`generator.scene.signals`), its signal shows green (amber: only if it could not stop
comfortably any more); a grant not yet acted on is taken back when the signal leaves green. Queued vehicles pass in a fixed order: first those
that can no longer stop comfortably before their waiting point, in the order they got there,
then the others by when they would. Each gives way only where it matters: it may drive on until
its footprint would come near the path of one before it that has not yet gone past its own
(:class:`~generator.scene.intersections.Conflicts`). So platoons follow their leader through,
compatible movements (opposite straights, right turns beside them) flow together, and a
crossing vehicle moves up to the path it must cross and goes the moment the last vehicle before
it has passed (gap acceptance), rather than waiting for the whole intersection to empty.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from coperception_uavs.core.config import TrafficConfig
from generator.scene.intersections import SIZE_CLASSES, overlapping, pose_on
from generator.scene.network import RoadNetwork
from generator.scene.signals import AMBER, GREEN, SignalController, SignalPlan
from generator.scene.town import Town
from generator.scene.vehicles import Driving, Parked

log = logging.getLogger(__name__)

DT_S = 0.1
MIN_GAP_M = 2.0  # bumper to bumper, never less between consecutive vehicles of a lane
STOPPED_MPS = 0.3
_IDM_S0, _IDM_T, _IDM_A, _IDM_B = 2.5, 1.2, 1.5, 2.5
_MAX_BRAKE = 8.0
_REQUEST_M = 30.0  # a front vehicle asks for its intersection this far from its waiting point
_ROOM_M = 4.0  # free lane beyond the intersection a vehicle needs, besides its length
_GUARD_PAD_M = 0.2  # inflation of every footprint in the collision guard


class Simulation:
    """Mutable state of the driving vehicles, stepped ``DT_S`` at a time: intersection grants,
    IDM car following, stop plans and the :class:`CollisionGuard`."""

    def __init__(
        self,
        network: RoadNetwork,
        driving: Driving,
        parked: Parked,
        signals: SignalPlan,
        cfg: TrafficConfig,
        rng: np.random.Generator,
    ) -> None:
        self.town, self.paths, self.cfg, self.rng = network.town, network.paths, cfg, rng
        self.signals, self.t = SignalController(signals), 0.0
        self.tables, self.setback, self.turns = network.conflicts, network.setback, network.turns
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
        self.conn = np.zeros(n, dtype=int)  # connector chosen at the end of the current lane
        self.held = np.full(n, -1)  # node whose intersection the vehicle holds
        self.passed = np.zeros(n, dtype=bool)  # a holder already on the lane beyond
        self.stop_front = np.full(n, np.nan)
        self.dwell = np.zeros(n)
        self.wait = np.zeros(n)
        self.reserved = np.full(n, -1)  # connector of the held intersection
        self.rank = np.full(n, -1)  # order in which queued vehicles committed (-1: not yet)
        self.next_rank = 0
        big = (self.length > SIZE_CLASSES[0][0]) | (2 * self.half[:, 1] > SIZE_CLASSES[0][1])
        self.size_class = big.astype(int)
        self.guard = CollisionGuard(self.town, parked, self.half)
        for i in range(n):
            self._enter_lane(i, int(lane[i]))

    def _enter_lane(self, i: int, lane: int) -> None:
        """Chooses the next turn and, with ``stop_probability``, a stop on this lane."""
        succ = self.town.successors[lane]
        pick = min(int(np.searchsorted(self.turns[lane], self.rng.random())), len(succ) - 1)
        self.conn[i] = self.paths.connector[(lane, succ[pick])]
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

    def _progress(self) -> np.ndarray:
        """<float: D> each vehicle's centre arc length along its (reserved or chosen) connector:
        negative before it, beyond the connector's length once on the lane after it."""
        p = self.paths
        on_lane = self.path < p.num_lanes
        conn = np.where(self.held >= 0, self.reserved, self.conn)
        return np.where(
            on_lane,
            np.where(self.passed, p.length[conn] + self.s, self.s - p.length[self.path]),
            self.s,
        )

    def _to_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """<bool: D> on a lane, <int: D> that lane (0 on a connector) and <float: D> how far the
        front is from the lane's waiting point (meaningless on a connector)."""
        on_lane = self.path < self.paths.num_lanes
        lane = np.where(on_lane, self.path, 0)
        return (
            on_lane,
            lane,
            self.paths.length[lane] - self.setback[lane] - self.s - self.length / 2,
        )

    def _revoke(self, aspects: np.ndarray) -> None:
        """Takes back, once their signal leaves green, the grants of vehicles still on their lane
        that can stop comfortably (not yet ranked, :meth:`_priority`)."""
        on_lane, lane, _ = self._to_wait()
        back = on_lane & (self.held >= 0) & ~self.passed & (self.rank < 0)
        back &= aspects[lane] != GREEN
        self.held[back], self.reserved[back] = -1, -1

    def _grant(self, lead: np.ndarray, tail_rear: np.ndarray, aspects: np.ndarray) -> None:
        """Queues front vehicles for their intersection (longest-waiting first) when their
        signal shows green (amber: only those that could not stop comfortably) and the lane
        beyond has room for them."""
        p = self.paths
        on_lane, lane, to_wait = self._to_wait()
        front = on_lane & (lead < 0) & (self.held < 0) & (to_wait < _REQUEST_M)
        self.wait[front & (self.v < STOPPED_MPS)] += DT_S
        must_go = (self.v > 1.0) & (to_wait <= self.v**2 / (2 * _IDM_B) + 1.0)
        go = (aspects[lane] == GREEN) | ((aspects[lane] == AMBER) & must_go)
        cand = np.flatnonzero(front & go & np.isnan(self.stop_front))
        if len(cand) == 0:
            return
        coming = (self.held >= 0) & ~self.passed
        committed = np.bincount(
            p.to_lane[self.reserved[coming]],
            weights=(self.length + _IDM_S0)[coming],
            minlength=p.num_lanes,
        )
        # Free lane beyond: to its rearmost vehicle, or to its waiting point; an empty lane too
        # short for a vehicle still takes it (it waits there with its rear in the intersection).
        lanes = slice(0, p.num_lanes)
        space = np.minimum(tail_rear[lanes], p.length[lanes] - self.setback - 0.5)
        empty = np.isinf(tail_rear[lanes])
        for i in cand[np.lexsort((to_wait[cand], -self.wait[cand]))]:
            target = p.to_lane[self.conn[i]]
            need = self.length[i] + _ROOM_M
            if empty[target] and committed[target] == 0:
                need = min(need, space[target])
            if space[target] - committed[target] < need:
                continue
            self.held[i], self.reserved[i], self.wait[i] = p.end_node[lane[i]], self.conn[i], 0.0
            committed[target] += self.length[i] + _IDM_S0

    def _priority(self) -> np.ndarray:
        """<float: D> the order in which queued vehicles pass: first those committed (that could
        not stop comfortably before their waiting point any more), in the order they committed,
        then the others by when they would reach their waiting point."""
        on_lane, _, to_wait = self._to_wait()
        eta = np.maximum(to_wait, 0.0) / np.maximum(self.v, 1.0)
        near = to_wait <= self.v**2 / (2 * _IDM_B) + 1.0
        new = np.flatnonzero((self.held >= 0) & (self.rank < 0) & (~on_lane | self.passed | near))
        new = new[np.argsort(eta[new], kind="stable")]
        self.rank[new] = self.next_rank + np.arange(len(new))
        self.next_rank += len(new)
        return np.where(self.rank >= 0, self.rank, self.next_rank + eta)

    def _yields(self) -> np.ndarray:
        """<float: D> how far each vehicle of an intersection's queue may advance before it would
        come near the path of one before it (:meth:`_priority`) that has not gone past its own
        (inf: any)."""
        out = np.full(len(self.s), np.inf)
        queued = np.flatnonzero(self.held >= 0)
        key = self._priority()[queued]
        earlier = (self.held[queued, None] == self.held[None, queued]) & (
            key[:, None] > key[None]
        )  # [later, earlier]
        earlier &= ~self.passed[queued, None]
        later, first = np.nonzero(earlier)
        if len(later) == 0:
            return out
        i, j = queued[later], queued[first]
        tables, node, progress = self.tables, self.held[i], self._progress()
        a, b = self.size_class[i], self.size_class[j]
        k, m = tables.local[self.reserved[i]], tables.local[self.reserved[j]]
        in_way = progress[j] < tables.clear[node, a, b, k, m]
        enter = np.where(
            progress[j] >= 0, tables.enter_on[node, b, a, m, k], tables.enter[node, b, a, m, k]
        )
        room = enter - progress[i]
        np.minimum.at(out, i[in_way], room[in_way])
        return out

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
        lane = np.where(on_lane, self.path, 0)
        exit_rear, exit_v = self._exits()
        granted = on_lane & (self.held == p.end_node[self.path]) & ~self.passed
        # Through the connector (granted, or on it): the rearmost vehicle of the lane beyond.
        out = np.where(on_lane, p.to_lane[self.conn], p.to_lane[self.path])
        beyond = tail_rear[out] + np.where(on_lane, p.length[self.conn], 0.0)
        g_out = np.where(~on_lane | granted, left + beyond - length / 2, np.inf)
        # A lane's front vehicle also follows the rearmost one on the connectors leaving it.
        g_exit = np.where(on_lane, left + exit_rear[lane] - length / 2, np.inf)
        by_exit = g_exit < g_out
        g = np.where(by_exit, g_exit, g_out)
        follow = ~has & np.isfinite(g)
        gap[follow], hard[follow] = g[follow], g[follow] - MIN_GAP_M
        v_lead[follow] = np.where(by_exit, exit_v[lane], tail_v[out])[follow]
        # Not queued: stop at the waiting point; queued: give way to those queued earlier.
        wait = ~has & on_lane & ~granted
        self._virtual(gap, v_lead, hard, wait, left - self.setback[lane] - length / 2 - 0.5)
        give_way = self._yields()
        self._virtual(gap, v_lead, hard, np.isfinite(give_way), give_way)
        planned = on_lane & ~np.isnan(self.stop_front)
        self._virtual(gap, v_lead, hard, planned, self.stop_front - s - length / 2)
        return gap, v_lead, hard

    def _exits(self) -> tuple[np.ndarray, np.ndarray]:
        """Per lane <float: L>: rear arc length and speed of the rearmost vehicle on the
        connectors leaving it (inf / 0 when none)."""
        p = self.paths
        on_conn = np.flatnonzero(self.path >= p.num_lanes)
        rear, speed = np.full(p.num_lanes, np.inf), np.zeros(p.num_lanes)
        src = p.from_lane[self.path[on_conn]]
        order = np.lexsort((self.s[on_conn], src))
        first = np.ones(len(order), dtype=bool)
        first[1:] = src[order][1:] != src[order][:-1]
        pick = on_conn[order][first]
        rear[src[order][first]] = self.s[pick] - self.length[pick] / 2
        speed[src[order][first]] = self.v[pick]
        return rear, speed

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
        """Path and arc length after advancing ``ds`` (onto at most one new path)."""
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
        gone = (self.held >= 0) & self.passed & on_lane & (self.s - self.length / 2 >= 0.5)
        self.held[gone], self.reserved[gone], self.passed[gone], self.rank[gone] = -1, -1, False, -1
        planned = on_lane & ~np.isnan(self.stop_front)
        dist = self.stop_front - self.s - self.length / 2
        arrived = planned & (dist < 1.5) & (self.v < STOPPED_MPS)
        self.dwell[arrived] -= DT_S
        self.stop_front[planned & ((arrived & (self.dwell <= 0)) | (dist < -0.5))] = np.nan

    def _demand(self, lead: np.ndarray) -> np.ndarray:
        """<bool: N, 2> whether a phase of a node has a front vehicle within :data:`_REQUEST_M`
        of its waiting point that has not been let through yet."""
        on_lane, lane, to_wait = self._to_wait()
        phase = self.signals.plan.phase[lane]
        asking = on_lane & (lead < 0) & (self.held < 0) & (to_wait < _REQUEST_M) & (phase >= 0)
        out = np.zeros((len(self.town.nodes), 2), dtype=bool)
        out[self.paths.end_node[lane[asking]], phase[asking]] = True
        return out

    def step(self) -> None:
        lead, tail_rear, tail_v = self._order()
        aspects = self.signals.aspects(self.t, self._demand(lead))
        self._revoke(aspects)
        self._grant(lead, tail_rear, aspects)
        ds = self._advance(*self._gaps(lead, tail_rear, tail_v))
        self._commit(self._guard(ds))
        self.t += DT_S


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
        self._reach = float(self._radius.max(initial=0.0))
        self._parked_tree = cKDTree(self._parked_xy) if keep.any() else None

    def _close_pairs(self, all_xy: np.ndarray, near: np.ndarray, n: int) -> np.ndarray:
        """Candidate pairs <int: K, 2> (row in ``near``, index in ``all_xy``): those a k-d tree
        finds within twice the largest bounding radius (a superset of the pairs that touch)."""
        query, reach = cKDTree(all_xy[near]), 2 * self._reach + 1e-6
        found = [
            (query.sparse_distance_matrix(cKDTree(all_xy[:n]), reach, output_type="ndarray"), 0)
        ]
        if self._parked_tree is not None:
            found.append(
                (query.sparse_distance_matrix(self._parked_tree, reach, output_type="ndarray"), n)
            )
        return np.concatenate(
            [np.column_stack([f["i"], f["j"] + offset]) for f, offset in found]
        ).astype(int)

    def movers(
        self, xy: np.ndarray, yaw: np.ndarray, near: np.ndarray, moved: np.ndarray
    ) -> np.ndarray:
        """Moving driving vehicles <int: M> whose footprint at (``xy`` <D, 2>, ``yaw`` <D>)
        touches another one, among the pairs of a ``near`` vehicle."""
        n, half, radius = len(xy), self._half, self._radius
        all_xy = np.concatenate([xy, self._parked_xy])
        all_yaw = np.concatenate([yaw, self._parked_yaw])
        cand = self._close_pairs(all_xy, near, n)
        a, j = cand[:, 0], cand[:, 1]
        i = near[a]
        d2 = np.sum((all_xy[i] - all_xy[j]) ** 2, axis=-1)
        keep = (d2 < (radius[i] + radius[j]) ** 2) & (i != j)
        i, j = i[keep], j[keep]
        hit = overlapping(all_xy[i], all_yaw[i], half[i], all_xy[j], all_yaw[j], half[j])
        pair = np.concatenate([i[hit], j[hit]])
        return np.unique(pair[pair < n][moved[pair[pair < n]]])
