"""Procedural towns: road grid, lanes, ground raster, buildings, trees, props and parking (pure numpy).

A town is an irregular grid of two-way roads running N–S and E–W across the square
``[-extent/2, extent/2]²``. Each road has 1 or 2 lanes per direction (right-hand traffic), an
optional curb-parking strip on both sides and sidewalks; crossings are intersections (nodes) and
every road ends at the town edge in an edge node where vehicles U-turn. The space between the
sidewalks (blocks) is cut into parcels holding buildings, gardens with trees, or parking lots.
Raster convention: see docs/contracts.md (row 0 = north edge, column 0 = west edge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs import schema
from coperception_uavs.config import TownConfig

LANE_WIDTH_M = 3.5
PARKING_STRIP_M = 2.5
#: Between the crossing carriageway and the stop line: zebra crossings live here.
CROSSING_MARGIN_M = 4.0
#: Lanes that end at the town edge stop this far from it, leaving room to U-turn.
EDGE_TURN_M = 15.0
#: No curb parking or street furniture this close to the town edge (U-turn area).
EDGE_CLEAR_M = 25.0
CURB_SPOT_M = 7.0
LOT_STALL_M = (2.8, 6.0)  # (width, length)
LOT_AISLE_M = 6.5
LOT_MARGIN_M = 1.5
_MIN_EDGE_STUB_M = 45.0  # road centre to town edge
_LINE_M = 0.2

Rect = tuple[float, float, float, float]  # (x0, x1, y0, y1)


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class TownStyle:
    """Parameters of one town style (ranges are uniform ``(low, high)``)."""

    block_m: tuple[float, float]  # spacing of road centre lines
    lanes_per_dir: tuple[int, ...]  # drawn uniformly per road
    curb_parking_prob: float  # per road: parking strips on both sides
    sidewalk_m: float
    parcel_m: tuple[float, float]  # parcel side lengths
    setback_m: tuple[float, float]  # building to parcel edge
    height_m: tuple[float, float]  # main building heights
    mid_height_m: tuple[float, float]  # second building kind, drawn with ``mid_prob``
    mid_prob: float
    footprint_fill: tuple[float, float]  # footprint side / available side
    wing_prob: float  # two-box (L-shaped) buildings
    green_prob: float  # parcel kept as a garden / park
    lot_prob: float  # parcel turned into a parking lot
    park_trees_per_100m2: float
    yard_trees_per_100m2: float
    lamp_spacing_m: float
    barrier_prob: float  # per road side and segment: a low concrete wall on the sidewalk
    paved_blocks: bool  # block ground is paving (sidewalk) rather than terrain
    building_rgb: tuple[tuple[float, float, float], ...]
    terrain_rgb: tuple[int, int, int]


TOWN_STYLES: dict[str, TownStyle] = {
    "downtown": TownStyle(
        block_m=(60.0, 95.0), lanes_per_dir=(1, 1, 2), curb_parking_prob=0.7, sidewalk_m=4.0,
        parcel_m=(18.0, 36.0), setback_m=(0.5, 2.0), height_m=(20.0, 80.0),
        mid_height_m=(20.0, 35.0), mid_prob=0.3, footprint_fill=(0.85, 1.0), wing_prob=0.2,
        green_prob=0.06, lot_prob=0.05, park_trees_per_100m2=1.0, yard_trees_per_100m2=0.0,
        lamp_spacing_m=25.0, barrier_prob=0.1, paved_blocks=True,
        building_rgb=((0.45, 0.52, 0.60), (0.62, 0.62, 0.60), (0.55, 0.35, 0.28),
                      (0.75, 0.68, 0.55), (0.30, 0.34, 0.40), (0.82, 0.82, 0.80)),
        terrain_rgb=(92, 128, 64),
    ),
    "suburb": TownStyle(
        block_m=(65.0, 100.0), lanes_per_dir=(1,), curb_parking_prob=0.4, sidewalk_m=3.0,
        parcel_m=(14.0, 22.0), setback_m=(2.5, 5.0), height_m=(4.0, 10.0),
        mid_height_m=(4.0, 7.0), mid_prob=0.5, footprint_fill=(0.55, 0.8), wing_prob=0.4,
        green_prob=0.12, lot_prob=0.03, park_trees_per_100m2=1.2, yard_trees_per_100m2=0.8,
        lamp_spacing_m=35.0, barrier_prob=0.0, paved_blocks=False,
        building_rgb=((0.92, 0.90, 0.84), (0.80, 0.70, 0.55), (0.70, 0.40, 0.32),
                      (0.62, 0.72, 0.78), (0.85, 0.80, 0.62), (0.60, 0.62, 0.55)),
        terrain_rgb=(86, 125, 60),
    ),
    "industrial": TownStyle(
        block_m=(85.0, 140.0), lanes_per_dir=(2,), curb_parking_prob=0.3, sidewalk_m=3.0,
        parcel_m=(30.0, 60.0), setback_m=(2.0, 5.0), height_m=(8.0, 15.0),
        mid_height_m=(15.0, 30.0), mid_prob=0.2, footprint_fill=(0.7, 0.95), wing_prob=0.15,
        green_prob=0.04, lot_prob=0.35, park_trees_per_100m2=0.8, yard_trees_per_100m2=0.05,
        lamp_spacing_m=30.0, barrier_prob=0.4, paved_blocks=False,
        building_rgb=((0.70, 0.72, 0.74), (0.55, 0.58, 0.60), (0.62, 0.55, 0.45),
                      (0.40, 0.48, 0.55), (0.78, 0.76, 0.70), (0.50, 0.30, 0.25)),
        terrain_rgb=(140, 138, 96),
    ),
}  # fmt: skip


@dataclass(frozen=True, eq=False)
class Solid:
    """A static primitive; ``half_size`` = box half extents, (r, r, half_height) or semi-axes."""

    semantic: int
    shape: str  # "box" | "cylinder" | "ellipsoid"
    center: np.ndarray  # <float: 3>
    half_size: np.ndarray  # <float: 3>
    yaw: float
    rgba: tuple[float, float, float, float]

    @property
    def top(self) -> float:
        return float(self.center[2] + self.half_size[2])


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


@dataclass(frozen=True)
class ParkingSpot:
    """A parking space centred at (x, y); ``yaw`` is the parked vehicle's heading."""

    x: float
    y: float
    yaw: float
    kind: str  # "curb" | "lot"
    length: float
    width: float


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

    def semantic_raster(self, m_per_px: float | None = None) -> np.ndarray:
        """Top-down semantic ids <uint8: P, P>: the ground plus solid footprints (highest wins).

        At another resolution the ground is sampled (nearest) at the new pixel centres and the
        solids are rasterised directly at that resolution.
        """
        res = self.m_per_px if m_per_px is None else float(m_per_px)
        if res == self.m_per_px:
            out = self.ground_classes.copy()
        else:
            size = round(self.extent_m / res)
            centres = (np.arange(size) + 0.5) * res  # from the north / west edge
            idx = np.clip(
                (centres / self.m_per_px).astype(int), 0, self.ground_classes.shape[0] - 1
            )
            out = self.ground_classes[np.ix_(idx, idx)]
        for solid in sorted(self.solids, key=lambda s: s.top):
            _paint_footprint(out, solid, self.extent_m, res)
        return out


def _paint_footprint(out: np.ndarray, solid: Solid, extent: float, res: float) -> None:
    """Writes ``solid.semantic`` into ``out`` <uint8: P, P> where its footprint covers pixel centres."""
    cx, cy = solid.center[:2]
    hx, hy = solid.half_size[:2]
    c, s = np.cos(solid.yaw), np.sin(solid.yaw)
    if solid.shape == "box":
        rx, ry = abs(hx * c) + abs(hy * s), abs(hx * s) + abs(hy * c)
    else:
        rx = ry = max(hx, hy)
    size = out.shape[0]
    c0, c1 = (int(np.floor((v + extent / 2) / res)) for v in (cx - rx, cx + rx))
    r0, r1 = (int(np.floor((extent / 2 - v) / res)) for v in (cy + ry, cy - ry))
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1 + 1, size), min(r1 + 1, size)
    if c0 >= c1 or r0 >= r1:
        return
    dx = (-extent / 2 + (np.arange(c0, c1) + 0.5) * res - cx)[None, :]
    dy = (extent / 2 - (np.arange(r0, r1) + 0.5) * res - cy)[:, None]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    if solid.shape == "box":
        mask = (np.abs(lx) <= hx) & (np.abs(ly) <= hy)
    else:
        mask = (lx / hx) ** 2 + (ly / hy) ** 2 <= 1.0
    out[r0:r1, c0:c1][mask] = solid.semantic


# --------------------------------------------------------------------------- roads
@dataclass(frozen=True)
class _Road:
    """One straight road; ``pos`` = x of a N–S road or y of an E–W road."""

    pos: float
    lanes: int
    parking: bool
    sidewalk: float

    @property
    def lanes_hw(self) -> float:
        return self.lanes * LANE_WIDTH_M

    @property
    def carriage_hw(self) -> float:
        return self.lanes_hw + PARKING_STRIP_M * self.parking

    @property
    def outer_hw(self) -> float:
        return self.carriage_hw + self.sidewalk

    @property
    def square_hw(self) -> float:
        """Half-width of the intersection area this road makes on a crossing road (to the stop line)."""
        return self.carriage_hw + CROSSING_MARGIN_M


def _sample_roads(style: TownStyle, extent: float, rng: np.random.Generator) -> list[_Road]:
    """Parallel roads at random spacing, at least ``_MIN_EDGE_STUB_M`` from both edges."""
    lo, hi = -extent / 2 + _MIN_EDGE_STUB_M, extent / 2 - _MIN_EDGE_STUB_M
    pos = [rng.uniform(lo, min(hi, lo + 0.5 * style.block_m[1]))]
    while (nxt := pos[-1] + rng.uniform(*style.block_m)) <= hi:
        pos.append(nxt)
    return [
        _Road(
            float(p),
            int(rng.choice(style.lanes_per_dir)),
            bool(rng.random() < style.curb_parking_prob),
            style.sidewalk_m,
        )
        for p in pos
    ]


def _xy(axis: int, along: float, across: float) -> np.ndarray:
    """Point of a road frame: axis 0 = N–S road (along = y, across = x), 1 = E–W road."""
    return np.array([across, along]) if axis == 0 else np.array([along, across])


def _build_lanes(
    roads: tuple[list[_Road], list[_Road]], extent: float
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
            nodes += [tuple(_xy(axis, s * extent / 2, road.pos)) for s in (-1, 1)]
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
                        p0, p1 = _xy(axis, start, road.pos + o), _xy(axis, end, road.pos + o)
                        lanes.append(Lane(len(lanes), p0, p1, n0, n1, LANE_WIDTH_M))
    return np.array(nodes, dtype=float), lanes


def _lane_index(lane: Lane, roads: tuple[list[_Road], list[_Road]]) -> tuple[int, int]:
    """(index from the centre line, lanes per direction) of a lane."""
    axis = 0 if abs(lane.direction[1]) > 0.5 else 1
    across = lane.start[axis]
    road = min(roads[axis], key=lambda r: abs(r.pos - across))
    return int(abs(across - road.pos) // LANE_WIDTH_M), road.lanes


def _successors(
    lanes: list[Lane], roads: tuple[list[_Road], list[_Road]], num_crossings: int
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


# --------------------------------------------------------------------------- ground raster
@dataclass(frozen=True)
class _Profile:
    """Per raster column (N–S roads) or row (E–W roads): offset from the nearest road and its widths."""

    u: np.ndarray  # signed offset from the road centre line
    lanes_hw: np.ndarray
    carriage_hw: np.ndarray
    outer_hw: np.ndarray
    square_hw: np.ndarray
    parking: np.ndarray  # bool


def _profile(coord: np.ndarray, roads: list[_Road]) -> _Profile:
    pos = np.array([r.pos for r in roads])
    idx = np.argmin(np.abs(coord[:, None] - pos[None, :]), axis=1)

    def per(attr: str) -> np.ndarray:
        return np.array([getattr(r, attr) for r in roads], dtype=float)[idx]

    return _Profile(
        coord - pos[idx],
        per("lanes_hw"),
        per("carriage_hw"),
        per("outer_hw"),
        per("square_hw"),
        per("parking") > 0,
    )


def _road_masks(
    cols: _Profile, rows: _Profile, x: np.ndarray, y: np.ndarray, extent: float
) -> dict[str, np.ndarray]:
    """Boolean <P, P> masks (rows × cols) of sidewalk, roadway, parking strip and markings."""
    outer, land = np.logical_or.outer, np.logical_and.outer
    side = outer(np.abs(rows.u) < rows.outer_hw, np.abs(cols.u) < cols.outer_hw)
    road = outer(np.abs(rows.u) < rows.carriage_hw, np.abs(cols.u) < cols.carriage_hw)
    edge_zone_r, edge_zone_c = (
        np.abs(y) > extent / 2 - EDGE_CLEAR_M,
        np.abs(x) > extent / 2 - EDGE_CLEAR_M,
    )
    strip_c = cols.parking & (np.abs(cols.u) >= cols.lanes_hw) & (np.abs(cols.u) < cols.carriage_hw)
    strip_r = rows.parking & (np.abs(rows.u) >= rows.lanes_hw) & (np.abs(rows.u) < rows.carriage_hw)
    free_r = (np.abs(rows.u) >= rows.square_hw + 1.0) & ~edge_zone_r
    free_c = (np.abs(cols.u) >= cols.square_hw + 1.0) & ~edge_zone_c
    parking = land(free_r, strip_c) | land(strip_r, free_c)
    marks = _markings(cols, rows, y, 1.0) | _markings(rows, cols, x, -1.0).T
    return {"sidewalk": side, "roadway": road, "parking": parking & ~marks, "lane_marking": marks}


def _markings(
    across: _Profile, along: _Profile, along_coord: np.ndarray, right_sign: float
) -> np.ndarray:
    """Markings <bool: len(along), len(across)> of the roads described by ``across``.

    ``across`` is the profile perpendicular to these roads, ``along`` the one of the crossing
    roads (giving the intersections), ``along_coord`` the coordinate along these roads and
    ``right_sign`` the sign of the offset of the lanes heading +along (right-hand traffic).
    """
    land, a, v = np.logical_and.outer, np.abs(across.u), along.u
    half = _LINE_M / 2
    dividers = (a < half) | ((across.lanes_hw > LANE_WIDTH_M) & (np.abs(a - LANE_WIDTH_M) < half))
    edge = np.abs(a - (across.lanes_hw - 0.3)) < half
    open_road = np.abs(v) >= along.square_hw
    dash = (np.mod(along_coord, 8.0) < 3.0) & open_road
    marks = land(dash, dividers) | land(open_road, edge)
    # Stop lines across the incoming lanes; the sign of the offset tells the direction of travel.
    lanes = a < across.lanes_hw
    stop_lo = (v >= -along.square_hw) & (v < -along.square_hw + 0.4)
    stop_hi = (v <= along.square_hw) & (v > along.square_hw - 0.4)
    right_side = across.u * right_sign > 0
    marks |= land(stop_lo, lanes & right_side) | land(stop_hi, lanes & ~right_side)
    zebra_rows = (np.abs(v) > along.carriage_hw + 0.5) & (np.abs(v) < along.square_hw - 0.5)
    zebra_cols = (a < across.carriage_hw) & (np.mod(across.u, 1.0) < 0.5)
    return marks | land(zebra_rows, zebra_cols)


_GROUND_RGB = {
    "roadway": (70, 70, 74),
    "lane_marking": (232, 232, 226),
    "sidewalk": (178, 175, 168),
    "parking": (88, 87, 90),
}


def _rect_index(rect: Rect, extent: float, res: float, size: int) -> tuple[slice, slice]:
    """(row, column) slices of the pixels whose centres lie in an axis-aligned rectangle."""
    x0, x1, y0, y1 = rect
    c0, c1 = (
        int(np.ceil((x0 + extent / 2) / res - 0.5)),
        int(np.floor((x1 + extent / 2) / res - 0.5)) + 1,
    )
    r0, r1 = (
        int(np.ceil((extent / 2 - y1) / res - 0.5)),
        int(np.floor((extent / 2 - y0) / res - 0.5)) + 1,
    )
    return slice(max(r0, 0), min(r1, size)), slice(max(c0, 0), min(c1, size))


def _paint_ground(
    roads: tuple[list[_Road], list[_Road]],
    extent: float,
    size: int,
    style: TownStyle,
    rects: list[tuple[Rect, int]],
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground classes <uint8: P, P> and texture <uint8: P, P, 3> (vectorised over the raster)."""
    res = extent / size
    x = -extent / 2 + (np.arange(size) + 0.5) * res
    y = extent / 2 - (np.arange(size) + 0.5) * res
    masks = _road_masks(_profile(x, roads[0]), _profile(y, roads[1]), x, y, extent)
    base = "sidewalk" if style.paved_blocks else "terrain"
    classes = np.full((size, size), schema.SEM[base], dtype=np.uint8)
    for name in ("sidewalk", "roadway", "parking", "lane_marking"):
        classes[masks[name]] = schema.SEM[name]
    for rect, sem in rects:
        classes[_rect_index(rect, extent, res, size)] = sem
    joints = np.logical_or.outer(np.mod(y, 1.5) < 0.08, np.mod(x, 1.5) < 0.08)
    return classes, _texture(classes, joints, style, rng)


def _smooth_noise(size: int, cell: int, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """Bilinearly upsampled uniform noise <float32: size, size> with features ``cell`` pixels wide."""
    knots = -(-size // cell) + 1
    coarse = rng.uniform(-amplitude, amplitude, size=(knots, knots)).astype(np.float32)
    pos = (np.arange(size) + 0.5) / cell
    i0 = np.minimum(pos.astype(int), knots - 2)
    w = (pos - i0).astype(np.float32)
    interp = np.zeros((size, knots), dtype=np.float32)  # row r blends knots i0[r], i0[r] + 1
    interp[np.arange(size), i0] = 1 - w
    interp[np.arange(size), i0 + 1] = w
    return interp @ coarse @ interp.T


def _texture(
    classes: np.ndarray, joints: np.ndarray, style: TownStyle, rng: np.random.Generator
) -> np.ndarray:
    """Ground texture <uint8: P, P, 3>: per-class colours, coarse and fine noise, paving joints."""
    size = classes.shape[0]
    palette = np.zeros((256, 3), dtype=np.int16)
    palette[schema.SEM["terrain"]] = style.terrain_rgb
    for name, rgb in _GROUND_RGB.items():
        palette[schema.SEM[name]] = rgb
    amplitude = np.ones(256, dtype=np.int16)
    amplitude[schema.SEM["terrain"]] = 2  # grass is patchier than asphalt
    noise = _smooth_noise(size, 24, 9.0, rng).astype(np.int16)
    noise += rng.integers(-5, 6, size=(size, size), dtype=np.int8)
    noise *= np.take(amplitude, classes)
    np.subtract(noise, 16, out=noise, where=joints & (classes == schema.SEM["sidewalk"]))
    out = np.empty((size, size, 3), dtype=np.uint8)
    for ch in range(3):
        channel = np.take(palette[:, ch], classes)
        channel += noise
        np.clip(channel, 0, 255, out=channel)
        out[..., ch] = channel
    return out


# --------------------------------------------------------------------------- blocks and parcels
@dataclass
class _Fill:
    """Accumulates what the parcels and streets add to the town (private builder state)."""

    solids: list[Solid]
    spots: list[ParkingSpot]
    ground: list[tuple[Rect, int]]  # axis-aligned rectangles painted onto the ground classes


def _block_intervals(roads: list[_Road], extent: float) -> list[tuple[float, float]]:
    """1-D gaps between the sidewalks of parallel roads, town edges included."""
    edges = (
        [-extent / 2]
        + [v for r in roads for v in (r.pos - r.outer_hw, r.pos + r.outer_hw)]
        + [extent / 2]
    )
    return [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a > 4.0]


def _subdivide(rect: Rect, lo: float, hi: float, rng: np.random.Generator) -> list[Rect]:
    """Guillotine cuts of ``rect`` into parcels with sides in about ``[lo, hi]``."""
    out, stack = [], [rect]
    while stack:
        x0, x1, y0, y1 = stack.pop()
        w, h = x1 - x0, y1 - y0
        side = max(w, h)
        if side <= hi or side < 2 * lo:
            out.append((x0, x1, y0, y1))
            continue
        cut = rng.uniform(max(lo, 0.3 * side), min(side - lo, 0.7 * side))
        if w >= h:
            stack += [(x0, x0 + cut, y0, y1), (x0 + cut, x1, y0, y1)]
        else:
            stack += [(x0, x1, y0, y0 + cut), (x0, x1, y0 + cut, y1)]
    return out


def _rgba(
    rgb: tuple[float, float, float], rng: np.random.Generator, jitter: float = 0.04
) -> tuple[float, float, float, float]:
    c = np.clip(np.asarray(rgb) + rng.uniform(-jitter, jitter, 3), 0.0, 1.0)
    return (float(c[0]), float(c[1]), float(c[2]), 1.0)


def _box(
    sem: int, rect: Rect, z0: float, height: float, rgba: tuple[float, float, float, float]
) -> Solid:
    x0, x1, y0, y1 = rect
    center = np.array([(x0 + x1) / 2, (y0 + y1) / 2, z0 + height / 2])
    return Solid(
        sem, "box", center, np.array([(x1 - x0) / 2, (y1 - y0) / 2, height / 2]), 0.0, rgba
    )


def _footprints(rect: Rect, style: TownStyle, rng: np.random.Generator) -> list[Rect]:
    """One or two (L-shaped) building footprints inside a parcel, behind the setbacks."""
    x0, x1, y0, y1 = rect
    sb = rng.uniform(*style.setback_m, size=4)
    ax0, ax1, ay0, ay1 = x0 + sb[0], x1 - sb[1], y0 + sb[2], y1 - sb[3]
    if ax1 - ax0 < 4.0 or ay1 - ay0 < 4.0:
        return []
    fw, fh = (
        (ax1 - ax0) * rng.uniform(*style.footprint_fill),
        (ay1 - ay0) * rng.uniform(*style.footprint_fill),
    )
    bx, by = rng.uniform(ax0, ax1 - fw), rng.uniform(ay0, ay1 - fh)
    if rng.random() >= style.wing_prob or min(fw, fh) < 10.0:
        return [(bx, bx + fw, by, by + fh)]
    cut, depth = rng.uniform(0.55, 0.75), rng.uniform(0.4, 0.8)
    if rng.random() < 0.5:
        xc = bx + cut * fw
        return [(bx, xc, by, by + fh), (xc, bx + fw, by, by + depth * fh)]
    yc = by + cut * fh
    return [(bx, bx + fw, by, yc), (bx, bx + depth * fw, yc, by + fh)]


def _add_buildings(
    rect: Rect, style: TownStyle, extent: float, rng: np.random.Generator, fill: _Fill
) -> list[Rect]:
    """Buildings of one parcel; taller towards the town centre. Returns their footprints."""
    boxes = _footprints(rect, style, rng)
    lo, hi = style.mid_height_m if rng.random() < style.mid_prob else style.height_m
    centre = np.hypot((rect[0] + rect[1]) / 2, (rect[2] + rect[3]) / 2) / (extent / 2)
    height = lo + (hi - lo) * rng.random() ** (1.0 + 1.5 * min(centre, 1.0))
    rgba = _rgba(style.building_rgb[rng.integers(len(style.building_rgb))], rng)
    for k, box in enumerate(boxes):
        h = height if k == 0 else lo + (height - lo) * rng.uniform(0.4, 1.0)
        fill.solids.append(_box(schema.SEM["building"], box, 0.0, h, rgba))
    return boxes


def _add_trees(
    rect: Rect, blockers: list[Rect], density: float, rng: np.random.Generator, fill: _Fill
) -> None:
    """Trees (cylinder trunk + ellipsoid crown) whose crowns stay inside ``rect`` and off ``blockers``."""
    x0, x1, y0, y1 = rect
    free = (x1 - x0) * (y1 - y0) - sum((b[1] - b[0]) * (b[3] - b[2]) for b in blockers)
    target = rng.poisson(density * max(free, 0.0) / 100.0)
    placed: list[tuple[float, float, float]] = []
    for _ in range(4 * target):
        if len(placed) >= target:
            break
        r = rng.uniform(1.5, 3.2)
        if x1 - x0 < 2 * r + 1 or y1 - y0 < 2 * r + 1:
            continue
        cx, cy = rng.uniform(x0 + r + 0.3, x1 - r - 0.3), rng.uniform(y0 + r + 0.3, y1 - r - 0.3)
        pad = r + 0.5
        if any(b[0] - pad < cx < b[1] + pad and b[2] - pad < cy < b[3] + pad for b in blockers):
            continue
        if any(np.hypot(cx - px, cy - py) < r + pr + 0.3 for px, py, pr in placed):
            continue
        placed.append((cx, cy, r))
        _tree(cx, cy, r, rng, fill)


def _tree(cx: float, cy: float, r: float, rng: np.random.Generator, fill: _Fill) -> None:
    trunk_h, trunk_r, rz = rng.uniform(1.8, 3.5), rng.uniform(0.15, 0.3), r * rng.uniform(0.8, 1.4)
    veg = schema.SEM["vegetation"]
    trunk = Solid(veg, "cylinder", np.array([cx, cy, trunk_h / 2]), np.array([trunk_r, trunk_r, trunk_h / 2]), 0.0,
                  _rgba((0.36, 0.26, 0.16), rng, 0.03))  # fmt: skip
    green = ((0.20, 0.42, 0.16), (0.28, 0.50, 0.20), (0.16, 0.35, 0.18), (0.35, 0.48, 0.18))
    crown = Solid(veg, "ellipsoid", np.array([cx, cy, trunk_h + 0.8 * rz]), np.array([r, r, rz]), 0.0,
                  _rgba(green[rng.integers(len(green))], rng))  # fmt: skip
    fill.solids += [trunk, crown]


def _add_lot(rect: Rect, rng: np.random.Generator, fill: _Fill) -> bool:
    """A parking lot: double rows of perpendicular stalls with aisles, walled on three sides.

    Works in (along, depth) coordinates: rows run along the parcel's longer side.
    """
    lot = (rect[0] + 1.0, rect[1] - 1.0, rect[2] + 1.0, rect[3] - 1.0)
    along_x = lot[1] - lot[0] >= lot[3] - lot[2]
    a0, a1, d0, d1 = lot if along_x else (lot[2], lot[3], lot[0], lot[1])
    stall_w, stall_l = LOT_STALL_M
    module = 2 * stall_l + LOT_AISLE_M
    modules = int((d1 - d0 - 2 * LOT_MARGIN_M) // module)
    stalls = int((a1 - a0 - 2 * LOT_MARGIN_M) // stall_w)
    if modules == 0 or stalls < 3:
        return False

    def to_rect(b0: float, b1: float, e0: float, e1: float) -> Rect:
        return (b0, b1, e0, e1) if along_x else (e0, e1, b0, b1)

    fill.ground.append((lot, schema.SEM["parking"]))
    start = a0 + (a1 - a0 - stalls * stall_w) / 2
    depth0 = d0 + (d1 - d0 - modules * module) / 2
    depth_yaw = np.pi / 2 if along_x else 0.0
    for m in range(modules):
        for row, facing in (
            (depth0 + m * module, 0.0),
            (depth0 + m * module + stall_l + LOT_AISLE_M, np.pi),
        ):
            for k in range(stalls + 1):
                line = start + k * stall_w
                fill.ground.append(
                    (
                        to_rect(line - 0.06, line + 0.06, row + 0.2, row + stall_l - 0.2),
                        schema.SEM["lane_marking"],
                    )
                )
            for k in range(stalls):
                a, d = start + (k + 0.5) * stall_w, row + stall_l / 2
                x, y = (a, d) if along_x else (d, a)
                yaw = depth_yaw + facing + (np.pi if rng.random() < 0.3 else 0.0)
                fill.spots.append(
                    ParkingSpot(
                        float(x),
                        float(y),
                        float(np.angle(np.exp(1j * yaw))),
                        "lot",
                        stall_l,
                        stall_w,
                    )
                )
    grey = _rgba((0.66, 0.65, 0.62), rng)
    for wall in (
        to_rect(a0, a1, d0, d0 + 0.4),
        to_rect(a0, a1, d1 - 0.4, d1),
        to_rect(a0, a0 + 0.4, d0 + 0.4, d1 - 0.4),
    ):
        fill.solids.append(_box(schema.SEM["barrier"], wall, 0.0, 0.8, grey))
    return True


def _fill_parcel(
    rect: Rect, style: TownStyle, extent: float, rng: np.random.Generator, fill: _Fill
) -> None:
    """A parcel becomes a parking lot, a garden / park, or buildings with trees around them."""
    r = rng.random()
    if (
        r < style.lot_prob
        and min(rect[1] - rect[0], rect[3] - rect[2]) >= 20.0
        and _add_lot(rect, rng, fill)
    ):
        return
    if r < style.lot_prob + style.green_prob:
        fill.ground.append((rect, schema.SEM["terrain"]))
        _add_trees(rect, [], style.park_trees_per_100m2, rng, fill)
        return
    footprints = _add_buildings(rect, style, extent, rng, fill)
    _add_trees(rect, footprints, style.yard_trees_per_100m2, rng, fill)


# --------------------------------------------------------------------------- streets
def _free_spans(
    lo: float, hi: float, cross: list[_Road], pad: float, use_square: bool
) -> list[tuple[float, float]]:
    """Intervals of ``[lo, hi]`` at least ``pad`` away from the crossing roads' squares or sidewalks."""
    cuts = sorted(
        (c.pos - w - pad, c.pos + w + pad)
        for c in cross
        for w in [c.square_hw if use_square else c.outer_hw]
    )
    spans, a = [], lo
    for c0, c1 in cuts:
        if c0 > a:
            spans.append((a, min(c0, hi)))
        a = max(a, c1)
    if a < hi:
        spans.append((a, hi))
    return [(s0, s1) for s0, s1 in spans if s1 - s0 > 1.0]


def _street_side(
    axis: int,
    road: _Road,
    side: int,
    cross: list[_Road],
    extent: float,
    style: TownStyle,
    rng: np.random.Generator,
    fill: _Fill,
) -> None:
    """Curb spots, lamps, bins and barrier walls along one side of a road."""
    lo, hi = -extent / 2 + EDGE_CLEAR_M, extent / 2 - EDGE_CLEAR_M
    heading = (np.pi / 2 if side > 0 else -np.pi / 2) if axis == 0 else (np.pi if side > 0 else 0.0)
    if road.parking:
        across = road.pos + side * (road.lanes_hw + PARKING_STRIP_M / 2)
        for a, b in _free_spans(lo, hi, cross, 2.0, True):
            n = int((b - a) // CURB_SPOT_M)
            for k in range(n):
                x, y = _xy(
                    axis, a + (b - a - n * CURB_SPOT_M) / 2 + (k + 0.5) * CURB_SPOT_M, across
                )
                fill.spots.append(
                    ParkingSpot(float(x), float(y), heading, "curb", CURB_SPOT_M, PARKING_STRIP_M)
                )
    prop, dark = schema.SEM["prop"], _rgba((0.25, 0.26, 0.28), rng, 0.02)
    for a, b in _free_spans(lo, hi, cross, 2.0, False):
        for along in np.arange(a + style.lamp_spacing_m / 2, b - 1.0, style.lamp_spacing_m):
            x, y = _xy(axis, float(along), road.pos + side * (road.carriage_hw + 0.6))
            fill.solids.append(
                Solid(
                    prop,
                    "cylinder",
                    np.array([x, y, 3.75]),
                    np.array([0.12, 0.12, 3.75]),
                    0.0,
                    dark,
                )
            )
            if rng.random() < 0.25 and along + 2.0 < b:
                x, y = _xy(axis, float(along) + 1.5, road.pos + side * (road.outer_hw - 1.2))
                bin_rect = (x - 0.25, x + 0.25, y - 0.25, y + 0.25)
                fill.solids.append(_box(prop, bin_rect, 0.0, 0.9, _rgba((0.2, 0.35, 0.25), rng)))
        if rng.random() < style.barrier_prob and b - a > 6.0:
            c0, c1 = (
                road.pos + side * (road.outer_hw - 0.55),
                road.pos + side * (road.outer_hw - 0.15),
            )
            p0, p1 = _xy(axis, a + 1.0, min(c0, c1)), _xy(axis, b - 1.0, max(c0, c1))
            wall = (float(p0[0]), float(p1[0]), float(p0[1]), float(p1[1]))
            fill.solids.append(
                _box(schema.SEM["barrier"], wall, 0.0, 0.9, _rgba((0.72, 0.71, 0.68), rng))
            )


# --------------------------------------------------------------------------- entry point
def build_town(style: str, cfg: TownConfig, rng: np.random.Generator) -> Town:
    """Generates a town of the registered ``style`` covering ``[-cfg.extent_m/2, cfg.extent_m/2]²``."""
    if style not in TOWN_STYLES:
        raise ValueError(f"unknown town style {style!r}; registered: {', '.join(TOWN_STYLES)}")
    st, extent = TOWN_STYLES[style], float(cfg.extent_m)
    size = round(extent / cfg.texture_m_per_px)
    roads = (_sample_roads(st, extent, rng), _sample_roads(st, extent, rng))
    nodes, lanes = _build_lanes(roads, extent)
    successors = _successors(lanes, roads, len(roads[0]) * len(roads[1]))
    fill = _Fill([], [], [])
    for axis in (0, 1):
        for road in roads[axis]:
            for side in (-1, 1):
                _street_side(axis, road, side, roads[1 - axis], extent, st, rng, fill)
    for x0, x1 in _block_intervals(roads[0], extent):
        for y0, y1 in _block_intervals(roads[1], extent):
            for parcel in _subdivide((x0, x1, y0, y1), *st.parcel_m, rng):
                _fill_parcel(parcel, st, extent, rng, fill)
    classes, rgb = _paint_ground(roads, extent, size, st, fill.ground, rng)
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
