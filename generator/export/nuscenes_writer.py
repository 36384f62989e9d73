"""The tables of a generated dataset: nuScenes tables, extension tables and splits.

:func:`write_tables` streams the flights' fragments (:mod:`generator.export.records`), in flight
order, into the final tables, which are written last and atomically. Every token is a
deterministic digest (:mod:`coperception_uavs.core.tokens`).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterable, Mapping, Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from coperception_uavs.core import config, config_io, schema
from coperception_uavs.core.config import FlightSpec, GenerationConfig
from coperception_uavs.core.io import atomic_path, write_json, write_text
from coperception_uavs.core.tokens import make_token
from generator.export.layout import MAP_M_PER_PX, channels, fragment_path, map_filename
from generator.export.records import FLIGHT_TABLES, json_floats
from generator.scene.rig import Camera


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
            {
                "token": token,
                "level": level,
                "description": f"visibility of whole object is between "
                f"{round(lo * 100)} and {round(min(hi, 1.0) * 100)}%",
            }
            for token, (level, lo, hi) in schema.VISIBILITY_BINS.items()
        ],
        "sensor": [
            {"token": make_token(seed, "sensor", c), "channel": c, "modality": "camera"}
            for c in channels(cfg.swarm.num_uavs)
        ],
    }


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


def assign_splits(cfg: GenerationConfig, seed: int) -> dict[str, str]:
    """Flight name -> split (``train``, ``val``, ``test``) over the FULL flight plan (so shards
    agree): ``round(fraction × flights)`` each; with ≥ 3 flights every split of a fraction > 0
    holds at least one (val, then test, giving way to train), and a split of fraction 0 none."""
    plan = config.flight_plan(cfg)
    n = len(plan)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,)))
    order = rng.permutation(n)
    train, val, test = cfg.dataset.split_fractions
    n_val, n_test = round(val * n), round(test * n)
    if n >= 3:  # every split of a fraction > 0 holds a flight
        n_val, n_test = max(int(val > 0), n_val), max(int(test > 0), n_test)
    spare = int(train > 0 and n >= 3)  # the flight kept for train
    n_test = min(n_test, n - spare)
    n_val = min(n_val, n - n_test - spare)
    if train == 0:
        n_test = n - n_val  # no flight is left to a split of fraction 0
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
            {
                "id": k,
                "channels": [schema.channel_name(d, k) for d in schema.DIRECTIONS],
                "bev_channel": schema.bev_channel(k),
            }
            for k in range(cfg.swarm.num_uavs)
        ],
        "rig": [
            {
                "direction": cam.direction,
                "yaw_deg": schema.RIG_MOUNTS[cam.direction][0],
                "pitch_deg": schema.RIG_MOUNTS[cam.direction][1],
                "hfov_deg": cfg.rig.hfov_deg,
                "width": cam.width,
                "height": cam.height,
                "translation": json_floats(cam.translation),
                "rotation": json_floats(cam.quaternion),
            }
            for cam in rig
        ],
    }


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
    environment: Mapping[str, Any],
) -> Path:
    """Write every table of ``flights`` (their fragments must exist) under DATAROOT/<version>/.

    ``environment``: what made the pictures beyond config and seed (package version, code
    revision, MuJoCo version, GL renderer), recorded in generation.json.
    Memory stays flat: fragments are streamed one at a time into all table files at once.
    """
    version_dir = Path(dataroot) / cfg.dataset.version
    tables = static_tables(cfg, seed)
    tables["map"] = map_records(cfg, seed, flights)
    with contextlib.ExitStack() as stack:
        streams = {
            name: _TableStream(stack, version_dir / f"{name}.json")
            for name in (*schema.NUSCENES_TABLES, "image_annotations")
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
        {
            file_name: [f.name for f in flights if splits[f.name] == split]
            for split, file_name in schema.SPLIT_FILE_NAMES.items()
        },
    )
    write_json(version_dir / "semantic.json", semantic_table())
    write_json(version_dir / "uav.json", uav_table(cfg, rig))
    write_json(
        version_dir / "generation.json",
        {
            "seed": seed,
            "config": config_io.to_dict(cfg),
            "flights": [config_io.to_dict(f) for f in flights],
            "packages": package_versions(),
            "environment": dict(environment),
        },
    )
    return version_dir


def write_fragment(
    dataroot: Path, spec: FlightSpec, records: dict[str, list[dict[str, Any]]]
) -> None:
    """Save a flight's records (compact JSON: fragments are the pipeline's own intermediate)."""
    text = json.dumps(records, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    write_text(fragment_path(dataroot, spec), text + "\n")
