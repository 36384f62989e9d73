"""What every simulation of a town shares: its movement paths, intersection conflict tables,
turn odds and the parking spots kept free at corners, built once per town and process."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from generator.scene.intersections import (
    Conflicts,
    Paths,
    build_paths,
    intersection_tables,
    swept_spots,
)
from generator.scene.town import Town


@dataclass(frozen=True, eq=False)
class RoadNetwork:
    """What a simulation of a town never changes: its lane graph, movement paths and
    intersection :class:`~generator.scene.intersections.Conflicts` (waiting setbacks included)."""

    town: Town
    paths: Paths
    conflicts: Conflicts
    turns: tuple[np.ndarray, ...]  # per lane: cumulative probabilities of its successors
    swept: np.ndarray  # <bool: spots> parking spots a large vehicle turning would touch

    @property
    def setback(self) -> np.ndarray:
        return self.conflicts.setback

    @classmethod
    def of(cls, town: Town) -> RoadNetwork:
        """The town's network, built once per town and process (the last town's is kept: every
        flight over a town shares it, and flights come town by town)."""
        return _network_of(town)

    @staticmethod
    def forget() -> None:
        """Drop the kept network (and with it its town)."""
        _network_of.cache_clear()


@functools.lru_cache(maxsize=1)
def _network_of(town: Town) -> RoadNetwork:
    paths = build_paths(town)
    conflicts = intersection_tables(paths)
    for shared in (
        paths.points,
        paths.yaw,
        paths.length,
        paths.from_lane,
        paths.to_lane,
        paths.end_node,
        conflicts.local,
        conflicts.clear,
        conflicts.enter,
        conflicts.enter_on,
        conflicts.setback,
    ):
        shared.setflags(write=False)  # every simulation of the town reads them
    spots = town.parking
    swept = swept_spots(
        paths,
        np.array([[p.x, p.y] for p in spots], dtype=float).reshape(-1, 2),
        np.array([p.yaw for p in spots], dtype=float),
        np.array([[p.length / 2, p.width / 2] for p in spots], dtype=float).reshape(-1, 2),
    )
    swept.setflags(write=False)
    return RoadNetwork(town, paths, conflicts, _turn_odds(town), swept)


#: Relative odds of the movements at a crossing (most traffic goes straight on).
TURN_ODDS = {"straight": 3.0, "right": 1.0, "left": 1.0}


def _turn_odds(town: Town) -> tuple[np.ndarray, ...]:
    """Per lane: cumulative probabilities <float: S> of its successors by :data:`TURN_ODDS`
    (a U-turn, at the town edge, is the only successor there)."""
    out = []
    for lane in town.lanes:
        odds = []
        for nxt in town.successors[lane.id]:
            d = town.lanes[nxt].direction
            dot, cross = float(lane.direction @ d), float(np.cross(lane.direction, d))
            kind = "straight" if dot > 0.5 else "left" if cross > 0.5 else "right"
            odds.append(TURN_ODDS[kind] if dot > -0.5 else 1.0)
        cum = np.cumsum(odds) / np.sum(odds)
        cum.setflags(write=False)
        out.append(cum)
    return tuple(out)
