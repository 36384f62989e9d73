"""What stands on a town's blocks and along its streets: static solids and parking spots.

Blocks (the land between sidewalks) are cut into parcels holding buildings, gardens with trees, or
parking lots; in a style's tower blocks most parcels hold towers. Street sides get curb parking
spots, lamps, bins and low walls. Everything is appended to a :class:`Fill`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import schema
from generator.scene.ground import EDGE_CLEAR_M, PARKING_STRIP_M, Rect, Road, road_point
from generator.scene.styles import TownStyle

CURB_SPOT_M = 7.0
LOT_STALL_M = (2.8, 6.0)  # (width, length)
LOT_AISLE_M = 6.5
LOT_MARGIN_M = 1.5
#: Towers stand only in blocks at least this fraction of the half-extent from the town centre.
TOWER_FREE_RADIUS = 0.7


# --------------------------------------------------------------------------- data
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


@dataclass(frozen=True)
class ParkingSpot:
    """A parking space centred at (x, y); ``yaw`` is the parked vehicle's heading."""

    x: float
    y: float
    yaw: float
    kind: str  # "curb" | "lot"
    length: float
    width: float


# --------------------------------------------------------------------------- blocks and parcels
@dataclass
class Fill:
    """Accumulates what the parcels and streets add to the town (private builder state)."""

    solids: list[Solid]
    spots: list[ParkingSpot]
    ground: list[tuple[Rect, int]]  # axis-aligned rectangles painted onto the ground classes


def block_intervals(roads: list[Road], extent: float) -> list[tuple[float, float]]:
    """1-D gaps between the sidewalks of parallel roads, town edges included."""
    edges = (
        [-extent / 2]
        + [v for r in roads for v in (r.pos - r.outer_hw, r.pos + r.outer_hw)]
        + [extent / 2]
    )
    return [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a > 4.0]


def tower_blocks(
    blocks: list[Rect], style: TownStyle, extent: float, rng: np.random.Generator
) -> set[int]:
    """Indices of the blocks holding towers: ``style.tower_blocks_per_km2`` of them, drawn among the
    blocks wholly outside the central flight zone (radius ``TOWER_FREE_RADIUS`` × extent / 2), so
    that the middle of the town stays mid-rise and low flights have room to stay clear of towers."""
    count = round(style.tower_blocks_per_km2 * (extent / 1000.0) ** 2)
    if count == 0:
        return set()
    nearest = np.array(
        [np.hypot(max(x0, 0.0, -x1), max(y0, 0.0, -y1)) for x0, x1, y0, y1 in blocks]
    )
    eligible = np.flatnonzero(nearest >= TOWER_FREE_RADIUS * extent / 2)
    picked = rng.choice(eligible, min(count, len(eligible)), replace=False) if len(eligible) else []
    return {int(i) for i in picked}


def subdivide(rect: Rect, lo: float, hi: float, rng: np.random.Generator) -> list[Rect]:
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
    rect: Rect, style: TownStyle, extent: float, tower: bool, rng: np.random.Generator, fill: Fill
) -> list[Rect]:
    """Buildings of one parcel, a tower in a tower block (``style.tower_prob``); other buildings
    are taller towards the town centre. Returns their footprints."""
    boxes = _footprints(rect, style, rng)
    if tower and rng.random() < style.tower_prob:
        lo, hi = style.tower_m
        height = lo + (hi - lo) * rng.random() ** 1.5
    else:
        lo, hi = style.mid_height_m if rng.random() < style.mid_prob else style.height_m
        centre = np.hypot((rect[0] + rect[1]) / 2, (rect[2] + rect[3]) / 2) / (extent / 2)
        height = lo + (hi - lo) * rng.random() ** (1.0 + 1.5 * min(centre, 1.0))
    rgba = _rgba(style.building_rgb[rng.integers(len(style.building_rgb))], rng)
    for k, box in enumerate(boxes):
        h = height if k == 0 else lo + (height - lo) * rng.uniform(0.4, 1.0)
        fill.solids.append(_box(schema.SEM["building"], box, 0.0, h, rgba))
    return boxes


def _add_trees(
    rect: Rect, blockers: list[Rect], density: float, rng: np.random.Generator, fill: Fill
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


def _tree(cx: float, cy: float, r: float, rng: np.random.Generator, fill: Fill) -> None:
    trunk_h, trunk_r, rz = rng.uniform(1.8, 3.5), rng.uniform(0.15, 0.3), r * rng.uniform(0.8, 1.4)
    veg = schema.SEM["vegetation"]
    trunk = Solid(
        veg,
        "cylinder",
        np.array([cx, cy, trunk_h / 2]),
        np.array([trunk_r, trunk_r, trunk_h / 2]),
        0.0,
        _rgba((0.36, 0.26, 0.16), rng, 0.03),
    )
    green = ((0.20, 0.42, 0.16), (0.28, 0.50, 0.20), (0.16, 0.35, 0.18), (0.35, 0.48, 0.18))
    crown = Solid(
        veg,
        "ellipsoid",
        np.array([cx, cy, trunk_h + 0.8 * rz]),
        np.array([r, r, rz]),
        0.0,
        _rgba(green[rng.integers(len(green))], rng),
    )
    fill.solids += [trunk, crown]


def _add_lot(rect: Rect, rng: np.random.Generator, fill: Fill) -> bool:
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


def fill_parcel(
    rect: Rect, style: TownStyle, extent: float, tower: bool, rng: np.random.Generator, fill: Fill
) -> None:
    """A parcel becomes a parking lot, a garden / park, or buildings with trees around them
    (``tower``: the parcel lies in a tower block)."""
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
    footprints = _add_buildings(rect, style, extent, tower, rng, fill)
    _add_trees(rect, footprints, style.yard_trees_per_100m2, rng, fill)


# --------------------------------------------------------------------------- streets
def _free_spans(
    lo: float, hi: float, cross: list[Road], pad: float, use_square: bool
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


def street_side(
    axis: int,
    road: Road,
    side: int,
    cross: list[Road],
    extent: float,
    style: TownStyle,
    rng: np.random.Generator,
    fill: Fill,
) -> None:
    """Curb spots, lamps, bins and barrier walls along one side of a road."""
    lo, hi = -extent / 2 + EDGE_CLEAR_M, extent / 2 - EDGE_CLEAR_M
    heading = (np.pi / 2 if side > 0 else -np.pi / 2) if axis == 0 else (np.pi if side > 0 else 0.0)
    if road.parking:
        across = road.pos + side * (road.lanes_hw + PARKING_STRIP_M / 2)
        for a, b in _free_spans(lo, hi, cross, 2.0, True):
            n = int((b - a) // CURB_SPOT_M)
            for k in range(n):
                x, y = road_point(
                    axis, a + (b - a - n * CURB_SPOT_M) / 2 + (k + 0.5) * CURB_SPOT_M, across
                )
                fill.spots.append(
                    ParkingSpot(float(x), float(y), heading, "curb", CURB_SPOT_M, PARKING_STRIP_M)
                )
    prop, dark = schema.SEM["prop"], _rgba((0.25, 0.26, 0.28), rng, 0.02)
    for a, b in _free_spans(lo, hi, cross, 2.0, False):
        for along in np.arange(a + style.lamp_spacing_m / 2, b - 1.0, style.lamp_spacing_m):
            x, y = road_point(axis, float(along), road.pos + side * (road.carriage_hw + 0.6))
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
                x, y = road_point(axis, float(along) + 1.5, road.pos + side * (road.outer_hw - 1.2))
                bin_rect = (x - 0.25, x + 0.25, y - 0.25, y + 0.25)
                fill.solids.append(_box(prop, bin_rect, 0.0, 0.9, _rgba((0.2, 0.35, 0.25), rng)))
        if rng.random() < style.barrier_prob and b - a > 6.0:
            c0, c1 = (
                road.pos + side * (road.outer_hw - 0.55),
                road.pos + side * (road.outer_hw - 0.15),
            )
            p0, p1 = road_point(axis, a + 1.0, min(c0, c1)), road_point(axis, b - 1.0, max(c0, c1))
            wall = (float(p0[0]), float(p1[0]), float(p0[1]), float(p1[1]))
            fill.solids.append(
                _box(schema.SEM["barrier"], wall, 0.0, 0.9, _rgba((0.72, 0.71, 0.68), rng))
            )
