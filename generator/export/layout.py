"""Where a generated dataset keeps its files, and its timestamps: names shared by the writers.

Every path is relative to DATAROOT unless stated; see docs/dataset_format.md.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path

from coperception_uavs.core import schema
from coperception_uavs.core.config import FlightSpec, GenerationConfig

#: Flights start one hour apart from this epoch (µs), so timestamps never collide.
EPOCH_US = int(datetime(2026, 1, 1, tzinfo=timezone.utc).timestamp() * 1_000_000)
FLIGHT_SPACING_US = 3_600 * 1_000_000
WORK_DIR = ".cpuav"
#: Resolution of the town-wide rasters under maps/.
MAP_M_PER_PX = 0.5


def sample_timestamp(cfg: GenerationConfig, flight_index: int, sample_index: int) -> int:
    start = EPOCH_US + flight_index * FLIGHT_SPACING_US
    return start + round(sample_index * cfg.dataset.sample_interval_s * 1_000_000)


def sweep_timestamp(cfg: GenerationConfig, flight_index: int, sample_index: int, sweep: int) -> int:
    """Sweep ``sweep`` (1 .. sweeps_per_sample) after keyframe ``sample_index``: the sweeps
    split the sample interval evenly."""
    fraction = sample_index + sweep / (cfg.dataset.sweeps_per_sample + 1)
    start = EPOCH_US + flight_index * FLIGHT_SPACING_US
    return start + round(fraction * cfg.dataset.sample_interval_s * 1_000_000)


def channels(num_uavs: int) -> list[str]:
    """All camera channels of the swarm, UAV-major."""
    return [schema.channel_name(d, k) for k in range(num_uavs) for d in schema.DIRECTIONS]


def image_stem(spec: FlightSpec, channel: str, timestamp: int) -> str:
    return f"{spec.name}__{channel}__{timestamp}"


def image_filename(spec: FlightSpec, channel: str, timestamp: int) -> str:
    """Path of the RGB image relative to DATAROOT; sidecars replace ``.jpg`` by ``_seg.png``..."""
    return f"samples/{channel}/{image_stem(spec, channel, timestamp)}.jpg"


def sweep_filename(spec: FlightSpec, channel: str, timestamp: int) -> str:
    """Path of a sweep's RGB image (no sidecars: sweeps carry no ground truth)."""
    return f"sweeps/{channel}/{image_stem(spec, channel, timestamp)}.jpg"


def sidecar_filename(image: str, kind: str) -> str:
    """``kind`` is ``seg``, ``inst`` or ``depth``."""
    return image[: -len(".jpg")] + f"_{kind}.png"


def bev_filename(spec: FlightSpec, uav: int, timestamp: int) -> str:
    channel = schema.bev_channel(uav)
    return f"bev/{channel}/{image_stem(spec, channel, timestamp)}.png"


def map_filename(town: str) -> str:
    return f"maps/{town}.png"


def fragment_path(dataroot: Path, spec: FlightSpec) -> Path:
    return Path(dataroot) / WORK_DIR / "flights" / f"{spec.name}.json"
