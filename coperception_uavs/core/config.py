"""Typed, frozen generation configs, presets, the flight plan and seeds (the YAML and ``--set``
machinery they use is :mod:`coperception_uavs.core.config_io`)."""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from coperception_uavs.core import schema
from coperception_uavs.core.config_io import (
    config_from_dict,
    layered,
    require,
    require_choices,
    to_dict,
)
from coperception_uavs.core.errors import ConfigError


@dataclass(frozen=True)
class TownConfig:
    """Procedural town: square extent (metres) and the ground texture's resolution."""

    extent_m: float = 480.0
    texture_m_per_px: float = 0.1

    def __post_init__(self) -> None:
        require(100.0 <= self.extent_m <= 4000.0, "town.extent_m", "must be in [100, 4000]")
        require(
            0.02 <= self.texture_m_per_px <= 1.0, "town.texture_m_per_px", "must be in [0.02, 1]"
        )
        require(
            self.extent_m / self.texture_m_per_px <= 16384,
            "town.texture_m_per_px",
            "extent_m / texture_m_per_px must be <= 16384 (texture size)",
        )


@dataclass(frozen=True)
class TrafficConfig:
    """Vehicles: driving density per km of lane (times the town style's ``traffic_scale``),
    parked density per km of curb, behaviour, and the signals of the crossings. The defaults
    give the paper's density (>= 12 boxes in view per image) with >= half of the annotated
    boxes moving and <= 35 % of the driving vehicles stopped at any time (docs/benchmark.md,
    "Traffic")."""

    vehicles_per_km_lane: float = 11.0
    parked_per_km_curb: float = 12.0
    lot_occupancy: float = 0.15
    stop_probability: float = 0.02
    speed_mps: tuple[float, float] = (6.0, 12.0)
    type_weights: dict[str, float] = field(
        default_factory=lambda: {"car": 0.7, "van": 0.15, "truck": 0.1, "bus": 0.05}
    )
    #: Signals at crossings where at least ``signal_min_lanes`` lanes arrive (4: all; 6: those
    #: of a road with two lanes per direction): cycle, amber and all-red of each of the two
    #: phases; offsets tuned for green waves at ``green_wave_mps`` (0: every offset zero).
    signal_min_lanes: int = 6
    signal_cycle_s: float = 22.0
    signal_amber_s: float = 3.0
    signal_all_red_s: float = 1.0
    green_wave_mps: float = 8.0

    def __post_init__(self) -> None:
        require(
            0 <= self.vehicles_per_km_lane <= 200,
            "traffic.vehicles_per_km_lane",
            "must be in [0, 200] (200 = one vehicle every 5 m)",
        )
        require(self.parked_per_km_curb >= 0, "traffic.parked_per_km_curb", "must be >= 0")
        require(0 <= self.lot_occupancy <= 1, "traffic.lot_occupancy", "must be in [0, 1]")
        require(0 <= self.stop_probability <= 1, "traffic.stop_probability", "must be in [0, 1]")
        lo, hi = self.speed_mps
        require(
            0 < lo <= hi <= 40,
            "traffic.speed_mps",
            "must be [low, high] with 0 < low <= high <= 40",
        )
        require(self.signal_min_lanes >= 1, "traffic.signal_min_lanes", "must be >= 1")
        require(
            self.signal_amber_s >= 0 and self.signal_all_red_s >= 0,
            "traffic.signal_amber_s",
            "amber and all-red must be >= 0",
        )
        require(
            20.0 <= self.signal_cycle_s <= 240.0
            and self.signal_cycle_s / 2 - self.signal_amber_s - self.signal_all_red_s >= 5.0,
            "traffic.signal_cycle_s",
            "must be in [20, 240] s, leaving each phase >= 5 s of green",
        )
        require(0 <= self.green_wave_mps <= 40, "traffic.green_wave_mps", "must be in [0, 40]")
        require_choices(self.type_weights, tuple(schema.VEHICLE_TYPES), "traffic.type_weights")
        require(
            all(w >= 0 for w in self.type_weights.values()) and sum(self.type_weights.values()) > 0,
            "traffic.type_weights",
            "weights must be >= 0 with a positive sum",
        )


@dataclass(frozen=True)
class SwarmConfig:
    """The UAV swarm: size, formation geometry, flight speed and attitude jitter."""

    num_uavs: int = 5
    spacing_m: float = 40.0
    speed_mps: float = 8.0
    min_separation_m: float = 15.0
    attitude_jitter_deg: float = 1.0
    #: UAVs keep this much room to every solid: no solid within clearance_m horizontally may
    #: reach higher than altitude − clearance_m (no drone flies into or grazes a tower).
    clearance_m: float = 8.0

    def __post_init__(self) -> None:
        require(1 <= self.num_uavs <= 16, "swarm.num_uavs", "must be in [1, 16]")
        require(self.spacing_m > 0, "swarm.spacing_m", "must be > 0")
        require(0 < self.speed_mps <= 30, "swarm.speed_mps", "must be in (0, 30]")
        require(
            0 <= self.min_separation_m < self.spacing_m,
            "swarm.min_separation_m",
            "must be in [0, spacing_m)",
        )
        require(
            0 <= self.attitude_jitter_deg <= 10, "swarm.attitude_jitter_deg", "must be in [0, 10]"
        )
        require(0 <= self.clearance_m <= 50, "swarm.clearance_m", "must be in [0, 50]")


@dataclass(frozen=True)
class RigConfig:
    """Per-UAV camera rig: image size and horizontal field of view (docs/architecture.md,
    "How to add a camera")."""

    width: int = schema.DEFAULT_WIDTH
    height: int = schema.DEFAULT_HEIGHT
    hfov_deg: float = schema.DEFAULT_HFOV_DEG

    def __post_init__(self) -> None:
        require(16 <= self.width <= 4096, "rig.width", "must be in [16, 4096]")
        require(16 <= self.height <= 4096, "rig.height", "must be in [16, 4096]")
        require(10 <= self.hfov_deg <= 150, "rig.hfov_deg", "must be in [10, 150]")


@dataclass(frozen=True)
class RenderConfig:
    """Rendering quality: shadows, anti-aliasing of the RGB pass, JPEG quality."""

    shadows: bool = False
    #: Multisample anti-aliasing of the RGB pass (0 = off: about 40 % faster RGB on llvmpipe).
    msaa_samples: int = 4
    jpeg_quality: int = 92

    def __post_init__(self) -> None:
        require(
            self.msaa_samples in (0, 1, 2, 4, 8),
            "render.msaa_samples",
            "must be one of 0, 1, 2, 4, 8",
        )
        require(50 <= self.jpeg_quality <= 100, "render.jpeg_quality", "must be in [50, 100]")


@dataclass(frozen=True)
class AppearanceConfig:
    """Look of a flight: light, sky and weather preset, facades, roof furniture, road wear.

    Presets change no geometry (semantic, instance and depth images stay the same); the sun
    ranges, when given as ``[low, high]``, replace the preset's.
    """

    preset: str = "random"
    facades: bool = True  # window grids and floor bands on building walls (textures)
    roof_furniture: bool = True  # parapets and plant rooms, inside each building's box
    road_wear: float = 1.0  # strength of asphalt patches and worn lane markings (0 = none)
    sun_elevation_deg: tuple[float, ...] = ()
    sun_azimuth_deg: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        require_choices((self.preset,), schema.APPEARANCE_PRESETS, "appearance.preset")
        require(0.0 <= self.road_wear <= 2.0, "appearance.road_wear", "must be in [0, 2]")
        for key, values, lo, hi in (
            ("sun_elevation_deg", self.sun_elevation_deg, 1.0, 90.0),
            ("sun_azimuth_deg", self.sun_azimuth_deg, -360.0, 360.0),
        ):
            require(
                len(values) in (0, 2)
                and all(lo <= v <= hi for v in values)
                and (not values or values[0] <= values[1]),
                f"appearance.{key}",
                f"must be empty or [low, high] with {lo:g} <= low <= high <= {hi:g}",
            )


@dataclass(frozen=True)
class AnnotationConfig:
    """3D/2D annotation and BEV map settings."""

    range_m: float = 210.0  # covers the default detection grid's reach (200.5 m)
    min_visible_pixels: int = 1
    bev_range_m: float = 96.0
    bev_m_per_cell: float = 0.25

    def __post_init__(self) -> None:
        require(self.range_m > 0, "annotation.range_m", "must be > 0")
        require(self.min_visible_pixels >= 1, "annotation.min_visible_pixels", "must be >= 1")
        require(self.bev_range_m > 0, "annotation.bev_range_m", "must be > 0")
        require(
            0 < self.bev_m_per_cell <= self.bev_range_m,
            "annotation.bev_m_per_cell",
            "must be in (0, bev_range_m]",
        )
        require(
            self.bev_range_m / self.bev_m_per_cell <= 4096,
            "annotation.bev_m_per_cell",
            "bev_range_m / bev_m_per_cell must be <= 4096 (BEV map size)",
        )


#: A dataset version: a folder name that is the same on every file system.
_VERSION_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,99}")


@dataclass(frozen=True)
class DatasetConfig:
    """Which flights make the dataset and how they are sampled.

    Flights enumerate towns × altitudes × (``discipline_per_cell`` discipline flights then
    ``dynamic_per_cell`` dynamic flights), in that order, truncated to ``max_flights`` (0 = all).
    """

    version: str = "v1.0-trainval"
    towns: tuple[str, ...] = schema.TOWN_STYLES
    altitudes_m: tuple[float, ...] = (40.0, 60.0, 80.0)
    shapes: tuple[str, ...] = schema.FORMATION_SHAPES
    discipline_per_cell: int = 1
    dynamic_per_cell: int = 1
    max_flights: int = 0
    samples_per_flight: int = 10
    sample_interval_s: float = 0.5
    #: Unannotated frames between two keyframes (nuScenes sweeps: is_key_frame = false).
    sweeps_per_sample: int = 0
    split_fractions: tuple[float, float, float] = (0.7, 0.15, 0.15)

    def __post_init__(self) -> None:
        require(
            _VERSION_NAME.fullmatch(self.version) is not None,
            "dataset.version",
            "must be a plain folder name: up to 100 letters, digits, '.', '_' or '-', "
            "not starting with '.' or '-'",
        )
        require_choices(self.towns, schema.TOWN_STYLES, "dataset.towns")
        require_choices(self.shapes, schema.FORMATION_SHAPES, "dataset.shapes")
        require(len(self.altitudes_m) > 0, "dataset.altitudes_m", "must not be empty")
        require(
            all(10 <= a <= 300 for a in self.altitudes_m),
            "dataset.altitudes_m",
            "must be in [10, 300] m",
        )
        require(
            0 <= self.discipline_per_cell <= 10000,
            "dataset.discipline_per_cell",
            "must be in [0, 10000]",
        )
        require(
            0 <= self.dynamic_per_cell <= 10000, "dataset.dynamic_per_cell", "must be in [0, 10000]"
        )
        cells = len(self.towns) * len(self.altitudes_m)
        require(
            cells * (self.discipline_per_cell + self.dynamic_per_cell) <= 1_000_000,
            "dataset.discipline_per_cell",
            "the flight plan (towns × altitudes × flights per cell) must hold <= 1000000 flights",
        )
        require(
            self.discipline_per_cell + self.dynamic_per_cell > 0,
            "dataset.dynamic_per_cell",
            "discipline_per_cell + dynamic_per_cell must be > 0",
        )
        require(self.max_flights >= 0, "dataset.max_flights", "must be >= 0 (0 = all)")
        require(
            1 <= self.samples_per_flight <= 10000,
            "dataset.samples_per_flight",
            "must be in [1, 10000]",
        )
        require(
            0.05 <= self.sample_interval_s <= 60,
            "dataset.sample_interval_s",
            "must be in [0.05, 60]",
        )
        require(
            0 <= self.sweeps_per_sample <= 99, "dataset.sweeps_per_sample", "must be in [0, 99]"
        )
        require(
            len(self.split_fractions) == 3
            and all(f >= 0 for f in self.split_fractions)
            and abs(sum(self.split_fractions) - 1) < 1e-6,
            "dataset.split_fractions",
            "must be three non-negative fractions (train, val, test) summing to 1",
        )


@dataclass(frozen=True)
class GenerationConfig:
    """Everything that determines a generated dataset (with the seed)."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    town: TownConfig = field(default_factory=TownConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    swarm: SwarmConfig = field(default_factory=SwarmConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    annotation: AnnotationConfig = field(default_factory=AnnotationConfig)


# --------------------------------------------------------------------------- presets
PRESETS: dict[str, dict[str, Any]] = {
    # 3 flights (discipline + dynamic, two towns) × 4 samples: about a minute on 2 cores.
    "tiny": {
        "dataset": {
            "version": "v1.0-tiny",
            "towns": ["downtown", "suburb"],
            "altitudes_m": [40.0],
            "max_flights": 3,
            "samples_per_flight": 4,
        },
        "town": {"extent_m": 400.0},
    },
    # 3 towns × 2 formations × 3 altitudes, 10 samples each (180 samples, 4,500 images).
    "small": {"dataset": {"version": "v1.0-small", "samples_per_flight": 10}},
    # CoPerception-UAVs-like: 144 flights, discipline:dynamic 15:1, 37 samples at 4 s = 5,328
    # samples = 133,200 images.
    "paper": {
        "dataset": {
            "version": "v1.0-trainval",
            "discipline_per_cell": 15,
            "dynamic_per_cell": 1,
            "samples_per_flight": 37,
            "sample_interval_s": 4.0,
        },
        "town": {"extent_m": 800.0, "texture_m_per_px": 0.1},
    },
    # CoPerception-UAVs+-like: the paper preset flown by 10 UAVs (5,328 samples = 266,400 images).
    "swarm10": {
        "dataset": {
            "version": "v1.0-swarm10",
            "discipline_per_cell": 15,
            "dynamic_per_cell": 1,
            "samples_per_flight": 37,
            "sample_interval_s": 4.0,
        },
        "town": {"extent_m": 800.0, "texture_m_per_px": 0.1},
        "swarm": {"num_uavs": 10},
    },
}


def preset(name: str) -> GenerationConfig:
    if name not in PRESETS:
        raise ConfigError("preset", f"unknown preset {name!r}; allowed: {', '.join(PRESETS)}")
    return from_dict(PRESETS[name])


# --------------------------------------------------------------------------- dict / YAML I/O
def from_dict(data: Mapping[str, Any] | None) -> GenerationConfig:
    """Config from a (partial) nested dict; missing keys take their defaults."""
    return config_from_dict(GenerationConfig, data)


def save_yaml(cfg: GenerationConfig, path: str | Path) -> None:
    from coperception_uavs.core.io import write_text

    write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))


def resolve(
    preset_name: str | None = None,
    config_path: str | Path | None = None,
    overrides: Iterable[str] = (),
) -> GenerationConfig:
    """Preset (default ``tiny``), then the YAML file, then ``--set`` overrides, in that order."""
    if preset_name is not None and preset_name not in PRESETS:
        raise ConfigError(
            "--preset", f"unknown preset {preset_name!r}; allowed: {', '.join(PRESETS)}"
        )
    base = {} if config_path is not None and preset_name is None else PRESETS[preset_name or "tiny"]
    return from_dict(layered(base, config_path, overrides))


# --------------------------------------------------------------------------- flight plan and seeds
@dataclass(frozen=True)
class FlightSpec:
    """One flight of the dataset: its global index fixes its seed, tokens and file names."""

    index: int
    town: str
    altitude_m: float
    formation: str  # "discipline" | "dynamic"
    shape: str  # a FORMATION_SHAPES name, or "none" for dynamic flights

    @property
    def name(self) -> str:
        return f"flight-{self.index:04d}"


def flight_plan(cfg: GenerationConfig) -> list[FlightSpec]:
    """All flights of the dataset, in their global order (see :class:`DatasetConfig`)."""
    ds = cfg.dataset
    flights: list[FlightSpec] = []
    n_discipline = 0
    for town in ds.towns:
        for altitude in ds.altitudes_m:
            kinds = ["discipline"] * ds.discipline_per_cell + ["dynamic"] * ds.dynamic_per_cell
            for kind in kinds:
                if kind == "discipline":
                    shape = ds.shapes[n_discipline % len(ds.shapes)]
                    n_discipline += 1
                else:
                    shape = "none"
                flights.append(FlightSpec(len(flights), town, float(altitude), kind, shape))
    return flights[: ds.max_flights] if ds.max_flights else flights


#: spawn_key roots keeping the town and flight random streams apart.
_TOWN_STREAM, _FLIGHT_STREAM = 0, 1


def town_seed_sequence(seed: int, town: str) -> np.random.SeedSequence:
    """Seed of a town: every flight over the same style shares one town (one nuScenes map)."""
    return np.random.SeedSequence(seed, spawn_key=(_TOWN_STREAM, schema.TOWN_STYLES.index(town)))


def flight_seed_sequence(seed: int, flight_index: int) -> np.random.SeedSequence:
    """Seed of a flight, independent of how many flights or shards there are."""
    return np.random.SeedSequence(seed, spawn_key=(_FLIGHT_STREAM, flight_index))
