"""Movement paths of a town and what governs its intersections (pure numpy).

Paths are the lanes (ids ``0..num_lanes-1``) and the intersection connectors (cubic Bézier curves
from a lane's end to each successor's start), resampled uniformly by arc length. The conflict
tables say, by vehicle size class, when a vehicle on one movement of a node is out of the way of
another (:class:`Conflicts`), and how far before a lane's end its waiting vehicles stop so that
crossing vehicles do not sweep them; :func:`swept_spots` finds the parking spots turning vehicles
would touch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from coperception_uavs.core import geometry
from generator.scene.town import Town

PATH_SAMPLES = 48
_UTURN_REACH_M = 8.0


@dataclass(frozen=True, eq=False)
class Paths:
    """Lanes (ids ``0..num_lanes-1``) and intersection connectors, resampled uniformly by arc length."""

    points: np.ndarray  # <float: P, K, 2>
    yaw: np.ndarray  # <float: P, K>
    length: np.ndarray  # <float: P>
    num_lanes: int
    from_lane: np.ndarray  # <int: P> connector's incoming lane (the lane itself for lanes)
    to_lane: np.ndarray  # <int: P> connector's outgoing lane (-1 for lanes)
    end_node: np.ndarray  # <int: P> node a lane ends at / a connector crosses
    connector: dict[tuple[int, int], int]


def _bezier(
    p0: np.ndarray, d0: np.ndarray, p3: np.ndarray, d1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Bézier from ``p0`` heading ``d0`` to ``p3`` heading ``d1``, resampled uniformly by arc
    length: points <float: K, 2> and headings <float: K>."""
    chord = p3 - p0
    if d0 @ d1 > 0.5:
        reach = np.linalg.norm(chord) / 3  # straight through: a straight line
    elif d0 @ d1 < -0.5:
        reach = _UTURN_REACH_M
    else:
        reach = 0.55 * (abs(chord @ d0) + abs(chord @ d1)) / 2  # about a circular arc
    ctrl = np.stack([p0, p0 + reach * d0, p3 - reach * d1, p3])
    t = np.linspace(0.0, 1.0, 257)[:, None]
    basis = np.hstack([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t**2 * (1 - t), t**3])
    dbasis = np.hstack(
        [
            -3 * (1 - t) ** 2,
            3 * (1 - t) ** 2 - 6 * t * (1 - t),
            6 * t * (1 - t) - 3 * t**2,
            3 * t**2,
        ]
    )
    pts, tangent = basis @ ctrl, dbasis @ ctrl
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    u = np.linspace(0.0, arc[-1], PATH_SAMPLES)
    resampled = np.column_stack([np.interp(u, arc, pts[:, 0]), np.interp(u, arc, pts[:, 1])])
    tu = np.interp(u, arc, t[:, 0])
    tan = np.column_stack(
        [np.interp(tu, t[:, 0], tangent[:, 0]), np.interp(tu, t[:, 0], tangent[:, 1])]
    )
    return resampled, np.arctan2(tan[:, 1], tan[:, 0])


def build_paths(town: Town) -> Paths:
    lanes = town.lanes
    pts, yaws, lengths, src, dst, node = [], [], [], [], [], []
    w = np.linspace(0.0, 1.0, PATH_SAMPLES)[:, None]
    for lane in lanes:
        pts.append(lane.start * (1 - w) + lane.end * w)
        yaws.append(np.full(PATH_SAMPLES, lane.heading))
        lengths.append(lane.length)
        src.append(lane.id), dst.append(-1), node.append(lane.end_node)
    connector = {}
    for lane in lanes:
        for nxt in town.successors[lane.id]:
            p, y = _bezier(lane.end, lane.direction, lanes[nxt].start, lanes[nxt].direction)
            connector[(lane.id, nxt)] = len(pts)
            pts.append(p), yaws.append(y)
            lengths.append(float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))))
            src.append(lane.id), dst.append(nxt), node.append(lane.end_node)
    return Paths(
        np.array(pts),
        np.array(yaws),
        np.array(lengths),
        len(lanes),
        np.array(src),
        np.array(dst),
        np.array(node),
        connector,
    )


#: Size classes of the intersection conflict tables: (length, width) bounds.
SIZE_CLASSES = ((5.6, 2.2), (12.5, 2.6))


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances <..., M, S> from points ``q`` <..., M, 2> to segments ``a``-``b`` <..., S, 2>."""
    ax, ay = a[..., None, :, 0], a[..., None, :, 1]
    abx, aby = b[..., None, :, 0] - ax, b[..., None, :, 1] - ay
    qx, qy = q[..., :, None, 0] - ax, q[..., :, None, 1] - ay
    t = np.clip((qx * abx + qy * aby) / np.maximum(abx * abx + aby * aby, 1e-12), 0.0, 1.0)
    dx, dy = qx - t * abx, qy - t * aby
    return np.sqrt(dx * dx + dy * dy)


def _swept_centreline(paths: Paths, c: int, length: float, back: float = 0.0) -> np.ndarray:
    """Centre line <float: M, 2> a vehicle of ``length`` sweeps on connector ``c``, with the
    stubs still on the incoming (half-length + ``back``) and already on the outgoing lane."""
    pts = paths.points[c]
    d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
    d0, d1 = d0 / np.linalg.norm(d0), d1 / np.linalg.norm(d1)
    k = np.linspace(0.0, 1.0, 5)[1:, None]
    return np.concatenate(
        [
            pts[0] - k[::-1] * (length / 2 + back) * d0,
            pts[::3],
            pts[-1:],
            pts[-1] + k * length / 2 * d1,
        ]
    )


def _offtracking(paths: Paths, c: int, length: float, width: float, line: np.ndarray) -> float:
    """How far the footprint of a vehicle on connector ``c`` reaches beyond ``width / 2`` from ``line``."""
    local = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * np.array([length / 2, width / 2])
    yaw = paths.yaw[c][::2, None]
    corners = paths.points[c][::2, None] + np.stack(
        [
            local[:, 0] * np.cos(yaw) - local[:, 1] * np.sin(yaw),
            local[:, 0] * np.sin(yaw) + local[:, 1] * np.cos(yaw),
        ],
        axis=-1,
    )
    dist = _segment_distance(corners.reshape(-1, 2), line[:-1], line[1:]).min(axis=1)
    return float(max(0.0, dist.max() - width / 2))


def _footprint_edges(paths: Paths, c: int, length: float, width: float) -> np.ndarray:
    """Points <float: n, 2> every ~0.25 m along the outline of a vehicle's footprint on
    connector ``c``, its centre every :data:`_STEP_M` from half its length before the connector
    to its release, half a length and 0.5 m beyond."""
    u = np.arange(-length / 2, paths.length[c] + length / 2 + 0.5 + 1e-9, _STEP_M)
    _, d0, _, d1 = _ends(paths, c)
    on = np.clip(u, 0.0, paths.length[c])
    xy, yaw = pose_on(paths, np.full(len(u), c), on)
    xy = xy + np.minimum(u, 0.0)[:, None] * d0 + np.maximum(u - paths.length[c], 0.0)[:, None] * d1
    along = np.linspace(-length / 2, length / 2, round(length / 0.25) + 1)
    across = np.linspace(-width / 2, width / 2, round(width / 0.25) + 1)
    outline = np.concatenate(
        [np.column_stack([along, np.full_like(along, s * width / 2)]) for s in (-1, 1)]
        + [np.column_stack([np.full_like(across, s * length / 2), across]) for s in (-1, 1)]
    )  # [E, 2] in the vehicle's frame
    cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = xy[:, :1] + cos * outline[:, 0] - sin * outline[:, 1]
    y = xy[:, 1:] + sin * outline[:, 0] + cos * outline[:, 1]
    return np.stack([x.ravel(), y.ravel()], axis=1)


def _setbacks(paths: Paths) -> np.ndarray:
    """<float: L> how far before its end a lane's waiting vehicles stop (their front), so that
    no vehicle of the large class crossing the intersection from another lane comes within
    0.6 m of a large one waiting there or anywhere behind it (rear swing included)."""
    ids = np.arange(paths.num_lanes, len(paths.length))
    length, width = SIZE_CLASSES[1]
    margin = 0.6
    edges = {int(c): _footprint_edges(paths, c, length, width) for c in ids}
    out = np.zeros(paths.num_lanes)
    for lane in range(paths.num_lanes):
        others = ids[(paths.end_node[ids] == paths.end_node[lane]) & (paths.from_lane[ids] != lane)]
        if len(others) == 0:
            continue
        end, before = paths.points[lane, -1], paths.points[lane, -2]
        d = (end - before) / np.linalg.norm(end - before)
        rel = np.concatenate([edges[int(c)] for c in others]) - end
        ahead, side = rel @ d, rel @ np.array([-d[1], d[0]])  # lane frame, 0 at the lane's end
        beside = np.abs(side) < width / 2 + margin
        out[lane] = max(0.0, float(np.max(margin - ahead[beside], initial=0.0)))
    return np.minimum(np.ceil(out / 0.5) * 0.5, 15.0)


#: Clearance (m) between the footprints of movements granted together: the collision guard's
#: padding of both (2 x 0.2), the error of sampling the holder's centre line every
#: :data:`_STEP_M` (0.25) and a margin.
_CLEARANCE_M = 0.8
_STEP_M = 0.5
_CONNECTOR_SEGMENTS = 16


@dataclass(frozen=True, eq=False)
class Conflicts:
    """Which movements of a node may share it, and when.

    For a vehicle of size class ``a`` about to take connector ``k`` of node ``n`` and one of
    class ``b`` on (or heading for) the node's connector ``m``, with positions measured as the
    centre's arc length from the start of its connector (negative before it):

    - ``clear[n, a, b, k, m]``: once the second is this far, no footprint it has from there on
      comes within :data:`_CLEARANCE_M` of any the first has on its way from its lane's waiting
      point to its next lane;
    - ``enter[n, a, b, k, m]``: until the second is this far, its footprint stays that far away;
      ``enter_on`` the same once the first is on its connector (its footprints from then on
      start half its length before the connector's start).

    ``clear`` is ``-inf`` and ``enter`` ``inf`` where the two never come that close, and for
    ``k == m`` (on one connector car following keeps vehicles apart). Connectors are numbered
    per node by ``local``.
    """

    local: np.ndarray  # <int: P> index of a connector among its node's (-1 for lanes)
    clear: np.ndarray  # <float32: N, 2, 2, K, K>
    enter: np.ndarray  # <float32: N, 2, 2, K, K>
    enter_on: np.ndarray  # <float32: N, 2, 2, K, K>
    setback: np.ndarray  # <float: L> how far before its end a lane's waiting vehicles stop


def _ends(paths: Paths, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Start, unit start heading, end and unit end heading <float: 2> of connector ``c``."""
    pts = paths.points[c]
    d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
    return pts[0], d0 / np.linalg.norm(d0), pts[-1], d1 / np.linalg.norm(d1)


def _centre_samples(paths: Paths, c: int, back: float, ahead: float) -> tuple[np.ndarray, ...]:
    """Points <float: M, 2> every :data:`_STEP_M` along connector ``c`` extended ``back`` metres
    onto its incoming and ``ahead`` onto its outgoing lane, and their arc lengths <float: M>
    (0 at the connector's start)."""
    length = paths.length[c]
    u = np.arange(-back, length + ahead + _STEP_M / 2, _STEP_M)
    p0, d0, p1, d1 = _ends(paths, c)
    along = np.clip(u, 0.0, length) / length * (PATH_SAMPLES - 1)
    i = np.minimum(along.astype(int), PATH_SAMPLES - 2)
    w = (along - i)[:, None]
    on = paths.points[c, i] * (1 - w) + paths.points[c, i + 1] * w
    pts = np.where(
        (u < 0)[:, None],
        p0 + u[:, None] * d0,
        np.where((u > length)[:, None], p1 + (u - length)[:, None] * d1, on),
    )
    return pts, u


def _stub_distance(q: np.ndarray, start: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Distances <K, K, M> from points ``q`` <K, M, 2> to the straight stubs from ``start`` to
    ``start + step`` <K, 2> (first axis: the stub's connector)."""
    return _segment_distance(q[None], start[:, None, None], (start + step)[:, None, None])[..., 0]


def _node_tables(
    paths: Paths, conns: np.ndarray, setback: np.ndarray, reach: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:attr:`Conflicts.clear`, ``enter`` and ``enter_on`` <float32: 2, 2, K, K> of one node's
    connectors ``conns`` <K> (``reach`` <2, K>: half-width plus off-tracking of each class on
    each connector). Each connector's sweep is its centre line with stubs back onto its lane and
    ahead onto the next, widened by ``reach``; the other's centre is sampled every ``_STEP_M``."""
    lengths = np.array([cl[0] for cl in SIZE_CLASSES])
    k = len(conns)
    back = setback[paths.from_lane[conns]]
    samples = [
        _centre_samples(paths, c, b + lengths[1], lengths[1] + 0.5)
        for c, b in zip(conns, back, strict=True)
    ]
    m = max(len(u) for _, u in samples)
    q = np.full((k, m, 2), 1e6)
    u = np.full((k, m), np.nan)
    for j, (pts, uj) in enumerate(samples):
        q[j, : len(uj)], u[j, : len(uj)] = pts, uj
    idx = np.linspace(0, PATH_SAMPLES - 1, _CONNECTOR_SEGMENTS + 1).round().astype(int)
    line = paths.points[conns][:, idx]  # [K, S + 1, 2]
    dist = np.min(
        _segment_distance(q[None], line[:, None, :-1], line[:, None, 1:]), -1
    )  # [K, K, M]
    ends = [_ends(paths, c) for c in conns]
    p0, d0, p1, d1 = (np.array([e[n] for e in ends]) for n in range(4))
    clear = np.full((2, 2, k, k), -np.inf, dtype=np.float32)
    enter = np.full((2, 2, 2, k, k), np.inf, dtype=np.float32)  # [waiting / on connector, ...]
    length = paths.length[conns][:, None]
    for a, length_a in enumerate(lengths):
        ahead = _stub_distance(q, p1, (length_a + 0.5) * d1)
        for on, stub in enumerate((back + length_a, np.full(k, length_a / 2))):
            near = np.minimum(dist, np.minimum(_stub_distance(q, p0, -stub[:, None] * d0), ahead))
            for b, length_b in enumerate(lengths):
                span = (u >= -(back[:, None] + length_b)) & (u <= length + length_b + 0.5)
                limit = reach[a][:, None] + reach[b][None] + _CLEARANCE_M  # [K (sweeper), K]
                close = (near < limit[..., None]) & span[None]  # [K (sweeper), K, M]
                first = np.min(np.where(close, u[None], np.inf), axis=-1)
                enter[on, a, b] = first - length_b / 2 - _STEP_M
                if not on:
                    last = np.max(np.where(close, u[None], -np.inf), axis=-1)
                    clear[a, b] = last + length_b / 2 + _STEP_M
    clear[:, :, np.arange(k), np.arange(k)] = -np.inf
    enter[:, :, :, np.arange(k), np.arange(k)] = np.inf
    return clear, enter[0], enter[1]


def intersection_tables(paths: Paths) -> Conflicts:
    """The :class:`Conflicts` of a town's paths, and the lanes' waiting setbacks (see
    :func:`_setbacks`)."""
    ids = np.arange(paths.num_lanes, len(paths.length))
    setback = _setbacks(paths)
    back = setback[paths.from_lane[ids]]
    reach = np.array(
        [
            [
                cl[1] / 2 + _offtracking(paths, c, *cl, _swept_centreline(paths, c, cl[0], b))
                for c, b in zip(ids, back, strict=True)
            ]
            for cl in SIZE_CLASSES
        ]
    )
    local = np.full(len(paths.length), -1)
    nodes = paths.end_node[ids]
    by_node = [np.flatnonzero(nodes == n) for n in range(int(paths.end_node.max()) + 1)]
    width = max(len(g) for g in by_node)
    clear = np.full((len(by_node), 2, 2, width, width), -np.inf, dtype=np.float32)
    enter = np.full((2, len(by_node), 2, 2, width, width), np.inf, dtype=np.float32)
    for n, group in enumerate(by_node):
        if len(group) == 0:
            continue
        local[ids[group]] = np.arange(len(group))
        size = slice(0, len(group))
        clear[n, :, :, size, size], enter[0, n, :, :, size, size], enter[1, n, :, :, size, size] = (
            _node_tables(paths, ids[group], setback, reach[:, group])
        )
    return Conflicts(local, clear, enter[0], enter[1], setback)


def swept_spots(paths: Paths, xy: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> np.ndarray:
    """<bool: n> parking spots (centres ``xy`` <n, 2>, headings ``yaw`` <n>, half sizes (along,
    across) ``half`` <n, 2>) that a vehicle of the large size class would touch (both footprints
    padded as the collision guard pads them) on its way through an intersection, onto its next
    lane: no parking there, as at a real corner."""
    out = np.zeros(len(xy), dtype=bool)
    if len(xy) == 0:
        return out
    length, width = SIZE_CLASSES[1]
    pad = 0.2
    big = np.array([length / 2 + pad, width / 2 + pad])
    centres, headings = [], []
    for c in range(paths.num_lanes, len(paths.length)):
        pts, u = _centre_samples(paths, c, 0.0, length / 2 + 0.5)
        along = np.linspace(0.0, paths.length[c], PATH_SAMPLES)
        centres.append(pts)
        headings.append(np.interp(np.minimum(u, paths.length[c]), along, np.unwrap(paths.yaw[c])))
    centres, headings = np.concatenate(centres), np.concatenate(headings)
    reach = np.hypot(*big) + np.hypot(half[:, 0], half[:, 1]).max() + pad
    pairs = cKDTree(xy).query_ball_point(centres, reach)
    pose = np.repeat(np.arange(len(centres)), [len(p) for p in pairs])
    spot = np.fromiter((j for p in pairs for j in p), dtype=int, count=len(pose))
    hit = overlapping(
        centres[pose],
        headings[pose],
        np.broadcast_to(big, (len(pose), 2)),
        xy[spot],
        yaw[spot],
        half[spot] + pad,
    )
    out[spot[hit]] = True
    return out


def pose_on(paths: Paths, path: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre <float: n, 2> and heading <float: n> at arc length ``s`` along ``path``."""
    f = np.clip(s / paths.length[path], 0.0, 1.0) * (PATH_SAMPLES - 1)
    i = np.minimum(f.astype(int), PATH_SAMPLES - 2)
    w = f - i
    xy = paths.points[path, i] * (1 - w)[:, None] + paths.points[path, i + 1] * w[:, None]
    y0 = paths.yaw[path, i]
    return xy, y0 + geometry.wrap_angle(paths.yaw[path, i + 1] - y0) * w


def overlapping(
    c1: np.ndarray,
    yaw1: np.ndarray,
    half1: np.ndarray,
    c2: np.ndarray,
    yaw2: np.ndarray,
    half2: np.ndarray,
) -> np.ndarray:
    """Separating-axis test of rectangle pairs: centres <n, 2>, yaws <n>, half (l, w) <n, 2>."""
    d = c2 - c1
    hit = np.ones(len(d), dtype=bool)
    for axis_yaw in (yaw1, yaw1 + np.pi / 2, yaw2, yaw2 + np.pi / 2):
        a = np.column_stack([np.cos(axis_yaw), np.sin(axis_yaw)])
        r1 = half1[:, 0] * np.abs(np.cos(yaw1 - axis_yaw)) + half1[:, 1] * np.abs(
            np.sin(yaw1 - axis_yaw)
        )
        r2 = half2[:, 0] * np.abs(np.cos(yaw2 - axis_yaw)) + half2[:, 1] * np.abs(
            np.sin(yaw2 - axis_yaw)
        )
        hit &= np.abs(np.sum(d * a, axis=1)) <= r1 + r2
    return hit
