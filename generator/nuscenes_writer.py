"""nuScenes tables, extension tables, splits and file names of a generated dataset.

Per flight, :func:`flight_records` turns a :class:`FlightCapture` into the records of every
per-flight table (a *fragment*, saved as JSON: the unit of resume, shards and merge).
:func:`write_tables` streams the fragments, in flight order, into the final tables, which are
written last and atomically. Every token is a deterministic digest (:mod:`coperception_uavs.tokens`).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from coperception_uavs import config, schema
from coperception_uavs.config import FlightSpec, GenerationConfig
from coperception_uavs.io import atomic_path, write_json
from coperception_uavs.tokens import make_token
from generator.annotate import CameraBox
from generator.rig import Camera

#: Table names of nuScenes, in the devkit's loading order.
NUSCENES_TABLES: tuple[str, ...] = (
    "category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose",
    "log", "scene", "sample", "sample_data", "sample_annotation", "map",
)  # fmt: skip
#: Per-flight tables (records come from fragments); the rest derive from the config alone.
FLIGHT_TABLES: tuple[str, ...] = (
    "instance", "calibrated_sensor", "ego_pose", "log", "scene", "sample", "sample_data",
    "sample_annotation", "image_annotations", "bev_map",
)  # fmt: skip

#: Flights start one hour apart from this epoch (µs), so timestamps never collide.
EPOCH_US = int(datetime(2026, 1, 1, tzinfo=timezone.utc).timestamp() * 1_000_000)
FLIGHT_SPACING_US = 3_600 * 1_000_000
WORK_DIR = ".cpuav"


# --------------------------------------------------------------------------- captures
@dataclass(frozen=True)
class VehicleAnnotation:
    """One annotated vehicle at one sample (global frame)."""

    instance: int
    category: str
    attribute: str
    translation: tuple[float, float, float]
    size: tuple[float, float, float]  # [w, l, h]
    rotation: tuple[float, float, float, float]
    visibility: str  # schema.VISIBILITY_BINS token


@dataclass(frozen=True)
class SampleCapture:
    """What the pipeline knows of one keyframe of a flight."""

    index: int
    uav_translations: np.ndarray  # <float: N, 3> body -> global
    uav_rotations: np.ndarray  # <float: N, 4>
    bev_translations: np.ndarray  # <float: N, 3> BEV frame -> global
    bev_rotations: np.ndarray  # <float: N, 4>
    annotations: tuple[VehicleAnnotation, ...]
    camera_boxes: dict[str, tuple[CameraBox, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class FlightCapture:
    spec: FlightSpec
    samples: tuple[SampleCapture, ...]


# --------------------------------------------------------------------------- names
def sample_timestamp(cfg: GenerationConfig, flight_index: int, sample_index: int) -> int:
    start = EPOCH_US + flight_index * FLIGHT_SPACING_US
    return start + round(sample_index * cfg.dataset.sample_interval_s * 1_000_000)


def channels(num_uavs: int) -> list[str]:
    """All camera channels of the swarm, UAV-major."""
    return [schema.channel_name(d, k) for k in range(num_uavs) for d in schema.DIRECTIONS]


def image_stem(spec: FlightSpec, channel: str, timestamp: int) -> str:
    return f"{spec.name}__{channel}__{timestamp}"


def image_filename(spec: FlightSpec, channel: str, timestamp: int) -> str:
    """Path of the RGB image relative to DATAROOT; sidecars replace ``.jpg`` by ``_seg.png``..."""
    return f"samples/{channel}/{image_stem(spec, channel, timestamp)}.jpg"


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


# --------------------------------------------------------------------------- per-flight records
def _floats(values: Iterable[float]) -> list[float]:
    """Plain floats rounded to 1e-9 so JSON is compact and byte-stable."""
    return [round(float(v), 9) + 0.0 for v in values]


def _chain(records: list[dict[str, Any]]) -> None:
    for prev, nxt in zip(records, records[1:], strict=False):
        prev["next"], nxt["prev"] = nxt["token"], prev["token"]


def flight_records(
    cfg: GenerationConfig, seed: int, capture: FlightCapture, rig: Sequence[Camera]
) -> dict[str, list[dict[str, Any]]]:
    """Records of every per-flight table (:data:`FLIGHT_TABLES`) for one flight."""
    spec, f = capture.spec, capture.spec.index
    num_uavs = cfg.swarm.num_uavs
    log_token = make_token(seed, "log", f)
    scene_token = make_token(seed, "scene", f)
    out: dict[str, list[dict[str, Any]]] = {t: [] for t in FLIGHT_TABLES}
    start = sample_timestamp(cfg, f, 0)
    out["log"].append({
        "token": log_token,
        "logfile": spec.name,
        "vehicle": f"uav-swarm-{num_uavs}",
        "date_captured": datetime.fromtimestamp(start / 1e6, tz=timezone.utc).strftime("%Y-%m-%d"),
        "location": spec.town,
    })  # fmt: skip
    calib = _calibrated_sensors(seed, f, num_uavs, rig)
    out["calibrated_sensor"] = list(calib.values())
    samples = [
        {"token": make_token(seed, "sample", f, s.index), "timestamp": sample_timestamp(cfg, f, s.index),
         "prev": "", "next": "", "scene_token": scene_token}
        for s in capture.samples
    ]  # fmt: skip
    _chain(samples)
    out["sample"] = samples
    out["scene"].append({
        "token": scene_token,
        "log_token": log_token,
        "nbr_samples": len(samples),
        "first_sample_token": samples[0]["token"],
        "last_sample_token": samples[-1]["token"],
        "name": spec.name,
        "description": f"town={spec.town} formation={spec.formation} shape={spec.shape} "
        f"altitude={spec.altitude_m:g}",
    })  # fmt: skip
    _sample_data_records(cfg, seed, capture, calib, samples, out)
    _annotation_records(seed, capture, samples, out)
    _bev_records(cfg, seed, capture, samples, out)
    return out


def _calibrated_sensors(seed: int, f: int, num_uavs: int, rig: Sequence[Camera]) -> dict[str, dict]:
    calib = {}
    for k in range(num_uavs):
        for cam in rig:
            channel = schema.channel_name(cam.direction, k)
            calib[channel] = {
                "token": make_token(seed, "calibrated_sensor", f, channel),
                "sensor_token": make_token(seed, "sensor", channel),
                "translation": _floats(cam.translation),
                "rotation": _floats(cam.quaternion),
                "camera_intrinsic": [_floats(row) for row in cam.intrinsic],
            }
    return calib


def _sample_data_records(cfg, seed, capture, calib, samples, out) -> None:
    spec, f = capture.spec, capture.spec.index
    by_channel: dict[str, list[dict]] = {c: [] for c in calib}
    for s, sample in zip(capture.samples, samples, strict=True):
        ts = sample["timestamp"]
        for channel, cal in calib.items():
            _, k = schema.parse_channel(channel)
            ego = {
                "token": make_token(seed, "ego_pose", f, s.index, channel),
                "timestamp": ts,
                "rotation": _floats(s.uav_rotations[k]),
                "translation": _floats(s.uav_translations[k]),
            }
            out["ego_pose"].append(ego)
            by_channel[channel].append({
                "token": make_token(seed, "sample_data", f, s.index, channel),
                "sample_token": sample["token"],
                "ego_pose_token": ego["token"],
                "calibrated_sensor_token": cal["token"],
                "timestamp": ts,
                "fileformat": "jpg",
                "is_key_frame": True,
                "height": cfg.rig.height,
                "width": cfg.rig.width,
                "filename": image_filename(spec, channel, ts),
                "prev": "",
                "next": "",
            })  # fmt: skip
    for records in by_channel.values():
        _chain(records)
    # sample-major order, like the devkit's own tables
    out["sample_data"] = [by_channel[c][i] for i in range(len(samples)) for c in calib]


def _annotation_records(seed, capture, samples, out) -> None:
    f = capture.spec.index
    tracks: dict[int, list[dict]] = {}
    categories: dict[int, str] = {}
    for s, sample in zip(capture.samples, samples, strict=True):
        tokens_here: dict[int, str] = {}
        for a in s.annotations:
            rec = {
                "token": make_token(seed, "sample_annotation", f, s.index, a.instance),
                "sample_token": sample["token"],
                "instance_token": make_token(seed, "instance", f, a.instance),
                "visibility_token": a.visibility,
                "attribute_tokens": [make_token(seed, "attribute", a.attribute)],
                "translation": _floats(a.translation),
                "size": _floats(a.size),
                "rotation": _floats(a.rotation),
                "prev": "",
                "next": "",
                "num_lidar_pts": -1,
                "num_radar_pts": -1,
            }
            tracks.setdefault(a.instance, []).append(rec)
            categories[a.instance] = a.category
            tokens_here[a.instance] = rec["token"]
            out["sample_annotation"].append(rec)
        _image_records(seed, s, sample, capture.spec, tokens_here, out)
    for instance in sorted(tracks):
        recs = tracks[instance]
        _chain(recs)
        out["instance"].append({
            "token": make_token(seed, "instance", f, instance),
            "category_token": make_token(seed, "category", categories[instance]),
            "nbr_annotations": len(recs),
            "first_annotation_token": recs[0]["token"],
            "last_annotation_token": recs[-1]["token"],
        })  # fmt: skip


def _image_records(seed, s: SampleCapture, sample, spec, tokens_here, out) -> None:
    f = spec.index
    by_instance = {a.instance: a for a in s.annotations}
    for channel, boxes in s.camera_boxes.items():
        sd_token = make_token(seed, "sample_data", f, s.index, channel)
        filename = image_filename(spec, channel, sample["timestamp"])
        for box in boxes:
            a = by_instance.get(box.instance)
            if a is None or box.projected is None:
                continue
            out["image_annotations"].append({
                "sample_annotation_token": tokens_here[box.instance],
                "sample_data_token": sd_token,
                "instance_token": make_token(seed, "instance", f, box.instance),
                "category_name": a.category,
                "attribute_tokens": [make_token(seed, "attribute", a.attribute)],
                "visibility_token": a.visibility,
                "bbox_corners": _floats(box.projected),
                "filename": filename,
                "translation": _floats(a.translation),
                "size": _floats(a.size),
                "rotation": _floats(a.rotation),
                "num_lidar_pts": -1,
                "num_radar_pts": -1,
                "tight_bbox": [int(v) for v in box.tight] if box.tight is not None else None,
                "visible_pixels": int(box.visible_pixels),
                "silhouette_pixels": int(box.silhouette_pixels),
                "visible_fraction": round(float(box.visible_fraction), 6),
                "instance_id": int(box.instance),
            })  # fmt: skip


def _bev_records(cfg, seed, capture, samples, out) -> None:
    spec, f = capture.spec, capture.spec.index
    for s, sample in zip(capture.samples, samples, strict=True):
        for k in range(cfg.swarm.num_uavs):
            out["bev_map"].append({
                "token": make_token(seed, "bev_map", f, s.index, k),
                "sample_token": sample["token"],
                "uav": k,
                "filename": bev_filename(spec, k, sample["timestamp"]),
                "translation": _floats(s.bev_translations[k]),
                "rotation": _floats(s.bev_rotations[k]),
            })  # fmt: skip


# --------------------------------------------------------------------------- global tables
def static_tables(cfg: GenerationConfig, seed: int) -> dict[str, list[dict[str, Any]]]:
    """category, attribute, visibility and sensor: functions of the config alone."""
    return {
        "category": [
            {"token": make_token(seed, "category", name), "name": name, "description": desc}
            for name, desc in schema.CATEGORIES.items()
        ],
        "attribute": [
            {"token": make_token(seed, "attribute", name), "name": name, "description": desc}
            for name, desc in schema.ATTRIBUTES.items()
        ],
        "visibility": [
            {"token": token, "level": level, "description": f"visibility of whole object is between "
             f"{round(lo * 100)} and {round(min(hi, 1.0) * 100)}%"}
            for token, (level, lo, hi) in schema.VISIBILITY_BINS.items()
        ],
        "sensor": [
            {"token": make_token(seed, "sensor", c), "channel": c, "modality": "camera"}
            for c in channels(cfg.swarm.num_uavs)
        ],
    }  # fmt: skip


def map_records(
    cfg: GenerationConfig, seed: int, flights: Sequence[FlightSpec]
) -> list[dict[str, Any]]:
    towns = [t for t in cfg.dataset.towns if any(f.town == t for f in flights)]
    return [
        {
            "token": make_token(seed, "map", town),
            "log_tokens": [make_token(seed, "log", f.index) for f in flights if f.town == town],
            "category": "semantic_prior",
            "filename": map_filename(town),
            "resolution_m": MAP_M_PER_PX,
            "extent_m": cfg.town.extent_m,
            "classes": "semantic.json",
        }
        for town in towns
    ]


#: Resolution of the town-wide rasters under maps/.
MAP_M_PER_PX = 0.5


def assign_splits(cfg: GenerationConfig, seed: int) -> dict[str, str]:
    """Flight name -> split over the FULL flight plan (so shards agree); all non-empty if ≥ 3."""
    plan = config.flight_plan(cfg)
    n = len(plan)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,)))
    order = rng.permutation(n)
    fractions = cfg.dataset.split_fractions
    n_val = round(fractions[1] * n)
    n_test = round(fractions[2] * n)
    if n >= 3:
        n_val, n_test = max(1, n_val), max(1, n_test)
        n_val = min(n_val, n - n_test - 1)
    names = {}
    for rank, i in enumerate(order):
        split = "val" if rank < n_val else "test" if rank < n_val + n_test else "train"
        names[plan[i].name] = split
    return names


def semantic_table() -> list[dict[str, Any]]:
    return [{"id": c.id, "name": c.name, "color": list(c.color)} for c in schema.SEMANTIC_CLASSES]


def uav_table(cfg: GenerationConfig, rig: Sequence[Camera]) -> dict[str, Any]:
    return {
        "uavs": [
            {"id": k, "channels": [schema.channel_name(d, k) for d in schema.DIRECTIONS],
             "bev_channel": schema.bev_channel(k)}
            for k in range(cfg.swarm.num_uavs)
        ],
        "rig": [
            {"direction": cam.direction, "yaw_deg": schema.RIG_MOUNTS[cam.direction][0],
             "pitch_deg": schema.RIG_MOUNTS[cam.direction][1], "hfov_deg": cfg.rig.hfov_deg,
             "width": cam.width, "height": cam.height, "translation": _floats(cam.translation),
             "rotation": _floats(cam.quaternion)}
            for cam in rig
        ],
    }  # fmt: skip


def bev_header(cfg: GenerationConfig) -> dict[str, Any]:
    ann = cfg.annotation
    return {
        "resolution_m": ann.bev_m_per_cell,
        "range_m": ann.bev_range_m,
        "size_px": round(ann.bev_range_m / ann.bev_m_per_cell),
        "frame": "UAV gravity-aligned (body yaw only), origin on z=0 below the UAV; "
        "row 0 = forward edge, column 0 = left edge",
        "classes": [
            {"id": c.id, "name": c.name, "color": list(c.color)} for c in schema.BEV_CLASSES
        ],
    }


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("coperception-uavs", "mujoco", "numpy", "opencv-python-headless", "pillow"):
        with contextlib.suppress(PackageNotFoundError):
            out[name] = version(name)
    return out


# --------------------------------------------------------------------------- writing
class _TableStream:
    """A JSON array written record by record into an atomic temporary file."""

    def __init__(
        self, stack: contextlib.ExitStack, path: Path, header: dict[str, Any] | None = None
    ):
        self._file = open(stack.enter_context(atomic_path(path)), "w", encoding="utf-8")  # noqa: SIM115
        stack.callback(self._file.close)
        # An object with a streamed array as its last member, or a plain array.
        self._suffix = "]\n"
        if header is not None:
            self._file.write(json.dumps(header)[:-1] + ', "maps": ')
            self._suffix = "]}\n"
        self._file.write("[")
        self._count = 0

    def extend(self, records: Iterable[dict[str, Any]]) -> None:
        for rec in records:
            self._file.write(",\n" if self._count else "\n")
            self._file.write(json.dumps(rec, ensure_ascii=False, allow_nan=False))
            self._count += 1

    def close(self) -> None:
        self._file.write(("\n" if self._count else "") + self._suffix)
        self._file.close()


def write_tables(
    dataroot: Path,
    cfg: GenerationConfig,
    seed: int,
    flights: Sequence[FlightSpec],
    rig: Sequence[Camera],
) -> Path:
    """Write every table of ``flights`` (their fragments must exist) under DATAROOT/<version>/.

    Memory stays flat: fragments are streamed one at a time into all table files at once.
    """
    version_dir = Path(dataroot) / cfg.dataset.version
    tables = static_tables(cfg, seed)
    tables["map"] = map_records(cfg, seed, flights)
    with contextlib.ExitStack() as stack:
        streams = {
            name: _TableStream(stack, version_dir / f"{name}.json")
            for name in (*NUSCENES_TABLES, "image_annotations")
        }
        streams["bev_map"] = _TableStream(stack, version_dir / "bev_map.json", bev_header(cfg))
        for name, records in tables.items():
            streams[name].extend(records)
        for spec in flights:
            fragment = json.loads(fragment_path(dataroot, spec).read_text(encoding="utf-8"))
            for name in FLIGHT_TABLES:
                streams[name].extend(fragment[name])
        for stream in streams.values():
            stream.close()
    splits = assign_splits(cfg, seed)
    write_json(
        version_dir / "splits.json",
        {s: [f.name for f in flights if splits[f.name] == s] for s in ("train", "val", "test")},
    )
    write_json(version_dir / "semantic.json", semantic_table())
    write_json(version_dir / "uav.json", uav_table(cfg, rig))
    write_json(version_dir / "generation.json", {
        "seed": seed,
        "config": config.to_dict(cfg),
        "flights": [config.to_dict(f) for f in flights],
        "packages": package_versions(),
    })  # fmt: skip
    return version_dir


def write_fragment(
    dataroot: Path, spec: FlightSpec, records: dict[str, list[dict[str, Any]]]
) -> None:
    """Save a flight's records (compact JSON: fragments are the pipeline's own intermediate)."""
    from coperception_uavs.io import write_text

    text = json.dumps(records, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    write_text(fragment_path(dataroot, spec), text + "\n")
