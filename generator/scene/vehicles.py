"""The vehicles of a town: their records, and where they start (driving on lanes, parked on spots)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import schema
from coperception_uavs.core.config import TrafficConfig
from generator.scene.styles import TOWN_STYLES
from generator.scene.town import Town

_SPAWN_GAP_M = 6.0

_COLOURS = {
    "car": (
        (0.92, 0.92, 0.92),
        (0.08, 0.08, 0.09),
        (0.65, 0.66, 0.68),
        (0.40, 0.41, 0.43),
        (0.10, 0.16, 0.40),
        (0.62, 0.08, 0.08),
        (0.10, 0.28, 0.16),
        (0.78, 0.72, 0.58),
        (0.95, 0.80, 0.10),
    ),
    "van": ((0.95, 0.95, 0.95), (0.65, 0.66, 0.68), (0.10, 0.16, 0.40), (0.15, 0.15, 0.16)),
    "truck": (
        (0.95, 0.95, 0.95),
        (0.70, 0.12, 0.10),
        (0.12, 0.25, 0.55),
        (0.90, 0.45, 0.08),
        (0.20, 0.40, 0.20),
    ),
    "bus": ((0.95, 0.78, 0.10), (0.92, 0.92, 0.92), (0.70, 0.10, 0.10), (0.10, 0.30, 0.60)),
}


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of a flight; ``instance`` is 1-based, ``size`` = ``[w, l, h]`` metres."""

    instance: int
    type: str
    category: str
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    parked: bool


# --------------------------------------------------------------------------- body types
@dataclass(frozen=True)
class BodyPart:
    """One box of a vehicle body in fractions of its 3D box (centre and size along length, width,
    height; the box spans ``[-0.5, 0.5]`` on each): every part stays inside the box."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    finish: str  # "paint" | "glass" | "tyre" | "cargo" (the vehicle's second colour) | "trim"


def _wheels(
    front: float, rear: float, length: float = 0.17, height: float = 0.28
) -> tuple[BodyPart, ...]:
    """Two axles of dark wheels at the bottom of the box (seen between the body and the road)."""
    z = -0.5 + height / 2
    return tuple(BodyPart((x, 0.0, z), (length, 1.0, height), "tyre") for x in (front, rear))


_SEDAN = (
    *_wheels(0.31, -0.31),
    BodyPart((0.0, 0.0, -0.14), (1.0, 1.0, 0.4), "paint"),
    BodyPart((-0.05, 0.0, 0.22), (0.48, 0.9, 0.32), "glass"),
    BodyPart((-0.06, 0.0, 0.44), (0.4, 0.86, 0.12), "paint"),
)
_HATCHBACK = (
    *_wheels(0.31, -0.31),
    BodyPart((0.0, 0.0, -0.14), (1.0, 1.0, 0.4), "paint"),
    BodyPart((-0.12, 0.0, 0.22), (0.58, 0.9, 0.32), "glass"),
    BodyPart((-0.14, 0.0, 0.44), (0.5, 0.86, 0.12), "paint"),
)
_SUV = (
    *_wheels(0.31, -0.31, height=0.3),
    BodyPart((0.0, 0.0, -0.1), (1.0, 1.0, 0.48), "paint"),
    BodyPart((-0.08, 0.0, 0.27), (0.66, 0.92, 0.26), "glass"),
    BodyPart((-0.09, 0.0, 0.45), (0.62, 0.9, 0.1), "paint"),
)
_VAN = (
    *_wheels(0.33, -0.31, height=0.3),
    BodyPart((-0.04, 0.0, 0.08), (0.92, 1.0, 0.84), "paint"),
    BodyPart((0.46, 0.0, -0.14), (0.08, 1.0, 0.4), "paint"),
    BodyPart((0.45, 0.0, 0.2), (0.1, 0.94, 0.3), "glass"),
)
_BOX_TRUCK = (
    *_wheels(0.36, -0.28, 0.2, 0.2),
    BodyPart((0.365, 0.0, -0.06), (0.25, 1.0, 0.56), "paint"),
    BodyPart((0.37, 0.0, 0.1), (0.26, 0.96, 0.18), "glass"),  # proud of the cab front
    BodyPart((-0.13, 0.0, 0.08), (0.74, 1.0, 0.84), "cargo"),
)
_FLATBED = (
    *_wheels(0.36, -0.28, 0.2, 0.2),
    BodyPart((0.365, 0.0, -0.06), (0.25, 1.0, 0.56), "paint"),
    BodyPart((0.37, 0.0, 0.1), (0.26, 0.96, 0.18), "glass"),
    BodyPart((-0.13, 0.0, -0.24), (0.74, 1.0, 0.12), "trim"),  # the bed
    BodyPart((-0.15, 0.0, 0.12), (0.5, 0.84, 0.76), "cargo"),  # its load: a container
)
_BUS = (
    *_wheels(0.3, -0.28, 0.1, 0.18),
    BodyPart((0.0, 0.0, -0.02), (1.0, 0.98, 0.6), "paint"),
    BodyPart((0.0, 0.0, 0.12), (0.98, 1.0, 0.26), "glass"),  # window strip, proud of the sides
    BodyPart((0.0, 0.0, 0.39), (1.0, 0.98, 0.22), "paint"),
)

#: Body types per vehicle type, with the chance of each.
BODY_TYPES: dict[str, dict[str, tuple[float, tuple[BodyPart, ...]]]] = {
    "car": {"sedan": (0.45, _SEDAN), "hatchback": (0.25, _HATCHBACK), "suv": (0.3, _SUV)},
    "van": {"van": (1.0, _VAN)},
    "truck": {"box_truck": (0.7, _BOX_TRUCK), "flatbed": (0.3, _FLATBED)},
    "bus": {"bus": (1.0, _BUS)},
}


def draw_bodies(
    vehicles: list[Vehicle] | tuple[Vehicle, ...], rng: np.random.Generator
) -> tuple[str, ...]:
    """A body type of :data:`BODY_TYPES` per vehicle, one draw each (in order)."""
    out = []
    for vehicle in vehicles:
        names = list(BODY_TYPES[vehicle.type])
        p = np.array([BODY_TYPES[vehicle.type][n][0] for n in names])
        out.append(names[int(rng.choice(len(names), p=p / p.sum()))])
    return tuple(out)


def body_parts(vehicle_type: str, body: str) -> tuple[BodyPart, ...]:
    return BODY_TYPES[vehicle_type][body][1]


# --------------------------------------------------------------------------- placement
@dataclass(frozen=True, eq=False)
class Driving:
    """Driving vehicles where they start: ``lane`` <int: D> ids and centre arc lengths ``s``
    <float: D> along them."""

    vehicles: list[Vehicle]
    lane: np.ndarray
    s: np.ndarray


@dataclass(frozen=True, eq=False)
class Parked:
    """Parked vehicles: centres ``xy`` <float: n, 2>, headings ``yaw`` <float: n> and ``half``
    <float: n, 2> half-sizes (along, across)."""

    vehicles: list[Vehicle]
    xy: np.ndarray
    yaw: np.ndarray
    half: np.ndarray


# --------------------------------------------------------------------------- spawning
def _draw_vehicles(
    types: list[str], parked: bool, first_instance: int, rng: np.random.Generator
) -> list[Vehicle]:
    out = []
    for k, name in enumerate(types):
        vt = schema.VEHICLE_TYPES[name]
        size = np.asarray(vt.size) * (1 + vt.size_jitter * rng.uniform(-1.0, 1.0, 3))
        palette = _COLOURS[name]
        rgb = np.clip(
            np.asarray(palette[rng.integers(len(palette))]) + rng.uniform(-0.03, 0.03, 3), 0, 1
        )
        out.append(
            Vehicle(
                first_instance + k,
                name,
                vt.category,
                tuple(float(v) for v in size),
                (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0),
                parked,
            )
        )
    return out


def _type_weights(
    cfg: TrafficConfig, fits: tuple[float, float] | None = None
) -> tuple[list[str], np.ndarray]:
    """Vehicle types and normalised weights; with ``fits`` = (length, width) only the types whose
    largest jittered size fits in such a spot (empty if none does)."""
    names = []
    for name, weight in cfg.type_weights.items():
        vt = schema.VEHICLE_TYPES[name]
        w, length = (d * (1 + vt.size_jitter) for d in vt.size[:2])
        if weight > 0 and (fits is None or (length <= fits[0] - 0.4 and w <= fits[1] - 0.2)):
            names.append(name)
    weights = np.array([cfg.type_weights[n] for n in names], dtype=float)
    return names, weights / weights.sum() if len(names) else weights


def spawn_driving(
    town: Town,
    cfg: TrafficConfig,
    setback: np.ndarray,
    first_instance: int,
    rng: np.random.Generator,
) -> Driving:
    """Driving vehicles spread over the lanes, behind their waiting setbacks <float: L>, at the
    town style's share of ``cfg.vehicles_per_km_lane``."""
    full = np.array([lane.length for lane in town.lanes])
    density = cfg.vehicles_per_km_lane * TOWN_STYLES[town.style].traffic_scale
    count = round(density * full.sum() / 1000.0)
    lengths = np.maximum(full - setback, 0.0)
    names, weights = _type_weights(cfg)
    types = [str(t) for t in rng.choice(names, size=count, p=weights)] if count else []
    drafted = _draw_vehicles(types, False, 0, rng)
    per_lane = rng.choice(len(lengths), size=count, p=lengths / lengths.sum()) if count else []
    kept, lane_ids, s = [], [], []
    for lane in range(len(lengths)):
        group = [drafted[k] for k in np.flatnonzero(np.asarray(per_lane) == lane)]
        while (
            group
            and sum(v.size[1] for v in group) + (len(group) + 1) * _SPAWN_GAP_M > lengths[lane]
        ):
            group.pop()
        free = lengths[lane] - sum(v.size[1] for v in group) - (len(group) + 1) * _SPAWN_GAP_M
        offsets = np.sort(rng.uniform(0.0, max(free, 0.0), len(group)))  # free < 0: no group
        rear = 0.0
        for v, u in zip(group, offsets, strict=True):
            kept.append(v), lane_ids.append(lane), s.append(u + rear + v.size[1] / 2)
            rear += v.size[1] + _SPAWN_GAP_M
    vehicles = [
        Vehicle(first_instance + k, v.type, v.category, v.size, v.rgba, False)
        for k, v in enumerate(kept)
    ]
    return Driving(vehicles, np.array(lane_ids, dtype=int), np.array(s, dtype=float))


def spawn_parked(
    town: Town,
    cfg: TrafficConfig,
    first_instance: int,
    rng: np.random.Generator,
    kept_free: np.ndarray | None = None,
) -> Parked:
    """Parked vehicles on curb and lot spots, none on the ``kept_free`` ones <bool: spots>."""
    free = np.zeros(len(town.parking), dtype=bool) if kept_free is None else kept_free
    usable = [p for p, f in zip(town.parking, free, strict=True) if not f]
    curb = [p for p in usable if p.kind == "curb"]
    lot = [p for p in usable if p.kind == "lot"]
    curb_km = sum(p.length for p in curb) / 1000.0
    n_curb = min(len(curb), round(cfg.parked_per_km_curb * curb_km))
    n_lot = round(cfg.lot_occupancy * len(lot))
    spots = (
        [curb[k] for k in np.sort(rng.choice(len(curb), n_curb, replace=False))] if n_curb else []
    )
    spots += [lot[k] for k in np.sort(rng.choice(len(lot), n_lot, replace=False))] if n_lot else []
    types, used = [], []
    for spot in spots:
        names, weights = _type_weights(cfg, (spot.length, spot.width))
        if names:
            types.append(str(rng.choice(names, p=weights)))
            used.append(spot)
    vehicles = _draw_vehicles(types, True, first_instance, rng)
    xy = np.array([[p.x, p.y] for p in used], dtype=float).reshape(-1, 2)
    half = np.array([[v.size[1] / 2, v.size[0] / 2] for v in vehicles], dtype=float).reshape(-1, 2)
    return Parked(vehicles, xy, np.array([p.yaw for p in used], dtype=float), half)
