"""The records of one flight: its captures turned into the rows of every per-flight table.

:func:`flight_records` gives a *fragment* (saved as JSON by :func:`nuscenes_writer.write_fragment`:
the unit of resume, shards and merge). Every token is a deterministic digest
(:mod:`coperception_uavs.core.tokens`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np

from coperception_uavs.core import schema
from coperception_uavs.core.config import FlightSpec, GenerationConfig
from coperception_uavs.core.tokens import make_token
from generator.export.annotate import CameraBox
from generator.export.layout import (
    bev_filename,
    image_filename,
    sample_timestamp,
    sweep_filename,
    sweep_timestamp,
)
from generator.scene.rig import Camera

#: Per-flight tables (records come from fragments); the rest derive from the config alone.
FLIGHT_TABLES: tuple[str, ...] = (
    "instance",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "image_annotations",
    "bev_map",
)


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
class SwarmPoses:
    """The UAV poses at one frame: a keyframe, or a sweep (an unannotated frame between two
    keyframes)."""

    uav_translations: np.ndarray  # <float: N, 3> body -> global
    uav_rotations: np.ndarray  # <float: N, 4>


@dataclass(frozen=True)
class SampleCapture:
    """What the pipeline knows of one keyframe of a flight, and of the sweeps that follow it
    (before the next keyframe)."""

    index: int
    uav_translations: np.ndarray  # <float: N, 3> body -> global
    uav_rotations: np.ndarray  # <float: N, 4>
    bev_translations: np.ndarray  # <float: N, 3> BEV frame -> global
    bev_rotations: np.ndarray  # <float: N, 4>
    annotations: tuple[VehicleAnnotation, ...]
    camera_boxes: dict[str, tuple[CameraBox, ...]] = field(default_factory=dict)
    sweeps: tuple[SwarmPoses, ...] = ()


@dataclass(frozen=True)
class FlightCapture:
    spec: FlightSpec
    samples: tuple[SampleCapture, ...]


# --------------------------------------------------------------------------- per-flight records
def json_floats(values: Iterable[float]) -> list[float]:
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
    out["log"].append(
        {
            "token": log_token,
            "logfile": spec.name,
            "vehicle": f"uav-swarm-{num_uavs}",
            "date_captured": datetime.fromtimestamp(start / 1e6, tz=timezone.utc).strftime(
                "%Y-%m-%d"
            ),
            "location": spec.town,
        }
    )
    calib = _calibrated_sensors(seed, f, num_uavs, rig)
    out["calibrated_sensor"] = list(calib.values())
    samples = [
        {
            "token": make_token(seed, "sample", f, s.index),
            "timestamp": sample_timestamp(cfg, f, s.index),
            "prev": "",
            "next": "",
            "scene_token": scene_token,
        }
        for s in capture.samples
    ]
    _chain(samples)
    out["sample"] = samples
    out["scene"].append(
        {
            "token": scene_token,
            "log_token": log_token,
            "nbr_samples": len(samples),
            "first_sample_token": samples[0]["token"],
            "last_sample_token": samples[-1]["token"],
            "name": spec.name,
            "description": f"town={spec.town} formation={spec.formation} shape={spec.shape} "
            f"altitude={spec.altitude_m:g}",
        }
    )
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
                "translation": json_floats(cam.translation),
                "rotation": json_floats(cam.quaternion),
                "camera_intrinsic": [json_floats(row) for row in cam.intrinsic],
            }
    return calib


def _sweep_sample(samples: list[dict], index: int, sweep: int, sweeps: int) -> dict:
    """The keyframe a sweep belongs to: the nearer one in time (the later one at a tie)."""
    later = 2 * sweep >= sweeps + 1 and index + 1 < len(samples)
    return samples[index + 1] if later else samples[index]


def _sample_data_records(cfg, seed, capture, calib, samples, out) -> None:
    """Keyframes (``samples/``) and sweeps (``sweeps/``, is_key_frame false) of every camera,
    chained per camera in time order, each with its UAV's ego_pose at its timestamp."""
    spec, f = capture.spec, capture.spec.index
    by_channel: dict[str, list[dict]] = {c: [] for c in calib}

    def frame(index: int, sweep: int, ts: int, pose: SwarmPoses, channel: str, sample: dict):
        """One camera frame (``sweep`` 0: the keyframe): its UAV's ego_pose and its sample_data
        record, chained later."""
        _, k = schema.parse_channel(channel)
        key = (index, channel) if sweep == 0 else (index, f"sweep-{sweep}", channel)
        ego = {
            "token": make_token(seed, "ego_pose", f, *key),
            "timestamp": ts,
            "rotation": json_floats(pose.uav_rotations[k]),
            "translation": json_floats(pose.uav_translations[k]),
        }
        out["ego_pose"].append(ego)
        sd = {
            "token": make_token(seed, "sample_data", f, *key),
            "sample_token": sample["token"],
            "ego_pose_token": ego["token"],
            "calibrated_sensor_token": calib[channel]["token"],
            "timestamp": ts,
            "fileformat": "jpg",
            "is_key_frame": sweep == 0,
            "height": cfg.rig.height,
            "width": cfg.rig.width,
            "filename": (image_filename if sweep == 0 else sweep_filename)(spec, channel, ts),
            "prev": "",
            "next": "",
        }
        by_channel[channel].append(sd)
        return sd

    keyframes, sweeps = [], []
    for s, sample in zip(capture.samples, samples, strict=True):
        keyframe_pose = SwarmPoses(s.uav_translations, s.uav_rotations)
        for channel in calib:
            keyframes.append(frame(s.index, 0, sample["timestamp"], keyframe_pose, channel, sample))
        for j, sweep in enumerate(s.sweeps, start=1):
            ts = sweep_timestamp(cfg, f, s.index, j)
            owner = _sweep_sample(samples, s.index, j, len(s.sweeps))
            sweeps += [frame(s.index, j, ts, sweep, channel, owner) for channel in calib]
    for records in by_channel.values():
        _chain(records)
    # sample-major order, like the devkit's own tables; the sweeps after the keyframes
    out["sample_data"] = keyframes + sweeps


def _annotation_records(seed, capture, samples, out) -> None:
    f = capture.spec.index
    tracks: dict[int, list[dict]] = {}
    categories: dict[int, str] = {}
    annotations_at: list[dict[int, dict]] = []  # per sample: instance -> its sample_annotation
    for s, sample in zip(capture.samples, samples, strict=True):
        annotations_at.append({})
        for a in s.annotations:
            rec = {
                "token": make_token(seed, "sample_annotation", f, s.index, a.instance),
                "sample_token": sample["token"],
                "instance_token": make_token(seed, "instance", f, a.instance),
                "visibility_token": a.visibility,
                "attribute_tokens": [make_token(seed, "attribute", a.attribute)],
                "translation": json_floats(a.translation),
                "size": json_floats(a.size),
                "rotation": json_floats(a.rotation),
                "prev": "",
                "next": "",
                "num_lidar_pts": -1,
                "num_radar_pts": -1,
            }
            tracks.setdefault(a.instance, []).append(rec)
            categories[a.instance] = a.category
            annotations_at[-1][a.instance] = rec
            out["sample_annotation"].append(rec)
    for instance in sorted(tracks):
        recs = tracks[instance]
        _chain(recs)
        out["instance"].append(
            {
                "token": make_token(seed, "instance", f, instance),
                "category_token": make_token(seed, "category", categories[instance]),
                "nbr_annotations": len(recs),
                "first_annotation_token": recs[0]["token"],
                "last_annotation_token": recs[-1]["token"],
            }
        )
    for s, sample, records_here in zip(capture.samples, samples, annotations_at, strict=True):
        _image_records(seed, s, sample, capture.spec, records_here, out)


def _image_records(seed, s: SampleCapture, sample, spec, records_here, out) -> None:
    """Per (camera, seen vehicle): the devkit's 2D export record (``prev`` and ``next`` of the
    vehicle's sample_annotation included) plus our per-camera extras."""
    f = spec.index
    by_instance = {a.instance: a for a in s.annotations}
    for channel, boxes in s.camera_boxes.items():
        sd_token = make_token(seed, "sample_data", f, s.index, channel)
        filename = image_filename(spec, channel, sample["timestamp"])
        for box in boxes:
            a = by_instance.get(box.instance)
            if a is None or box.projected is None:
                continue
            ann = records_here[box.instance]
            out["image_annotations"].append(
                {
                    "sample_annotation_token": ann["token"],
                    "sample_data_token": sd_token,
                    "instance_token": make_token(seed, "instance", f, box.instance),
                    "category_name": a.category,
                    "attribute_tokens": [make_token(seed, "attribute", a.attribute)],
                    "visibility_token": a.visibility,
                    "bbox_corners": json_floats(box.projected),
                    "filename": filename,
                    "translation": json_floats(a.translation),
                    "size": json_floats(a.size),
                    "rotation": json_floats(a.rotation),
                    "prev": ann["prev"],
                    "next": ann["next"],
                    "num_lidar_pts": -1,
                    "num_radar_pts": -1,
                    "tight_bbox": [int(v) for v in box.tight] if box.tight is not None else None,
                    "visible_pixels": int(box.visible_pixels),
                    "silhouette_pixels": int(box.silhouette_pixels),
                    "visible_fraction": round(float(box.visible_fraction), 6),
                    "instance_id": int(box.instance),
                }
            )


def _bev_records(cfg, seed, capture, samples, out) -> None:
    spec, f = capture.spec, capture.spec.index
    for s, sample in zip(capture.samples, samples, strict=True):
        for k in range(cfg.swarm.num_uavs):
            out["bev_map"].append(
                {
                    "token": make_token(seed, "bev_map", f, s.index, k),
                    "sample_token": sample["token"],
                    "uav": k,
                    "filename": bev_filename(spec, k, sample["timestamp"]),
                    "translation": json_floats(s.bev_translations[k]),
                    "rotation": json_floats(s.bev_rotations[k]),
                }
            )
