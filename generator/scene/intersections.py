"""Movement paths of a town and what governs its intersections (pure numpy).

Paths are the lanes (ids ``0..num_lanes-1``) and the intersection connectors (cubic Bézier curves
from a lane's end to each successor's start), resampled uniformly by arc length. Conflict tables say
which movements of a node may share it at once, by vehicle size class, and how far before a lane's
end its waiting vehicles stop so that crossing vehicles do not sweep them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs import geometry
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
    dist = np.min(np.linalg.norm(corners.reshape(-1, 1, 2) - line[None], axis=-1), axis=1)
    return float(max(0.0, dist.max() - width / 2))


def _setbacks(paths: Paths, lines: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """<float: L> how far before its end a lane's waiting vehicles stop, so that no vehicle of the
    large class crossing the intersection (centre ``lines`` <C, M, 2>, ``reach`` <C>) sweeps them."""
    ids = np.arange(paths.num_lanes, len(paths.length))
    back = np.arange(0.0, 30.0, 0.5)
    out = np.zeros(paths.num_lanes)
    for lane in range(paths.num_lanes):
        others = np.flatnonzero(
            (paths.end_node[ids] == paths.end_node[lane]) & (paths.from_lane[ids] != lane)
        )
        if len(others) == 0:
            continue
        end, before = paths.points[lane, -1], paths.points[lane, -2]
        d = (end - before) / np.linalg.norm(end - before)
        pts = end - back[:, None] * d
        dist = np.min(
            np.linalg.norm(pts[:, None, None] - lines[others][None], axis=-1), axis=2
        )  # <B, O>
        blocked = np.any(dist < reach[others][None] + SIZE_CLASSES[1][1] / 2 + 0.6, axis=1)
        out[lane] = back[blocked].max() + 0.5 if blocked.any() else 0.0
    return np.minimum(out, 15.0)


def intersection_tables(paths: Paths) -> tuple[np.ndarray, np.ndarray]:
    """Conflicts <bool: 2, 2, C, C> — may a vehicle of size class a on connector i share its
    intersection with one of class b on connector j? Not when they share a lane or their swept
    areas come close — and the lanes' waiting setbacks <float: L> (see :func:`_setbacks`)."""
    n_conn = len(paths.length) - paths.num_lanes
    ids = np.arange(paths.num_lanes, len(paths.length))
    big_length, big_width = SIZE_CLASSES[1]
    big = np.array([_swept_centreline(paths, c, big_length) for c in ids])
    big_reach = np.array(
        [
            big_width / 2 + _offtracking(paths, c, big_length, big_width, big[k])
            for k, c in enumerate(ids)
        ]
    )
    setback = _setbacks(paths, big, big_reach)
    back = setback[paths.from_lane[ids]]
    lines = np.array(
        [
            [_swept_centreline(paths, c, cl[0], b) for c, b in zip(ids, back, strict=True)]
            for cl in SIZE_CLASSES
        ]
    )
    reach = np.array([[cl[1] / 2 + _offtracking(paths, c, *cl, lines[k, j]) for j, c in enumerate(ids)]
                      for k, cl in enumerate(SIZE_CLASSES)])  # fmt: skip
    out = np.ones((2, 2, n_conn, n_conn), dtype=bool)
    lines = lines.astype(np.float32)
    for node in np.unique(paths.end_node[ids]):
        local = np.flatnonzero(paths.end_node[ids] == node)
        src, dst = paths.from_lane[ids[local]], paths.to_lane[ids[local]]
        shared = (src[:, None] == src[None]) | (dst[:, None] == dst[None])
        for a, b in ((0, 0), (0, 1), (1, 1)):
            diff = lines[a, local][:, None, :, None] - lines[b, local][None, :, None, :]
            d = np.sqrt(np.min(np.sum(diff**2, axis=-1), axis=(2, 3)))
            # 0.5 m clearance plus the error of sampling the lines every ~1.8 m.
            conflict = shared | (d < reach[a, local][:, None] + reach[b, local][None] + 1.4)
            out[a, b, local[:, None], local[None]] = conflict
            out[b, a, local[:, None], local[None]] = conflict.T
    return out, setback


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
