"""The look of a flight, as pure description: light, sky and weather, vehicle paint and bodies,
building facades and roof furniture (numpy + explicit generators, no mujoco).

Light and weather come from an appearance preset (:data:`PRESETS`), sampled per flight; they change
no geometry, so two presets give the same semantic, instance and depth images. Geometry that
belongs to the look — roof furniture, vehicle body types — comes from streams of the town's and
the flight's seeds that no preset touches. :mod:`generator.render.world` realises all of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import schema
from coperception_uavs.core.config import AppearanceConfig
from generator.scene.styles import TOWN_STYLES
from generator.scene.town import Solid, Town
from generator.scene.vehicles import BODY_TYPES, Vehicle, draw_bodies

RGB = tuple[float, float, float]
Range = tuple[float, float]


# --------------------------------------------------------------------------- light and weather
@dataclass(frozen=True)
class Lighting:
    """Sun, ambient light, sky and fog of one flight (colours in [0, 1]; fog_end_m 0 = no fog)."""

    sun_direction: tuple[float, float, float]  # unit vector the light travels along (z < 0)
    sun_rgb: RGB
    ambient_rgb: RGB
    headlight_rgb: RGB  # the camera's own diffuse light
    sky_top_rgb: RGB
    sky_horizon_rgb: RGB
    fog_rgb: RGB
    fog_start_m: float
    fog_end_m: float
    haze: float  # fraction of the sky blended towards the horizon colour


@dataclass(frozen=True)
class WeatherPreset:
    """Ranges a preset samples from: sun angles (degrees), light levels (grey scale factors of
    the colours), fog distances (metres; end 0 = no fog)."""

    elevation_deg: Range
    azimuth_deg: Range
    sun_rgb: RGB
    sun_level: Range
    ambient_rgb: RGB
    ambient_level: Range
    headlight: Range
    sky_top_rgb: RGB
    sky_horizon_rgb: RGB
    fog_rgb: RGB
    fog_start_m: Range
    fog_end_m: Range
    haze: float = 0.3
    tint: float = 0.03  # a flight's colour cast of sky and fog: up to ± this per channel


PRESETS: dict[str, WeatherPreset] = {
    # The single daylight of earlier versions (no draw changes it).
    "plain": WeatherPreset(
        (66.7, 66.7),
        (35.5, 35.5),
        (0.62, 0.6, 0.56),
        (1.0, 1.0),
        (0.42, 0.42, 0.44),
        (1.0, 1.0),
        (0.22, 0.22),
        (0.52, 0.68, 0.88),
        (0.88, 0.9, 0.93),
        (0.8, 0.8, 0.8),
        (0.0, 0.0),
        (0.0, 0.0),
        tint=0.0,
    ),
    "clear": WeatherPreset(
        (35.0, 72.0),
        (0.0, 360.0),
        (1.0, 0.97, 0.9),
        (0.7, 0.82),
        (0.9, 0.93, 1.0),
        (0.3, 0.38),
        (0.12, 0.18),
        (0.36, 0.56, 0.86),
        (0.8, 0.87, 0.95),
        (0.78, 0.84, 0.92),
        (250.0, 400.0),
        (2200.0, 3200.0),
    ),
    "overcast": WeatherPreset(
        (45.0, 80.0),
        (0.0, 360.0),
        (0.95, 0.96, 1.0),
        (0.06, 0.12),
        (0.9, 0.93, 0.98),
        (0.6, 0.7),
        (0.22, 0.28),
        (0.62, 0.64, 0.67),
        (0.78, 0.79, 0.8),
        (0.72, 0.73, 0.75),
        (30.0, 60.0),
        (500.0, 800.0),
        0.6,
    ),
    "hazy": WeatherPreset(
        (25.0, 55.0),
        (0.0, 360.0),
        (1.0, 0.95, 0.85),
        (0.45, 0.56),
        (1.0, 0.97, 0.92),
        (0.45, 0.52),
        (0.16, 0.22),
        (0.66, 0.74, 0.82),
        (0.86, 0.86, 0.84),
        (0.84, 0.83, 0.79),
        (5.0, 15.0),
        (170.0, 280.0),
        0.8,
    ),
    "dusk": WeatherPreset(
        (4.0, 14.0),
        (0.0, 360.0),
        (1.0, 0.62, 0.36),
        (0.6, 0.75),
        (0.72, 0.75, 1.0),
        (0.26, 0.32),
        (0.1, 0.14),
        (0.22, 0.28, 0.5),
        (0.95, 0.62, 0.42),
        (0.55, 0.47, 0.48),
        (80.0, 150.0),
        (1000.0, 1600.0),
        0.6,
    ),
}
#: The presets ``random`` draws from, uniformly.
WEATHER: tuple[str, ...] = ("clear", "overcast", "hazy", "dusk")


def sample_lighting(cfg: AppearanceConfig, rng: np.random.Generator) -> tuple[str, Lighting]:
    """(preset name, lighting) of one flight: the preset's ranges, or the config's sun ranges."""
    name = WEATHER[int(rng.integers(len(WEATHER)))] if cfg.preset == "random" else cfg.preset
    p = PRESETS[name]
    elevation = np.radians(rng.uniform(*(cfg.sun_elevation_deg or p.elevation_deg)))
    azimuth = np.radians(rng.uniform(*(cfg.sun_azimuth_deg or p.azimuth_deg)))
    towards_sun = np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    )
    sun, ambient, head = (rng.uniform(*r) for r in (p.sun_level, p.ambient_level, p.headlight))
    fog_start, fog_end = rng.uniform(*p.fog_start_m), rng.uniform(*p.fog_end_m)
    tint = 1.0 + rng.uniform(-p.tint, p.tint, 3)

    def scaled(rgb: RGB, k: float | np.ndarray) -> RGB:
        c = np.clip(np.asarray(rgb) * k, 0.0, 1.0)
        return (float(c[0]), float(c[1]), float(c[2]))

    return name, Lighting(
        sun_direction=tuple(float(v) for v in -towards_sun),
        sun_rgb=scaled(p.sun_rgb, sun),
        ambient_rgb=scaled(p.ambient_rgb, ambient),
        headlight_rgb=scaled((1.0, 1.0, 1.0), head),
        sky_top_rgb=scaled(p.sky_top_rgb, tint),
        sky_horizon_rgb=scaled(p.sky_horizon_rgb, tint),
        fog_rgb=scaled(p.fog_rgb, tint),
        fog_start_m=float(fog_start),
        fog_end_m=float(fog_end),
        haze=p.haze,
    )


# --------------------------------------------------------------------------- vehicle paint
#: Paint colours and their shares per vehicle type: mostly white, black, grey and silver.
PAINTS: dict[str, tuple[tuple[RGB, float], ...]] = {
    "car": (
        ((0.93, 0.93, 0.92), 0.26),
        ((0.06, 0.06, 0.07), 0.2),
        ((0.38, 0.39, 0.41), 0.17),
        ((0.68, 0.69, 0.71), 0.13),
        ((0.12, 0.2, 0.45), 0.09),
        ((0.6, 0.07, 0.07), 0.08),
        ((0.55, 0.45, 0.33), 0.03),
        ((0.12, 0.3, 0.18), 0.02),
        ((0.92, 0.68, 0.1), 0.02),
    ),
    "van": (
        ((0.95, 0.95, 0.95), 0.55),
        ((0.68, 0.69, 0.71), 0.15),
        ((0.1, 0.1, 0.11), 0.1),
        ((0.12, 0.2, 0.45), 0.1),
        ((0.6, 0.07, 0.07), 0.1),
    ),
    "truck": (
        ((0.95, 0.95, 0.95), 0.45),
        ((0.7, 0.12, 0.1), 0.15),
        ((0.12, 0.25, 0.55), 0.15),
        ((0.38, 0.39, 0.41), 0.1),
        ((0.9, 0.45, 0.08), 0.1),
        ((0.2, 0.4, 0.2), 0.05),
    ),
    "bus": (
        ((0.95, 0.78, 0.1), 0.3),
        ((0.92, 0.92, 0.92), 0.3),
        ((0.7, 0.1, 0.1), 0.2),
        ((0.1, 0.3, 0.6), 0.2),
    ),
    "cargo": (
        ((0.94, 0.94, 0.93), 0.6),
        ((0.7, 0.71, 0.72), 0.25),
        ((0.15, 0.3, 0.6), 0.08),
        ((0.75, 0.2, 0.12), 0.07),
    ),
}


def _draw_paint(palette: tuple[tuple[RGB, float], ...], rng: np.random.Generator) -> RGB:
    shares = np.array([share for _, share in palette])
    rgb = np.asarray(palette[int(rng.choice(len(palette), p=shares / shares.sum()))][0])
    c = np.clip(rgb * (1.0 + rng.uniform(-0.05, 0.05)) + rng.uniform(-0.015, 0.015, 3), 0.0, 1.0)
    return (float(c[0]), float(c[1]), float(c[2]))


def draw_paints(
    vehicles: tuple[Vehicle, ...], rng: np.random.Generator
) -> tuple[tuple[RGB, RGB], ...]:
    """(body colour, cargo colour) per vehicle, from :data:`PAINTS`."""
    return tuple(
        (_draw_paint(PAINTS[v.type], rng), _draw_paint(PAINTS["cargo"], rng)) for v in vehicles
    )


# --------------------------------------------------------------------------- buildings
@dataclass(frozen=True)
class Facade:
    """A facade kind: one bay × one floor of wall (metres) with a window and a floor band, in
    fractions of the tile; the wall is white (the building's colour tints it)."""

    bay_m: float
    floor_m: float
    window_w: float  # window width / bay
    window_h: float  # window height / floor
    sill: float  # window bottom above the floor / floor
    band: float  # floor band height / floor (at the bottom of each floor)
    glass_rgb: tuple[int, int, int]
    ribs: int = 0  # vertical cladding ribs per bay (industrial sheds)


FACADES: dict[str, Facade] = {
    "curtain": Facade(1.6, 3.8, 0.9, 0.78, 0.14, 0.14, (70, 92, 112)),
    "office": Facade(3.0, 3.6, 0.64, 0.5, 0.3, 0.16, (46, 56, 70)),
    "residential": Facade(3.2, 3.0, 0.42, 0.44, 0.32, 0.1, (52, 60, 72)),
    "industrial": Facade(2.4, 6.0, 0.8, 0.14, 0.78, 0.06, (60, 70, 82), ribs=6),
}


def facade_tile(facade: Facade, px: int = 32) -> np.ndarray:
    """The texture of one bay × floor <uint8: px, px, 3> (row 0 = top of the floor)."""
    v = (np.arange(px) + 0.5) / px  # 0 at the top of the floor
    u = (np.arange(px) + 0.5) / px
    tile = np.full((px, px, 3), 236, dtype=np.int16)
    if facade.ribs:
        tile -= (18 * (np.floor(u * facade.ribs * 2) % 2)).astype(np.int16)[None, :, None]
    height_up = 1.0 - v  # height above the floor / floor
    rows = (height_up >= facade.sill) & (height_up < facade.sill + facade.window_h)
    cols = np.abs(u - 0.5) < facade.window_w / 2
    glass = np.asarray(facade.glass_rgb, dtype=np.int16)
    sheen = (30 * (1.0 - (height_up - facade.sill) / facade.window_h)).astype(np.int16)
    window = glass[None, None, :] + sheen[:, None, None]  # lighter towards the window head
    tile = np.where((rows[:, None] & cols[None, :])[..., None], window, tile)
    tile[height_up < facade.band] = (tile[height_up < facade.band] * 0.78).astype(np.int16)
    return np.clip(tile, 0, 255).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class Part:
    """One geom that realises part of a solid: a box (global centre, half sizes, yaw) with its
    colour and, if any, its facade kind."""

    center: np.ndarray  # <float: 3>
    half_size: np.ndarray  # <float: 3>
    yaw: float
    rgba: tuple[float, float, float, float]
    facade: str | None


@dataclass(frozen=True, eq=False)
class TownLook:
    """Per solid of the town: the parts it is built from (``None``: the solid as it is)."""

    parts: tuple[tuple[Part, ...] | None, ...]


PARAPET_M = 0.9
_PLANT_MIN_ROOF_M = 12.0
_PLANT_HEIGHT_M = (2.4, 3.6)


def town_look(town: Town, cfg: AppearanceConfig, rng: np.random.Generator) -> TownLook:
    """Facades and roofs of the town's buildings; every part stays inside its building's box, so
    heights, footprints and the town's rasters are those of the plain solids."""
    style = TOWN_STYLES[town.style]
    out: list[tuple[Part, ...] | None] = []
    for solid in town.solids:
        if solid.semantic != schema.SEM["building"] or solid.shape != "box":
            out.append(None)
            continue
        tower = solid.top > style.height_m[1] + 1e-6 and solid.top > style.mid_height_m[1] + 1e-6
        kinds = style.tower_facades if tower else style.facades
        # The same draws whatever the flags: switching facades off moves no roof.
        facade = kinds[int(rng.integers(len(kinds)))]
        roof = style.roof_rgb[int(rng.integers(len(style.roof_rgb)))]
        plants = _plant_rooms(solid, style.plant_room_prob, rng)
        out.append(
            _building_parts(
                solid,
                facade if cfg.facades else None,
                roof,
                plants if cfg.roof_furniture else [],
                cfg.roof_furniture,
            )
        )
    return TownLook(tuple(out))


def _plant_rooms(solid: Solid, prob: float, rng: np.random.Generator) -> list[np.ndarray]:
    """Plant rooms on a roof: [x, y (local, metres), half x, half y, height] each."""
    hx, hy, hz = solid.half_size
    if min(hx, hy) * 2 < _PLANT_MIN_ROOF_M or rng.random() >= prob or 2 * hz < 8.0:
        return []
    rooms = []
    for _ in range(1 + int(rng.random() < 0.4)):
        half = np.array([hx, hy]) * rng.uniform(0.12, 0.3, 2)
        xy = rng.uniform(-1.0, 1.0, 2) * (np.array([hx, hy]) - half - 1.0)
        rooms.append(np.array([*xy, *half, rng.uniform(*_PLANT_HEIGHT_M)]))
    return rooms


def _building_parts(
    solid: Solid, facade: str | None, roof: RGB, plants: list[np.ndarray], parapet: bool
) -> tuple[Part, ...]:
    """Walls up to the roof, a parapet slab in the roof colour, plant rooms up to the top."""
    hx, hy, hz = (float(v) for v in solid.half_size)
    top, yaw = solid.top, float(solid.yaw)
    c, s = np.cos(yaw), np.sin(yaw)
    tallest = max((float(p[4]) for p in plants), default=0.0)
    roof_z = top - max(tallest, PARAPET_M) if parapet else top

    def part(x: float, y: float, hxy: tuple[float, float], z0: float, z1: float, rgba, kind=None):
        centre = solid.center[:2] + np.array([c * x - s * y, s * x + c * y])
        return Part(
            np.array([*centre, (z0 + z1) / 2]), np.array([*hxy, (z1 - z0) / 2]), yaw, rgba, kind
        )

    walls = part(0.0, 0.0, (hx, hy), 0.0, roof_z, solid.rgba, facade)
    if not parapet:
        return (walls,)
    roof_rgba = (*roof, 1.0)
    out = [walls, part(0.0, 0.0, (hx, hy), roof_z, roof_z + PARAPET_M, roof_rgba)]
    grey = (0.72, 0.72, 0.7, 1.0)
    out += [part(p[0], p[1], (p[2], p[3]), roof_z + PARAPET_M, roof_z + p[4], grey) for p in plants]
    return tuple(out)


# --------------------------------------------------------------------------- a flight's look
@dataclass(frozen=True, eq=False)
class FlightLook:
    """Everything :func:`generator.render.world.build_world` needs besides the geometry."""

    preset: str
    lighting: Lighting
    town: TownLook
    bodies: tuple[str, ...]  # per vehicle, a body type of vehicles.BODY_TYPES
    paints: tuple[tuple[RGB, RGB], ...]  # per vehicle (body, cargo)


def flight_look(
    cfg: AppearanceConfig,
    town: TownLook,
    vehicles: tuple[Vehicle, ...],
    bodies_rng: np.random.Generator,
    look_rng: np.random.Generator,
) -> FlightLook:
    """A flight's look: bodies from ``bodies_rng`` (geometry: no preset touches it), light from
    ``look_rng`` and paint from its child (spawning draws nothing: the same paint under every
    preset, whatever the preset draws)."""
    (paint_rng,) = look_rng.spawn(1)
    preset, lighting = sample_lighting(cfg, look_rng)
    return FlightLook(
        preset, lighting, town, draw_bodies(vehicles, bodies_rng), draw_paints(vehicles, paint_rng)
    )


def plain_look(town: Town, vehicles: tuple[Vehicle, ...]) -> FlightLook:
    """The look of earlier versions, with no draw: the plain daylight, flat solids, each
    vehicle's own colour and the first body type of its kind."""
    # The plain preset's ranges are single values: any generator gives the same lighting.
    _, lighting = sample_lighting(AppearanceConfig(preset="plain"), np.random.default_rng(0))
    return FlightLook(
        "plain",
        lighting,
        TownLook((None,) * len(town.solids)),
        tuple(next(iter(BODY_TYPES[v.type])) for v in vehicles),
        tuple((v.rgba[:3], PAINTS["cargo"][0][0]) for v in vehicles),
    )
