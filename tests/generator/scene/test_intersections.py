"""Intersection tables checked against footprints drawn with shapely (an independent oracle):
conflicts, when a vehicle is out of another's way, waiting setbacks and parking kept free."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from coperception_uavs.core import config, schema
from coperception_uavs.core.config import TownConfig
from generator.scene.intersections import SIZE_CLASSES, Paths, pose_on
from generator.scene.network import RoadNetwork
from generator.scene.town import Town, build_town

PADS_M = 0.4  # the collision guard pads both footprints by 0.2 m: granted movements stay that far
STEP_M = 0.25


@pytest.fixture(scope="module")
def networks() -> dict[str, RoadNetwork]:
    """The road networks of a default-size town of every style (coarse ground: same layout)."""
    out = {}
    for style in schema.TOWN_STYLES:
        rng = np.random.default_rng(config.town_seed_sequence(3, style))
        town = build_town(style, TownConfig(texture_m_per_px=0.5), rng)
        out[style] = RoadNetwork.of(town)
    return out


def _pose(paths: Paths, c: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres <n, 2> and headings <n> at arc ``u`` <n> along connector ``c``, extended straight
    back onto its incoming and ahead onto its outgoing lane."""
    pts, length = paths.points[c], paths.length[c]
    d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
    d0, d1 = d0 / np.linalg.norm(d0), d1 / np.linalg.norm(d1)
    xy, yaw = pose_on(paths, np.full(len(u), c), np.clip(u, 0.0, length))
    xy = np.where((u < 0)[:, None], pts[0] + u[:, None] * d0, xy)
    xy = np.where((u > length)[:, None], pts[-1] + (u - length)[:, None] * d1, xy)
    yaw = np.where(u < 0, np.arctan2(d0[1], d0[0]), yaw)
    yaw = np.where(u > length, np.arctan2(d1[1], d1[0]), yaw)
    return xy, yaw


def _boxes(xy: np.ndarray, yaw: np.ndarray, length: float, width: float) -> np.ndarray:
    """Footprint polygons <n> of vehicles ``length`` x ``width`` at ``xy``, ``yaw``."""
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [length / 2, width / 2]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    corners = (
        np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]], -1)
        + xy[:, None]
    )
    return shapely.polygons(corners)


def _span(net: RoadNetwork, c: int, cls: int, start: str) -> np.ndarray:
    """Centre positions along connector ``c`` of a class-``cls`` vehicle: from its lane's waiting
    point (``start="wait"``) or the connector's start (``"on"``) until it releases the node."""
    paths, length = net.paths, SIZE_CLASSES[cls][0]
    lo = -(net.setback[paths.from_lane[c]] + length / 2) if start == "wait" else 0.0
    return np.arange(lo, paths.length[c] + length / 2 + 0.5 + 1e-9, STEP_M)


def _busiest_node(net: RoadNetwork) -> np.ndarray:
    """Connectors <K> of the node with the most of them."""
    ids = np.arange(net.paths.num_lanes, len(net.paths.length))
    nodes, counts = np.unique(net.paths.end_node[ids], return_counts=True)
    return ids[net.paths.end_node[ids] == nodes[np.argmax(counts)]]


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_tables_keep_footprints_apart(networks: dict[str, RoadNetwork], style: str) -> None:
    """Where ``clear`` / ``enter`` say a vehicle is out of another's way, its footprints keep the
    guard's padding from every footprint the other has on its way through the node."""
    net = networks[style]
    paths, tables = net.paths, net.conflicts
    conns = _busiest_node(net)
    node = int(paths.end_node[conns[0]])
    sweeps, seconds = {}, {}
    for c in conns:
        for cls, (length, width) in enumerate(SIZE_CLASSES):
            for start in ("wait", "on"):
                sweeps[c, cls, start] = shapely.union_all(
                    _boxes(*_pose(paths, c, _span(net, c, cls, start)), length, width)
                )
            u = _span(net, c, cls, "wait")
            seconds[c, cls] = (u, _boxes(*_pose(paths, c, u), length, width))
    compatible = crossing = 0
    for k in conns:
        for m in conns:
            if k == m:
                continue
            kk, mm = tables.local[k], tables.local[m]
            for a in (0, 1):
                for b in (0, 1):
                    u, boxes = seconds[m, b]
                    gap = shapely.distance(boxes, sweeps[k, a, "wait"])
                    clear = tables.clear[node, a, b, kk, mm]
                    enter = tables.enter[node, a, b, kk, mm]
                    assert np.all(gap[u >= clear] >= PADS_M)
                    assert np.all(gap[u <= enter] >= PADS_M)
                    gap_on = shapely.distance(boxes, sweeps[k, a, "on"])
                    assert np.all(gap_on[u <= tables.enter_on[node, a, b, kk, mm]] >= PADS_M)
                    compatible += clear == -np.inf
                    crossing += np.isfinite(clear)
    assert compatible > 0 and crossing > 0


def _movement(town: Town, paths: Paths, c: int) -> tuple[tuple[int, int], str]:
    """(approach heading rounded to a unit axis, turn) of connector ``c``."""
    a, b = town.lanes[paths.from_lane[c]].direction, town.lanes[paths.to_lane[c]].direction
    turn = "straight" if a @ b > 0.5 else "left" if np.cross(a, b) > 0.5 else "right"
    return (round(a[0]), round(a[1])), turn


def test_opposite_straights_share_and_crossing_straights_conflict(
    networks: dict[str, RoadNetwork],
) -> None:
    net = networks["suburb"]  # one lane each way
    paths, tables = net.paths, net.conflicts
    conns = _busiest_node(net)
    node = int(paths.end_node[conns[0]])
    moves = {_movement(net.town, paths, c): c for c in conns}
    north, south, east = (moves[(d, "straight")] for d in ((0, 1), (0, -1), (1, 0)))
    loc = tables.local
    for a in (0, 1):
        for b in (0, 1):
            assert tables.clear[node, a, b, loc[north], loc[south]] == -np.inf
            assert np.isfinite(tables.clear[node, a, b, loc[north], loc[east]])
            # The crossing vehicle is in the way from before it reaches the crossing path until
            # its rear has left it behind: beyond the centre of the intersection.
            enter = tables.enter[node, a, b, loc[north], loc[east]]
            assert enter < paths.length[east] / 2 < tables.clear[node, a, b, loc[north], loc[east]]
    assert np.all(tables.clear[node, :, :, loc[north], loc[north]] == -np.inf)  # a platoon


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_waiting_vehicles_are_out_of_every_way(
    networks: dict[str, RoadNetwork], style: str
) -> None:
    """A large vehicle standing anywhere behind its lane's waiting point keeps the guard's padding
    from every large vehicle crossing the intersection."""
    net = networks[style]
    paths = net.paths
    length, width = SIZE_CLASSES[1]
    conns = _busiest_node(net)
    for lane in np.unique(paths.from_lane[conns]):
        ahead = paths.points[lane, -1] - paths.points[lane, -2]
        ahead /= np.linalg.norm(ahead)
        back = net.setback[lane] + 0.5 + length / 2 + np.arange(0.0, 20.0, STEP_M)
        waiting = _boxes(
            paths.points[lane, -1] - back[:, None] * ahead,
            np.full(len(back), np.arctan2(ahead[1], ahead[0])),
            length,
            width,
        )
        for c in conns[paths.from_lane[conns] != lane]:
            assert shapely.distance(waiting, sweeps_of(net, c)).min() >= PADS_M


def sweeps_of(net: RoadNetwork, c: int) -> shapely.Geometry:
    """Footprints of a large vehicle on connector ``c`` from the connector's start until it
    releases the node (what crosses the other lanes' waiting areas)."""
    length, width = SIZE_CLASSES[1]
    return shapely.union_all(_boxes(*_pose(net.paths, c, _span(net, c, 1, "on")), length, width))


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_parking_is_kept_free_where_turning_vehicles_sweep(
    networks: dict[str, RoadNetwork], style: str
) -> None:
    """Spots left open to parking keep the guard's padding from a large vehicle turning through
    the busiest node; only spots near a node are kept free."""
    net = networks[style]
    spots = net.town.parking
    assert len(net.swept) == len(spots)
    sweep = shapely.union_all([sweeps_of(net, c) for c in _busiest_node(net)])
    boxes = np.array(
        [_boxes(np.array([[p.x, p.y]]), np.array([p.yaw]), p.length, p.width)[0] for p in spots]
    )
    assert np.all(shapely.distance(boxes[~net.swept], sweep) >= PADS_M)
    xy = np.array([[p.x, p.y] for p in spots])[net.swept]
    to_node = np.linalg.norm(xy[:, None] - net.town.nodes[None], axis=-1).min(axis=1)
    assert np.all(to_node < 40.0)


def test_network_is_built_once_per_town(networks: dict[str, RoadNetwork]) -> None:
    town = networks["downtown"].town
    net = RoadNetwork.of(town)
    assert RoadNetwork.of(town) is net
    assert not net.conflicts.clear.flags.writeable and not net.paths.points.flags.writeable
