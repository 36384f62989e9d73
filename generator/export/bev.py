"""BEV semantic maps: per UAV and sample, rasterised exactly from the world description.

Nothing is rendered. The map lies in the UAV's gravity-aligned frame (body yaw only, origin below
the UAV on z = 0), ``cfg.bev_m_per_cell`` per cell over a square of side ``cfg.bev_range_m``; cell
(r, c) has its centre at ``x = range/2 − (r + 0.5)·res`` (forward is up) and
``y = range/2 − (c + 0.5)·res`` (left is left). Classes are :data:`schema.BEV_CLASSES`.

Each cell takes, in painting order (later wins):

1. the town's ground class (``town.ground_classes``, nearest pixel) at the cell centre, or
   ``others`` outside the town;
2. the footprints of the town's solids (boxes as yawed rectangles, cylinders and ellipsoids as
   yawed ellipses), lowest top first so that the highest solid wins;
3. the vehicles' footprints.

Footprints are tested exactly at cell centres (closed sets). :class:`TownBevIndex` holds what is
fixed per town; build it once per town and pass it to :func:`render_bev` for every map.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.config import AnnotationConfig
from coperception_uavs.core.geometry import Grid
from generator.export.protocols import SolidRecord, TownGround, VehiclePoses, VehicleRecord

#: Footprint shapes: a yawed rectangle (|u| <= a, |v| <= b) or a yawed ellipse ((u/a)² + (v/b)² <= 1).
RECTANGLE, ELLIPSE = 0, 1
_SHAPE_FOOTPRINT = {"box": RECTANGLE, "cylinder": ELLIPSE, "ellipsoid": ELLIPSE}


def _semantic_to_bev_lut() -> np.ndarray:
    lut = np.full(256, schema.BEV["others"], dtype=np.uint8)
    for semantic, bev_class in schema.SEMANTIC_TO_BEV.items():
        lut[semantic] = bev_class
    return lut


#: <uint8: 256> semantic id -> BEV class.
SEMANTIC_TO_BEV_LUT = _semantic_to_bev_lut()


# --------------------------------------------------------------------------- grid and pose
def bev_grid(cfg: AnnotationConfig) -> Grid:
    """The map's ``forward_left`` grid (384 cells per side for 96 m at 0.25 m)."""
    return Grid(cfg.bev_range_m, cfg.bev_m_per_cell)


def bev_pose(uav_position: np.ndarray, uav_quaternion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """BEV frame in global: ``(translation <3>, rotation <4> [w, x, y, z])``.

    The UAV's gravity-aligned frame of :func:`geometry.bev_to_global` (its heading only, origin
    on the ground below it), as the pose ``bev_map.json`` records.
    """
    position = np.asarray(uav_position, dtype=float)
    translation = np.array([position[0], position[1], 0.0])
    return translation, geometry.quat_normalize(
        geometry.yaw_quat(geometry.quat_yaw(uav_quaternion))
    )


# --------------------------------------------------------------------------- footprints
@dataclass(frozen=True)
class Footprints:
    """Flat footprints in some frame: ``shape`` <int: S> (RECTANGLE | ELLIPSE), ``center`` <S, 2>,
    ``half`` <S, 2> half-extents along the footprint's own axes, ``yaw`` <S>, ``bev_class``
    <uint8: S>, ``top`` <S> height of the top (painting order)."""

    shape: np.ndarray
    center: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    bev_class: np.ndarray
    top: np.ndarray

    def __len__(self) -> int:
        return len(self.shape)

    def take(self, index: np.ndarray) -> Footprints:
        return Footprints(*(a[index] for a in self._arrays()))

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return self.shape, self.center, self.half, self.yaw, self.bev_class, self.top

    def in_frame(self, translation_xy: np.ndarray, yaw: float) -> Footprints:
        """The same footprints in a frame at ``translation_xy`` rotated by ``yaw`` (global -> frame)."""
        c, s = np.cos(yaw), np.sin(yaw)
        d = self.center - np.asarray(translation_xy, dtype=float)
        center = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
        return Footprints(self.shape, center, self.half, self.yaw - yaw, self.bev_class, self.top)

    def extents(self) -> np.ndarray:
        """<float: S, 2> half-sizes of the axis-aligned bounding boxes."""
        c, s = np.abs(np.cos(self.yaw)), np.abs(np.sin(self.yaw))
        a, b = self.half[:, 0], self.half[:, 1]
        rect = np.stack([c * a + s * b, s * a + c * b], axis=1)
        ellipse = np.stack([np.hypot(c * a, s * b), np.hypot(s * a, c * b)], axis=1)
        return np.where((self.shape == RECTANGLE)[:, None], rect, ellipse)


def solid_footprints(solids: Sequence[SolidRecord]) -> Footprints:
    """Footprints of ``town.Solid`` records, sorted by top height (stable), lowest first."""
    if not solids:
        empty = np.zeros((0, 2))
        return Footprints(
            np.zeros(0, int), empty, empty, np.zeros(0), np.zeros(0, np.uint8), np.zeros(0)
        )
    shape = np.array([_SHAPE_FOOTPRINT[s.shape] for s in solids])
    center = np.array([s.center for s in solids], dtype=float)
    half = np.array([s.half_size for s in solids], dtype=float)
    footprints = Footprints(
        shape=shape,
        center=center[:, :2],
        half=half[:, :2],
        yaw=np.array([s.yaw for s in solids], dtype=float),
        bev_class=SEMANTIC_TO_BEV_LUT[np.array([s.semantic for s in solids])],
        top=center[:, 2] + half[:, 2],
    )
    return footprints.take(np.argsort(footprints.top, kind="stable"))


def vehicle_footprints(states: VehiclePoses, vehicles: Sequence[VehicleRecord]) -> Footprints:
    """Rectangles of the vehicles (``VehicleStates.xy``, ``.yaw``; ``Vehicle.size`` = [w, l, h])."""
    size = np.array([v.size for v in vehicles], dtype=float).reshape(-1, 3)
    n = len(size)
    return Footprints(
        shape=np.full(n, RECTANGLE),
        center=np.asarray(states.xy, dtype=float).reshape(n, 2),
        half=size[:, [1, 0]] / 2,
        yaw=np.asarray(states.yaw, dtype=float).reshape(n),
        bev_class=np.full(n, schema.BEV["vehicle"], dtype=np.uint8),
        top=size[:, 2],
    )


# --------------------------------------------------------------------------- per-town index
class TownBevIndex:
    """What BEV maps of one town share; build it once per town.

    ``ground`` <uint8: P, P>: the ground in BEV classes, in the town raster convention (row 0
    north, column 0 west), a view into ``padded_ground`` <uint8: P + 2, P + 2> (a border of
    ``others``); ``solids``: the solids' global footprints, lowest top first.

    :param town: a ``town.Town`` (``extent_m``, ``m_per_px``, ``ground_classes``, ``solids``).
    """

    def __init__(self, town: TownGround) -> None:
        self.extent_m = float(town.extent_m)
        self.m_per_px = float(town.m_per_px)
        ground = SEMANTIC_TO_BEV_LUT[np.asarray(town.ground_classes)]
        self.padded_ground: np.ndarray = np.pad(ground, 1, constant_values=schema.BEV["others"])
        self.ground: np.ndarray = self.padded_ground[1:-1, 1:-1]
        self.solids: Footprints = solid_footprints(town.solids)
        self._solid_extents = self.solids.extents()

    @classmethod
    def of(cls, town: TownGround) -> TownBevIndex:
        """The index of ``town``, built once per town and process (the last town's is kept:
        flights come town by town)."""
        return _index_of(town)

    def solids_near(self, center_xy: np.ndarray, half_width: float) -> Footprints:
        """Footprints whose bounding boxes meet the square ``center_xy ± half_width`` (in order)."""
        gap = np.abs(self.solids.center - np.asarray(center_xy, dtype=float)) - self._solid_extents
        return self.solids.take(np.flatnonzero(np.all(gap <= half_width, axis=1)))


@functools.lru_cache(maxsize=1)
def _index_of(town: TownGround) -> TownBevIndex:
    return TownBevIndex(town)


def render_bev(
    index: TownBevIndex,
    vehicles: Sequence[VehicleRecord],
    states: VehiclePoses,
    uav_position: np.ndarray,
    uav_quaternion: np.ndarray,
    cfg: AnnotationConfig,
) -> np.ndarray:
    """BEV semantic map <uint8: H, W> of one UAV (see the module docstring).

    :param index: the :class:`TownBevIndex` of the flight's town.
    :param vehicles: ``traffic.Vehicle`` records; ``states``: their ``VehicleStates``, same order.
    :param uav_position: <float: 3> and ``uav_quaternion`` <float: 4>: UAV body pose in global.
    """
    translation, rotation = bev_pose(uav_position, uav_quaternion)
    yaw = geometry.quat_yaw(rotation)
    out = _ground(index, translation[:2], yaw, cfg)
    near = index.solids_near(translation[:2], cfg.bev_range_m / np.sqrt(2))  # covers any yaw
    _paint(out, near.in_frame(translation[:2], yaw), cfg)
    _paint(out, vehicle_footprints(states, vehicles).in_frame(translation[:2], yaw), cfg)
    return out


def _ground(
    index: TownBevIndex, origin_xy: np.ndarray, yaw: float, cfg: AnnotationConfig
) -> np.ndarray:
    """<uint8: H, W> ground classes sampled at the cell centres; ``others`` outside the town.

    The hot loop of a map, so the two grids (BEV cells, ``north_up`` town pixels) are not
    composed through ``Grid`` calls: outer sums over rows and columns replace an [H, W, 2]
    array per step, in an arithmetic order of their own.
    """
    centres = bev_grid(cfg).centre_coordinates()
    c, s = np.cos(yaw), np.sin(yaw)
    half, res = index.extent_m / 2, index.m_per_px
    # Continuous town-pixel coordinates of the cell centres (global = origin + R(yaw) @ body),
    # as outer sums over rows and columns; clipping to one pixel beyond the town lands outside
    # cells on the padded border of ``others``.
    size = index.ground.shape[0]
    col = ((origin_xy[0] + half + c * centres) / res)[:, None] - (s * centres / res)[None, :]
    row = ((half - origin_xy[1] - s * centres) / res)[:, None] - (c * centres / res)[None, :]
    # After the shift by +1 every coordinate is >= 0, so truncation is the floor.
    cols = (np.clip(col, -1, size, out=col) + 1).astype(np.intp)
    rows = (np.clip(row, -1, size, out=row) + 1).astype(np.intp)
    rows *= size + 2
    rows += cols
    return index.padded_ground.ravel().take(rows)


def _paint(out: np.ndarray, footprints: Footprints, cfg: AnnotationConfig) -> None:
    """Paint BEV-frame footprints into ``out`` <uint8: H, W> in order (later wins)."""
    if len(footprints) == 0:
        return
    grid = bev_grid(cfg)
    n, centres = out.shape[0], grid.centre_coordinates()
    extents = footprints.extents()
    # Cell index ranges whose centres can fall inside each footprint's bounding box, one cell
    # wider on each side so that rounding never hides a boundary cell from the exact test.
    lo = np.floor(grid.to_cells(footprints.center + extents) - 0.5).astype(np.int64)
    hi = np.ceil(grid.to_cells(footprints.center - extents) - 0.5).astype(np.int64) + 1
    lo, hi = np.clip(lo, 0, n), np.clip(hi, 0, n)
    hit = np.flatnonzero(np.all(hi > lo, axis=1))
    # Python scalars in the loop: numpy scalar indexing would cost more than the tests.
    windows = np.concatenate([lo, hi], axis=1)[hit].tolist()
    yaw = footprints.yaw[hit]
    params = np.column_stack(
        [footprints.center[hit], footprints.half[hit], np.cos(yaw), np.sin(yaw)]
    ).tolist()
    kinds, classes = footprints.shape[hit].tolist(), footprints.bev_class[hit].tolist()
    for (r0, c0, r1, c1), (cx, cy, a, b, cos, sin), kind, bev_class in zip(
        windows, params, kinds, classes, strict=True
    ):
        mask = _inside(centres[r0:r1, None] - cx, centres[None, c0:c1] - cy, kind, a, b, cos, sin)
        out[r0:r1, c0:c1][mask] = bev_class


def _inside(
    dx: np.ndarray, dy: np.ndarray, kind: int, a: float, b: float, cos: float, sin: float
) -> np.ndarray:
    """Whether offsets (dx <h, 1>, dy <1, w>) from a footprint's centre lie in it: <bool: h, w>.

    ``a``, ``b``: half-extents (semi-axes) along the footprint's axes, yawed by (cos, sin).
    """
    u = cos * dx + sin * dy
    v = cos * dy - sin * dx
    if kind == RECTANGLE:
        return (np.abs(u) <= a) & (np.abs(v) <= b)
    return np.square(u / a) + np.square(v / b) <= 1.0
