"""Traffic signals of a town's crossings: a two-phase plan per crossing with amber and all-red
clearance, and offsets tuned so that green waves form along the roads (pure numpy).

A crossing (a node where lanes of both axes end) is signalised when at least
``traffic.signal_min_lanes`` lanes arrive there (4: every crossing; 6, the default: those of a
road with two lanes per direction, while two single-lane streets meet at a give-way crossing);
edge nodes, where vehicles U-turn, never are. Phase 0 serves the approaches along y
(northbound and southbound lanes), phase 1 those along x; each phase runs green, amber,
all-red, so approaches of different phases, which cross each other, never have green or amber
at once. Within a phase, turning vehicles give way to the movements they cross as at a
give-way crossing (permissive turns, :mod:`generator.scene.simulation`); the controller
(:class:`SignalController`) skips a phase nobody waits for.

Offsets: a platoon that leaves a crossing at the start of its phase's green and drives at the
design speed ``traffic.green_wave_mps`` to the next signalised crossing of its road arrives
after ``tau`` = distance / speed; it meets green there when the next crossing's offset is
``tau`` later, or a little less. The offsets minimise, by coordinate descent over whole
seconds, the summed share of such platoons that meet red over every road link in both
directions (a grid cannot give every direction a perfect wave; this balances them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs.core.config import TrafficConfig
from generator.scene.town import Town

GREEN, AMBER, RED = 0, 1, 2
_SWEEPS = 6


@dataclass(frozen=True, eq=False)
class SignalPlan:
    """Fixed-time plan of every signalised node: ``phase`` of each lane's approach <int: L>
    (-1: its end node is not signalised), ``offset_s`` <float: N> per node."""

    cycle_s: float
    green_s: float
    amber_s: float
    all_red_s: float
    phase: np.ndarray  # <int: L>
    end_node: np.ndarray  # <int: L>
    offset_s: np.ndarray  # <float: N>

    def red_share(self, arrival_s: np.ndarray) -> np.ndarray:
        """<float: ...> share of a platoon that meets red: it arrives over the first half of a
        green's length from ``arrival_s`` after the next signal's green (of the same phase)
        began (a queue leaves at saturation flow from the start of its green)."""
        x = np.mod(arrival_s + self.cycle_s / 2, self.cycle_s) - self.cycle_s / 2
        window = self.green_s / 2
        inside = np.minimum(x + window, self.green_s) - np.maximum(x, 0.0)
        return 1.0 - np.clip(inside, 0.0, window) / window


class SignalController:
    """Coordinated, semi-actuated operation of a :class:`SignalPlan`: each node's phases change
    only at the plan's switch points (every half cycle, from the node's offset), and at the end
    of a green (``green_s`` into a half cycle) the phase changes — amber, all-red, then the other
    phase's green — only if the other phase has demand; otherwise it stays green for another
    half cycle (a phase nobody waits for is skipped). With demand everywhere this is the
    fixed-time plan."""

    def __init__(self, plan: SignalPlan) -> None:
        self.plan = plan
        n = len(plan.offset_s)
        self.half = np.full(n, np.iinfo(np.int64).min)
        self.serving = np.zeros(n, dtype=int)  # phase with the right of way
        self.changing = np.zeros(n, dtype=bool)  # clearing towards the other phase
        self.decided = np.zeros(n, dtype=bool)

    def aspects(self, t: float, demand: np.ndarray) -> np.ndarray:
        """Advances to time ``t`` (non-decreasing over calls) given which phases have demand
        <bool: N, 2>; returns what each lane's signal shows <int: L>: :data:`GREEN`,
        :data:`AMBER` or :data:`RED` (green for lanes to unsignalised nodes)."""
        p, half_s = self.plan, self.plan.cycle_s / 2
        rel = t - p.offset_s
        half = np.floor(rel / half_s + 1e-9).astype(np.int64)
        into = rel - half * half_s
        first = self.half == np.iinfo(np.int64).min
        self.serving[first] = np.mod(half[first], 2)
        new = (half != self.half) & ~first
        self.serving[new & self.changing] ^= 1
        self.changing[new], self.decided[new | first] = False, False
        self.half = half
        decide = (into >= p.green_s) & ~self.decided
        other = demand[np.arange(len(half)), 1 - self.serving]
        self.changing |= decide & other
        self.decided |= decide
        node, phase = p.end_node, p.phase
        clearing = self.changing[node] & (into[node] >= p.green_s)
        own = phase == self.serving[node]
        out = np.where(own & ~clearing, GREEN, RED)
        out = np.where(own & clearing & (into[node] < p.green_s + p.amber_s), AMBER, out)
        return np.where(phase < 0, GREEN, out)


def lane_axes(town: Town) -> np.ndarray:
    """<int: L> 0 for lanes along y (north- or southbound), 1 for lanes along x."""
    return np.array([0 if abs(lane.direction[1]) > 0.5 else 1 for lane in town.lanes], dtype=int)


def plan_signals(town: Town, cfg: TrafficConfig) -> SignalPlan:
    """The town's :class:`SignalPlan`: crossings of at least ``cfg.signal_min_lanes`` arriving
    lanes signalised, offsets for green waves at ``cfg.green_wave_mps`` (all zero when it is 0)."""
    axes = lane_axes(town)
    end_node = np.array([lane.end_node for lane in town.lanes], dtype=int).reshape(-1)
    both = np.zeros((len(town.nodes), 2), dtype=bool)
    both[end_node, axes] = True
    arriving = np.bincount(end_node, minlength=len(both))
    signalised = both.all(axis=1) & (arriving >= cfg.signal_min_lanes)
    phase = np.where(signalised[end_node], axes, -1)
    green = cfg.signal_cycle_s / 2 - cfg.signal_amber_s - cfg.signal_all_red_s
    plan = SignalPlan(
        cfg.signal_cycle_s,
        green,
        cfg.signal_amber_s,
        cfg.signal_all_red_s,
        phase,
        end_node,
        np.zeros(len(town.nodes)),
    )
    if cfg.green_wave_mps > 0:
        links = _links(town, signalised, cfg.green_wave_mps)
        offsets = _tune_offsets(plan, *links, len(town.nodes))
        plan = SignalPlan(
            plan.cycle_s, green, plan.amber_s, plan.all_red_s, phase, end_node, offsets
        )
    for array in (plan.phase, plan.end_node, plan.offset_s):
        array.setflags(write=False)
    return plan


def _links(
    town: Town, signalised: np.ndarray, speed_mps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Road links from each signalised crossing straight on to the next signalised one (past
    give-way crossings): from node, to node <int: K> and the travel time <float: K> along the
    road between their centres at ``speed_mps``."""
    ahead = {
        lane.id: next(
            (n for n in town.successors[lane.id] if town.lanes[n].direction @ lane.direction > 0.5),
            None,
        )
        for lane in town.lanes
    }
    links: dict[tuple[int, int], float] = {}
    for lane in town.lanes:
        if not signalised[lane.start_node]:
            continue
        span, here = 0.0, lane.id
        while here is not None:
            a, b = town.lanes[here].start_node, town.lanes[here].end_node
            span += float(np.linalg.norm(town.nodes[b] - town.nodes[a]))
            if signalised[b]:
                links[(lane.start_node, b)] = span
                break
            here = ahead[here]
    ordered = sorted(links)
    start = np.array([a for a, _ in ordered], dtype=int)
    end = np.array([b for _, b in ordered], dtype=int)
    return start, end, np.array([links[k] for k in ordered]) / speed_mps


def _tune_offsets(
    plan: SignalPlan, start: np.ndarray, end: np.ndarray, tau: np.ndarray, num_nodes: int
) -> np.ndarray:
    """Offsets <float: N> (whole seconds in ``[0, cycle)``) minimising the summed
    :meth:`SignalPlan.red_share` of the links, node by node, :data:`_SWEEPS` times."""
    offsets = np.zeros(num_nodes)
    candidates = np.arange(int(plan.cycle_s), dtype=float)
    for _ in range(_SWEEPS):
        for node in np.unique(np.concatenate([start, end])):
            out, into = start == node, end == node
            cost = plan.red_share(
                candidates[:, None] + tau[out][None] - offsets[end[out]][None]
            ).sum(axis=1)
            cost += plan.red_share(
                offsets[start[into]][None] + tau[into][None] - candidates[:, None]
            ).sum(axis=1)
            offsets[node] = candidates[int(np.argmin(cost))]
    return offsets
