"""Procedural towns: road grid, lanes, ground raster, buildings, trees, props and parking (pure numpy).

A town is an irregular grid of two-way roads running N–S and E–W across the square
``[-extent/2, extent/2]²``. Each road has 1 or 2 lanes per direction (right-hand traffic), an
optional curb-parking strip on both sides and sidewalks; crossings are intersections (nodes) and
every road ends at the town edge in an edge node where vehicles U-turn. The space between the
sidewalks (blocks) is cut into parcels holding buildings, gardens with trees, or parking lots
(:mod:`generator.scene.blocks`); the ground is painted by :mod:`generator.scene.ground`.

Downtown is mostly mid-rise (15-30 m): only the towers (up to 80 m) of a few tower blocks on the
outskirts rise into the flight levels, so a swarm at 40 m with the default 8 m clearance has the
whole middle of the town to itself (see ``Town.max_obstacle_height`` and generator.scene.swarm).
Raster convention: see docs/contracts.md (row 0 = north edge, column 0 = west edge).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from coperception_uavs.core.config import TownConfig
from coperception_uavs.core.geometry import Grid
from generator.scene.blocks import (
    Fill,
    ParkingSpot,
    Solid,
    block_intervals,
    fill_parcel,
    street_side,
    subdivide,
    tower_blocks,
)
from generator.scene.ground import LANE_WIDTH_M, Road, paint_ground, road_point, wear_roads
from generator.scene.styles import TOWN_STYLES, TownStyle

__all__ = ["Lane", "ParkingSpot", "Solid", "Town", "build_town"]

#: Lanes that end at the town edge stop this far from it, leaving room to U-turn.
EDGE_TURN_M = 15.0
_MIN_EDGE_STUB_M = 45.0  # road centre to town edge


# --------------------------------------------------------------------------- data
@dataclass(frozen=True, eq=False)
class Lane:
    """A straight directed lane centre line from ``start`` to ``end`` (<float: 2> each)."""

    id: int
    start: np.ndarray
    end: np.ndarray
    start_node: int
    end_node: int
    width: float

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.end - self.start))

    @property
    def direction(self) -> np.ndarray:
        """Unit vector of travel <float: 2>."""
        return (self.end - self.start) / self.length

    @property
    def heading(self) -> float:
        d = self.end - self.start
        return float(np.arctan2(d[1], d[0]))


@dataclass(frozen=True, eq=False)
class Town:
    """A generated town covering ``[-extent_m/2, extent_m/2]²`` (docs/contracts.md)."""

    style: str
    extent_m: float
    m_per_px: float
    ground_classes: np.ndarray  # <uint8: P, P>
    ground_rgb: np.ndarray  # <uint8: P, P, 3>
    solids: tuple[Solid, ...]
    nodes: np.ndarray  # <float: N, 2> intersection centres and edge nodes
    lanes: tuple[Lane, ...]
    successors: tuple[tuple[int, ...], ...]
    parking: tuple[ParkingSpot, ...]

    @property
    def grid(self) -> Grid:
        """The ``north_up`` grid of ``ground_classes`` and ``ground_rgb``."""
        return Grid(self.extent_m, self.m_per_px, "north_up")

    def ground_class_at(self, xy: np.ndarray) -> np.ndarray:
        """``ground_classes`` <uint8: n> at global points ``xy`` <float: n, 2> (edges clamped),
        computed in the points' own precision (a float32 sweep stays float32)."""
        xy = np.asarray(xy)
        rows, cols = self.grid.cell_of(
            xy, dtype=np.float32 if xy.dtype == np.float32 else np.float64
        )
        classes = self.ground_classes
        last = classes.shape[0] - 1
        np.clip(rows, 0, last, out=rows)
        np.clip(cols, 0, last, out=cols)
        rows *= classes.shape[1]
        rows += cols  # the flat index: one take is twice as fast as indexing by rows and columns
        return np.take(classes.ravel(), rows)

    def semantic_raster(self, m_per_px: float | None = None) -> np.ndarray:
        """Top-down semantic ids <uint8: P, P>: the ground plus solid footprints (highest wins).

        At another resolution the ground is sampled (nearest) at the new pixel centres and the
        solids are rasterised directly at that resolution.
        """
        res = self.m_per_px if m_per_px is None else float(m_per_px)
        if res == self.m_per_px:
            out = self.ground_classes.copy()
        else:
            size = Grid(self.extent_m, res, "north_up").size
            # Pixel centres measured from the north / west edge, not in metres about the centre:
            # they often fall exactly on a ground pixel's border, where only this stays exact.
            centres = (np.arange(size) + 0.5) * res
            idx = np.clip(
                (centres / self.m_per_px).astype(int), 0, self.ground_classes.shape[0] - 1
            )
            out = self.ground_classes[np.ix_(idx, idx)]
        for solid in sorted(self.solids, key=lambda s: s.top):
            _paint_footprint(out, solid, self.extent_m, res)
        return out

    def obstacle_heights(self, m_per_px: float = 2.0) -> np.ndarray:
        """Highest solid top over each cell <float32: P, P> (0 where none; read-only, cached).

        Conservative: a cell holds the top of every solid whose footprint (yawed rectangle for
        boxes, disc of the largest semi-axis otherwise) comes within half a cell diagonal of its
        centre, so every solid touching the cell counts.
        """
        key = ("heights", float(m_per_px))
        if key not in self._obstacle_cache:
            heights = _obstacle_raster(self.solids, self.extent_m, float(m_per_px))
            heights.setflags(write=False)
            self._obstacle_cache[key] = heights
        return self._obstacle_cache[key]

    def max_obstacle_height(
        self, xy: np.ndarray, radius_m: float, m_per_px: float = 2.0
    ) -> np.ndarray:
        """Upper bound <float32: n> of the highest solid top within ``radius_m`` (horizontally) of
        points ``xy`` <float: n, 2>: a disc max-filter of :meth:`obstacle_heights` (cached per
        radius), looked up at the nearest cell. Never below the true value; it may count solids up
        to about 1.5 cell diagonals farther. Points outside the town take the nearest edge cell."""
        res, key = float(m_per_px), ("max", float(m_per_px), float(radius_m))
        if key not in self._obstacle_cache:
            reach = radius_m / res + math.sqrt(2.0)  # in cells, between cell centres
            k = int(reach)
            dy, dx = np.mgrid[-k : k + 1, -k : k + 1]
            disc = np.hypot(dx, dy) <= reach
            filtered = ndimage.maximum_filter(
                self.obstacle_heights(res), footprint=disc, mode="constant", cval=0.0
            )
            filtered.setflags(write=False)
            self._obstacle_cache[key] = filtered
        raster = self._obstacle_cache[key]
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        rows, cols = Grid(self.extent_m, res, "north_up").cell_of(xy)
        last = raster.shape[0] - 1
        return raster[np.clip(rows, 0, last), np.clip(cols, 0, last)]

    @functools.cached_property
    def _obstacle_cache(self) -> dict[tuple[object, ...], np.ndarray]:
        return {}


def _obstacle_raster(solids: tuple[Solid, ...], extent: float, res: float) -> np.ndarray:
    """<float32: P, P> highest top of the solids within half a cell diagonal of each cell centre.

    Vectorised per bucket of solids whose bounding windows have about the same size in cells.
    """
    grid = Grid(extent, res, "north_up")
    size = grid.size
    out = np.zeros((size, size), dtype=np.float32)
    if not solids:
        return out
    centre = np.array([s.center[:2] for s in solids], dtype=float)
    half = np.array([s.half_size[:2] for s in solids], dtype=float)
    yaw = np.array([s.yaw for s in solids], dtype=float)
    top = np.array([s.top for s in solids], dtype=np.float32)
    box = np.array([s.shape == "box" for s in solids])
    half[~box] = half[~box].max(axis=1, keepdims=True)  # discs of the largest semi-axis
    c, s = np.cos(yaw), np.sin(yaw)
    grow = res / math.sqrt(2.0)
    ext = (
        np.where(
            box[:, None],
            np.stack(
                [
                    np.abs(half[:, 0] * c) + np.abs(half[:, 1] * s),
                    np.abs(half[:, 0] * s) + np.abs(half[:, 1] * c),
                ],
                axis=1,
            ),
            half,
        )
        + grow
    )
    # Windows from the north-west corners of the grown bounding boxes (span: one cell to spare).
    r0, c0 = grid.cell_of(np.stack([centre[:, 0] - ext[:, 0], centre[:, 1] + ext[:, 1]], axis=1))
    span = np.ceil(2 * ext / res).astype(int).max(axis=1) + 1
    bucket = np.ceil(np.log2(span)).astype(int)
    for b in np.unique(bucket):
        i = np.flatnonzero(bucket == b)
        k = np.arange(2**b)
        cols, rows = c0[i, None] + k, r0[i, None] + k  # [S, W]
        x, y = _centres(grid, rows, cols)
        dx = (x - centre[i, :1])[:, None, :]  # [S, 1, W]
        dy = (y - centre[i, 1:])[:, :, None]  # [S, W, 1]
        ci, si = c[i, None, None], s[i, None, None]
        lx = np.abs(ci * dx + si * dy) - half[i, 0, None, None]
        ly = np.abs(-si * dx + ci * dy) - half[i, 1, None, None]
        rect = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
        disc = np.hypot(dx, dy) - half[i, 0, None, None]
        near = np.where(box[i, None, None], rect, disc) <= grow
        near &= ((rows >= 0) & (rows < size))[:, :, None] & ((cols >= 0) & (cols < size))[:, None]
        n, rr, cc = np.nonzero(near)
        np.maximum.at(out, (rows[n, rr], cols[n, cc]), top[i[n]])
    return out


def _centres(grid: Grid, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x of the centres of columns ``cols`` and y of those of rows ``rows`` (any shapes)."""
    x = grid.to_xy(np.stack([np.zeros(cols.size), cols.ravel() + 0.5], axis=1))[:, 0]
    y = grid.to_xy(np.stack([rows.ravel() + 0.5, np.zeros(rows.size)], axis=1))[:, 1]
    return x.reshape(cols.shape), y.reshape(rows.shape)


def _paint_footprint(out: np.ndarray, solid: Solid, extent: float, res: float) -> None:
    """Writes ``solid.semantic`` into ``out`` <uint8: P, P> where its footprint covers pixel centres."""
    cx, cy = solid.center[:2]
    hx, hy = solid.half_size[:2]
    c, s = np.cos(solid.yaw), np.sin(solid.yaw)
    if solid.shape == "box":
        rx, ry = abs(hx * c) + abs(hy * s), abs(hx * s) + abs(hy * c)
    else:
        rx = ry = max(hx, hy)
    grid = Grid(extent, res, "north_up")
    size = out.shape[0]
    (r0, r1), (c0, c1) = grid.cell_of(np.array([[cx - rx, cy + ry], [cx + rx, cy - ry]]))
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1 + 1, size), min(r1 + 1, size)
    if c0 >= c1 or r0 >= r1:
        return
    x, y = _centres(grid, np.arange(r0, r1), np.arange(c0, c1))
    dx = (x - cx)[None, :]
    dy = (y - cy)[:, None]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    if solid.shape == "box":
        mask = (np.abs(lx) <= hx) & (np.abs(ly) <= hy)
    else:
        mask = (lx / hx) ** 2 + (ly / hy) ** 2 <= 1.0
    out[r0:r1, c0:c1][mask] = solid.semantic


def _sample_roads(style: TownStyle, extent: float, rng: np.random.Generator) -> list[Road]:
    """Parallel roads at random spacing, at least ``_MIN_EDGE_STUB_M`` from both edges."""
    lo, hi = -extent / 2 + _MIN_EDGE_STUB_M, extent / 2 - _MIN_EDGE_STUB_M
    pos = [rng.uniform(lo, min(hi, lo + 0.5 * style.block_m[1]))]
    while (nxt := pos[-1] + rng.uniform(*style.block_m)) <= hi:
        pos.append(nxt)
    return [
        Road(
            float(p),
            int(rng.choice(style.lanes_per_dir)),
            bool(rng.random() < style.curb_parking_prob),
            style.sidewalk_m,
        )
        for p in pos
    ]


def _build_lanes(
    roads: tuple[list[Road], list[Road]], extent: float
) -> tuple[np.ndarray, list[Lane]]:
    """Nodes <float: N, 2> (crossings first, then edge nodes) and all lanes of both road sets."""
    ns, ew = roads
    nodes = [(r.pos, c.pos) for r in ns for c in ew]
    lanes: list[Lane] = []
    for axis in (0, 1):
        for k, road in enumerate(roads[axis]):
            cross = roads[1 - axis]
            crossing_ids = [
                k * len(ew) + j if axis == 0 else j * len(ew) + k for j in range(len(cross))
            ]
            edge_ids = [len(nodes), len(nodes) + 1]
            nodes += [tuple(road_point(axis, s * extent / 2, road.pos)) for s in (-1, 1)]
            stations = [(edge_ids[0], -extent / 2, -extent / 2 + EDGE_TURN_M)]
            stations += [
                (n, c.pos - c.square_hw, c.pos + c.square_hw)
                for n, c in zip(crossing_ids, cross, strict=True)
            ]
            stations.append((edge_ids[1], extent / 2 - EDGE_TURN_M, extent / 2))
            for (na, _, a_hi), (nb, b_lo, _) in zip(stations[:-1], stations[1:], strict=False):
                for i in range(road.lanes):
                    off = (i + 0.5) * LANE_WIDTH_M
                    # Right-hand traffic: heading +along drives on the right of the centre line.
                    fwd = -off if axis == 1 else off
                    for start, end, n0, n1, o in (
                        (a_hi, b_lo, na, nb, fwd),
                        (b_lo, a_hi, nb, na, -fwd),
                    ):
                        p0, p1 = (
                            road_point(axis, start, road.pos + o),
                            road_point(axis, end, road.pos + o),
                        )
                        lanes.append(Lane(len(lanes), p0, p1, n0, n1, LANE_WIDTH_M))
    return np.array(nodes, dtype=float), lanes


def _lane_index(lane: Lane, roads: tuple[list[Road], list[Road]]) -> tuple[int, int]:
    """(index from the centre line, lanes per direction) of a lane."""
    axis = 0 if abs(lane.direction[1]) > 0.5 else 1
    across = lane.start[axis]
    road = min(roads[axis], key=lambda r: abs(r.pos - across))
    return int(abs(across - road.pos) // LANE_WIDTH_M), road.lanes


def _successors(
    lanes: list[Lane], roads: tuple[list[Road], list[Road]], num_crossings: int
) -> tuple[tuple[int, ...], ...]:
    """Lanes one may enter at each lane's end: straight keeps the lane index, left turns go
    inner→inner, right turns outer→outer; at edge nodes only the U-turn onto the same road."""
    leaving: dict[int, list[Lane]] = {}
    for lane in lanes:
        leaving.setdefault(lane.start_node, []).append(lane)
    index = [_lane_index(lane, roads) for lane in lanes]
    out = []
    for lane in lanes:
        k, n = index[lane.id]
        nxt = []
        for cand in leaving[lane.end_node]:
            dot = float(lane.direction @ cand.direction)
            cross = float(np.cross(lane.direction, cand.direction))
            k2, n2 = index[cand.id]
            if lane.end_node >= num_crossings:
                ok = dot < -0.5
            elif dot > 0.5:
                ok = k2 == k
            elif cross > 0.5:
                ok = k == 0 and k2 == 0
            elif cross < -0.5:
                ok = k == n - 1 and k2 == n2 - 1
            else:
                ok = False
            if ok:
                nxt.append(cand.id)
        out.append(tuple(nxt))
    return tuple(out)


# --------------------------------------------------------------------------- entry point
def build_town(
    style: str, cfg: TownConfig, rng: np.random.Generator, road_wear: float = 0.0
) -> Town:
    """Generates a town of the registered ``style`` covering ``[-cfg.extent_m/2, cfg.extent_m/2]²``.

    ``road_wear`` (appearance.road_wear) paints asphalt patches and worn markings into the ground
    texture, from a child of ``rng`` that leaves every other draw, and the classes, as they are.
    """
    if style not in TOWN_STYLES:
        raise ValueError(f"unknown town style {style!r}; registered: {', '.join(TOWN_STYLES)}")
    st, extent = TOWN_STYLES[style], float(cfg.extent_m)
    size = round(extent / cfg.texture_m_per_px)
    (wear_rng,) = rng.spawn(1)  # spawning draws nothing from rng
    roads = (_sample_roads(st, extent, rng), _sample_roads(st, extent, rng))
    nodes, lanes = _build_lanes(roads, extent)
    successors = _successors(lanes, roads, len(roads[0]) * len(roads[1]))
    fill = Fill([], [], [])
    for axis in (0, 1):
        for road in roads[axis]:
            for side in (-1, 1):
                street_side(axis, road, side, roads[1 - axis], extent, st, rng, fill)
    blocks = [
        (x0, x1, y0, y1)
        for x0, x1 in block_intervals(roads[0], extent)
        for y0, y1 in block_intervals(roads[1], extent)
    ]
    towers = tower_blocks(blocks, st, extent, rng)
    for k, block in enumerate(blocks):
        for parcel in subdivide(block, *st.parcel_m, rng):
            fill_parcel(parcel, st, extent, k in towers, rng, fill)
    classes, rgb = paint_ground(
        roads, extent, size, st.paved_blocks, st.terrain_rgb, fill.ground, rng
    )
    wear_roads(classes, rgb, extent / size, road_wear, wear_rng)
    return Town(
        style,
        extent,
        extent / size,
        classes,
        rgb,
        tuple(fill.solids),
        nodes,
        tuple(lanes),
        successors,
        tuple(fill.spots),
    )
