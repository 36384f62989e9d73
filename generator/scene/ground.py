"""Road cross-sections and the ground they paint: class raster and texture (vectorised numpy).

Every road is straight and two-way: lanes on both sides of the centre line, an optional
curb-parking strip on each side, then a sidewalk; at a crossing the curb turns each corner on a
quarter circle (:data:`CURB_RADIUS_M`). The ground raster follows the town's raster
convention (docs/contracts.md: row 0 = north edge, column 0 = west edge).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from coperception_uavs.core import schema

LANE_WIDTH_M = 3.5
PARKING_STRIP_M = 2.5
#: Between the crossing carriageway and the stop line: zebra crossings live here.
CROSSING_MARGIN_M = 4.0
#: No curb parking or street furniture this close to the town edge (U-turn area).
EDGE_CLEAR_M = 25.0
#: Radius of the rounded curb at each corner of a crossing: the carriageway takes the corner
#: of the sidewalk outside a quarter circle tangent to both curbs, where turning vehicles cut it.
#: At most the narrowest sidewalk (3 m), so the rounding stays in the corner's sidewalk square,
#: which holds no street furniture (blocks.street_side keeps 2 m clear beyond the sidewalks).
CURB_RADIUS_M = 3.0
_LINE_M = 0.2

Rect = tuple[float, float, float, float]  # (x0, x1, y0, y1)


@dataclass(frozen=True)
class Road:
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


def road_point(axis: int, along: float, across: float) -> np.ndarray:
    """Point of a road frame: axis 0 = N–S road (along = y, across = x), 1 = E–W road."""
    return np.array([across, along]) if axis == 0 else np.array([along, across])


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

    def part(self, index: slice) -> _Profile:
        """The profile of a slice of the raster's columns or rows."""
        return _Profile(*(getattr(self, f.name)[index] for f in fields(self)))


def _profile(coord: np.ndarray, roads: list[Road]) -> _Profile:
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
    road |= np.add.outer(_corner_term(rows), _corner_term(cols)) > CURB_RADIUS_M**2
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


def _corner_term(profile: _Profile) -> np.ndarray:
    """Per row or column, the squared distance term of the rounded curb corners: a pixel at
    distances ``dr``, ``dc`` beyond two crossing curbs (both in ``[0, R)``) is carriageway where
    ``(R - dr)² + (R - dc)² > R²``, outside the quarter circle of radius R tangent to both curbs;
    ``-inf`` beyond ``[0, R)``, so that the sum there never exceeds R²."""
    beyond = np.abs(profile.u) - profile.carriage_hw
    near = (beyond >= 0) & (beyond < CURB_RADIUS_M)
    return np.where(near, (CURB_RADIUS_M - beyond) ** 2, -np.inf)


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


def paint_ground(
    roads: tuple[list[Road], list[Road]],
    extent: float,
    size: int,
    paved: bool,
    terrain_rgb: tuple[int, int, int],
    rects: list[tuple[Rect, int]],
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground classes <uint8: P, P> and texture <uint8: P, P, 3> (vectorised, painted in blocks
    of :data:`_BLOCK_ROWS` rows so that every temporary stays small)."""
    res = extent / size
    x = -extent / 2 + (np.arange(size) + 0.5) * res
    y = extent / 2 - (np.arange(size) + 0.5) * res
    cols, rows = _profile(x, roads[0]), _profile(y, roads[1])
    base = "sidewalk" if paved else "terrain"
    classes = np.full((size, size), schema.SEM[base], dtype=np.uint8)
    for block in _blocks(size):
        masks = _road_masks(cols, rows.part(block), x, y[block], extent)
        painted = classes[block]
        for name in ("sidewalk", "roadway", "parking", "lane_marking"):
            painted[masks[name]] = schema.SEM[name]
    for rect, sem in rects:
        classes[_rect_index(rect, extent, res, size)] = sem
    return classes, _texture(classes, x, y, terrain_rgb, rng)


#: Rows of the ground raster painted at a time.
_BLOCK_ROWS = 256
#: Per-pixel noise values the texture table covers: ``[-_NOISE_SPAN / 2, _NOISE_SPAN / 2)``.
_NOISE_SPAN = 32


def _blocks(size: int) -> list[slice]:
    return [slice(r, min(r + _BLOCK_ROWS, size)) for r in range(0, size, _BLOCK_ROWS)]


def _smooth_noise(
    size: int, cell: int, amplitude: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Bilinearly upsampled uniform noise with features ``cell`` pixels wide, as two factors
    ``left`` <float32: size, K> and ``interp`` <float32: size, K> of ``left @ interp.T``
    (rows of the product can then be computed a block at a time)."""
    knots = -(-size // cell) + 1
    coarse = rng.uniform(-amplitude, amplitude, size=(knots, knots)).astype(np.float32)
    pos = (np.arange(size) + 0.5) / cell
    i0 = np.minimum(pos.astype(int), knots - 2)
    w = (pos - i0).astype(np.float32)
    interp = np.zeros((size, knots), dtype=np.float32)  # row r blends knots i0[r], i0[r] + 1
    interp[np.arange(size), i0] = 1 - w
    interp[np.arange(size), i0 + 1] = w
    return interp @ coarse, interp


def _texture_table(terrain_rgb: tuple[int, int, int]) -> np.ndarray:
    """Colours <uint8: 256 * 2 * S, 3> by ``(class * 2 + joint) * S + noise + S / 2``
    (S = :data:`_NOISE_SPAN`): the class colour plus the noise scaled by the class's amplitude,
    darker on paving joints, clipped to [0, 255]."""
    palette = np.zeros((256, 3), dtype=np.int16)
    palette[schema.SEM["terrain"]] = terrain_rgb
    for name, rgb in _GROUND_RGB.items():
        palette[schema.SEM[name]] = rgb
    amplitude = np.ones(256, dtype=np.int16)
    amplitude[schema.SEM["terrain"]] = 2  # grass is patchier than asphalt
    noise = np.arange(_NOISE_SPAN, dtype=np.int16) - _NOISE_SPAN // 2
    joint = np.array([0, 16], dtype=np.int16)
    table = (
        palette[:, None, None, :]
        + (amplitude[:, None, None] * noise[None, None, :])[..., None]
        - joint[None, :, None, None]
    )  # [256, 2, S, 3]
    return np.clip(table, 0, 255).astype(np.uint8).reshape(-1, 3)


def _texture(
    classes: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    terrain_rgb: tuple[int, int, int],
    rng: np.random.Generator,
) -> np.ndarray:
    """Ground texture <uint8: P, P, 3>: per-class colours, coarse and fine noise, paving joints
    on sidewalks, looked up in :func:`_texture_table` a block of rows at a time."""
    size = classes.shape[0]
    table = _texture_table(terrain_rgb)
    left, interp = _smooth_noise(size, 24, 9.0, rng)
    fine = rng.integers(-5, 6, size=(size, size), dtype=np.int8)
    joint_rows, joint_cols = np.mod(y, 1.5) < 0.08, np.mod(x, 1.5) < 0.08
    out = np.empty((size, size, 3), dtype=np.uint8)
    for block in _blocks(size):
        index = (left[block] @ interp.T).astype(np.int16)  # in [-9, 9]
        index += fine[block]
        index += _NOISE_SPAN // 2
        sidewalk = classes[block] == schema.SEM["sidewalk"]
        joint = np.logical_or.outer(joint_rows[block], joint_cols) & sidewalk
        index += (classes[block].astype(np.int16) * 2 + joint) * _NOISE_SPAN
        np.take(table, index, axis=0, out=out[block], mode="clip")  # indices are in range
    return out


# --------------------------------------------------------------------------- wear (appearance)
def _bilinear_at(coarse: np.ndarray, rows: np.ndarray, cols: np.ndarray, cell: float) -> np.ndarray:
    """Knots ``coarse`` <float32: K, K> spaced ``cell`` pixels apart, bilinearly interpolated at
    the centres of pixels (rows, cols) <int: n>."""
    r, c = (rows + 0.5) / cell, (cols + 0.5) / cell
    r0 = np.minimum(r.astype(int), coarse.shape[0] - 2)
    c0 = np.minimum(c.astype(int), coarse.shape[1] - 2)
    wr, wc = (r - r0).astype(np.float32), (c - c0).astype(np.float32)
    top = coarse[r0, c0] * (1 - wc) + coarse[r0, c0 + 1] * wc
    bottom = coarse[r0 + 1, c0] * (1 - wc) + coarse[r0 + 1, c0 + 1] * wc
    return top * (1 - wr) + bottom * wr


def wear_roads(
    classes: np.ndarray, rgb: np.ndarray, m_per_px: float, strength: float, rng: np.random.Generator
) -> None:
    """Asphalt patches (a few metres across, ± grey) on roadway and parking, and lane markings
    worn towards the asphalt in places, painted into ``rgb`` <uint8: P, P, 3> in place; the
    classes do not change. ``strength`` scales both (0: nothing, and no draw)."""
    if strength <= 0:
        return
    size = classes.shape[0]
    left, interp = _smooth_noise(size, max(round(6.0 / m_per_px), 2), 12.0 * strength, rng)
    mark_px = 1.2 / m_per_px
    marks = rng.uniform(0, 1, (int(size / mark_px) + 2,) * 2).astype(np.float32)
    fade = float(rng.uniform(0.05, 0.35))  # how worn this town's markings are
    asphalt = np.array(_GROUND_RGB["roadway"], dtype=np.float32)
    roadway, parking = schema.SEM["roadway"], schema.SEM["parking"]
    for block in _blocks(size):
        cls, out = classes[block], rgb[block]
        road = (cls == roadway) | (cls == parking)
        shift = np.where(road, (left[block] @ interp.T).astype(np.int16), np.int16(0))
        out[...] = np.clip(out + shift[..., None], 0, 255)  # uint8 + int16 -> int16, clipped
        rows, cols = np.nonzero(cls == schema.SEM["lane_marking"])
        if rows.size:
            noise = _bilinear_at(marks, rows + block.start, cols, mark_px)
            a = (np.clip(fade + noise - 0.55, 0.0, 0.8) * min(strength, 1.0))[:, None]
            out[rows, cols] = (out[rows, cols] * (1 - a) + asphalt * a).astype(np.uint8)
