"""The raw tables of one dataset version: where they are, what they must hold, how they load.

:func:`load_tables` reads the JSON files without the devkit, so that a broken dataset can still be
described; a missing or malformed file is a problem line and marks its table as ``broken``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coperception_uavs.core import schema
from devkit import layouts

#: The 13 nuScenes tables, in the devkit's loading order.
TABLES: tuple[str, ...] = schema.NUSCENES_TABLES
#: Extension files of the format (docs/dataset_format.md) that the checks read.
EXTENSIONS: tuple[str, ...] = ("splits", "image_annotations", "bev_map", "uav", "semantic")

#: (table, field, referenced table) of every token link; list fields hold several tokens.
REFERENCES: tuple[tuple[str, str, str], ...] = (
    ("sample", "scene_token", "scene"),
    ("sample_data", "sample_token", "sample"),
    ("sample_data", "ego_pose_token", "ego_pose"),
    ("sample_data", "calibrated_sensor_token", "calibrated_sensor"),
    ("calibrated_sensor", "sensor_token", "sensor"),
    ("sample_annotation", "sample_token", "sample"),
    ("sample_annotation", "instance_token", "instance"),
    ("sample_annotation", "visibility_token", "visibility"),
    ("sample_annotation", "attribute_tokens", "attribute"),
    ("instance", "category_token", "category"),
    ("instance", "first_annotation_token", "sample_annotation"),
    ("instance", "last_annotation_token", "sample_annotation"),
    ("scene", "log_token", "log"),
    ("scene", "first_sample_token", "sample"),
    ("scene", "last_sample_token", "sample"),
    ("map", "log_tokens", "log"),
    ("image_annotations", "sample_data_token", "sample_data"),
    ("image_annotations", "sample_annotation_token", "sample_annotation"),
    ("bev_map", "sample_token", "sample"),
)

_S, _I, _L, _N = str, int, list, float  # JSON types of the fields below (_N accepts integers)
#: Fields every record must carry, with their JSON type (the nuScenes schema plus our extensions).
FIELDS: dict[str, dict[str, type]] = {
    "category": {"token": _S, "name": _S, "description": _S},
    "attribute": {"token": _S, "name": _S, "description": _S},
    "visibility": {"token": _S, "level": _S, "description": _S},
    "instance": {
        "token": _S,
        "category_token": _S,
        "nbr_annotations": _I,
        "first_annotation_token": _S,
        "last_annotation_token": _S,
    },
    "sensor": {"token": _S, "channel": _S, "modality": _S},
    "calibrated_sensor": {
        "token": _S,
        "sensor_token": _S,
        "translation": _L,
        "rotation": _L,
        "camera_intrinsic": _L,
    },
    "ego_pose": {"token": _S, "timestamp": _I, "rotation": _L, "translation": _L},
    "log": {"token": _S, "logfile": _S, "vehicle": _S, "date_captured": _S, "location": _S},
    "scene": {
        "token": _S,
        "log_token": _S,
        "nbr_samples": _I,
        "first_sample_token": _S,
        "last_sample_token": _S,
        "name": _S,
        "description": _S,
    },
    "sample": {"token": _S, "timestamp": _I, "prev": _S, "next": _S, "scene_token": _S},
    "sample_data": {
        "token": _S,
        "sample_token": _S,
        "ego_pose_token": _S,
        "calibrated_sensor_token": _S,
        "timestamp": _I,
        "fileformat": _S,
        "is_key_frame": bool,
        "height": _I,
        "width": _I,
        "filename": _S,
        "prev": _S,
        "next": _S,
    },
    "sample_annotation": {
        "token": _S,
        "sample_token": _S,
        "instance_token": _S,
        "visibility_token": _S,
        "attribute_tokens": _L,
        "translation": _L,
        "size": _L,
        "rotation": _L,
        "prev": _S,
        "next": _S,
        "num_lidar_pts": _I,
        "num_radar_pts": _I,
    },
    "map": {"token": _S, "log_tokens": _L, "category": _S, "filename": _S},
    "image_annotations": {
        "sample_annotation_token": _S,
        "sample_data_token": _S,
        "instance_token": _S,
        "category_name": _S,
        "attribute_tokens": _L,
        "visibility_token": _S,
        "bbox_corners": _L,
        "filename": _S,
        "visible_pixels": _I,
        "silhouette_pixels": _I,
        "visible_fraction": _N,
        "instance_id": _I,
    },
    "bev_map": {
        "token": _S,
        "sample_token": _S,
        "uav": _I,
        "filename": _S,
        "translation": _L,
        "rotation": _L,
    },
}


# --------------------------------------------------------------------------- loading
@dataclass
class Tables:
    """The raw tables of one dataset version; ``broken`` names tables that did not load,
    ``absent`` the extension files that are not there; ``layout``: the dataset's layout
    (:mod:`devkit.layouts`), which says which of them it needs and how to read its poses."""

    dataroot: Path
    version_dir: Path
    records: dict[str, list[dict[str, Any]]]
    splits: dict[str, Any]
    bev: dict[str, Any]
    broken: set[str]
    index: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    absent: set[str] = field(default_factory=set)
    layout: str = layouts.OURS

    def missing_files(self) -> list[str]:
        """A problem line for each file of ``layout``'s :data:`devkit.layouts.REQUIRED_FILES`
        that is absent."""
        required = layouts.REQUIRED_FILES[self.layout]
        return [
            f"{n}.json: missing" for n in EXTENSIONS if n in self.absent and f"{n}.json" in required
        ]

    def get(self, table: str, token: Any) -> dict[str, Any] | None:
        """The record of ``table`` with ``token`` (the last one if duplicated), or None."""
        return self.index.get(table, {}).get(token) if isinstance(token, str) else None


def load_tables(dataroot: Path, version_dir: Path) -> tuple[Tables, list[str]]:
    """Read every table and extension file; a malformed one, or a missing table, is a problem,
    not an error (a missing extension file is listed in ``absent``: whether it is a problem
    depends on the layout, :meth:`Tables.missing_files`)."""
    problems: list[str] = []
    raw: dict[str, Any] = {}
    absent: set[str] = set()
    for name in (*TABLES, *EXTENSIONS):
        path = version_dir / f"{name}.json"
        try:
            raw[name] = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            if name in TABLES:
                problems.append(f"{name}.json: missing")
            else:
                absent.add(name)
        except (OSError, ValueError) as e:
            problems.append(f"{name}.json: does not parse: {e}")
    bev = raw.pop("bev_map", None)
    if bev is not None and not (isinstance(bev, dict) and isinstance(bev.get("maps"), list)):
        problems.append("bev_map.json: expected an object with a 'maps' list")
        bev = None
    splits = raw.pop("splits", None)
    if splits is not None and not isinstance(splits, dict):
        problems.append("splits.json: expected an object of split name -> scene names")
        splits = None
    records = {name: raw.get(name, []) for name in (*TABLES, "image_annotations")}
    records["bev_map"] = bev["maps"] if bev else []
    broken = {name for name in (*TABLES, "image_annotations") if name not in raw}
    broken |= set() if bev else {"bev_map"}
    for name, recs in records.items():
        keyed = name != "image_annotations"
        if not isinstance(recs, list) or not all(_is_record(r, keyed) for r in recs):
            what = "records with a string 'token'" if keyed else "records"
            problems.append(f"{name}.json: expected a list of {what}")
            records[name], broken = [], broken | {name}
    tables = Tables(dataroot, version_dir, records, splits or {}, bev or {}, broken, absent=absent)
    tables.index = {
        name: {r["token"]: r for r in recs}
        for name, recs in records.items()
        if name != "image_annotations"
    }
    return tables, problems


def _is_record(rec: Any, keyed: bool) -> bool:
    return isinstance(rec, dict) and (not keyed or isinstance(rec.get("token"), str))


def label(rec: dict[str, Any], i: int) -> str:
    """How a problem line names record ``i``: its token, or its links when it has none."""
    if "token" in rec:
        return str(rec["token"])
    return f"record {i} (sample_annotation {rec.get('sample_annotation_token')}, sample_data {rec.get('sample_data_token')})"
