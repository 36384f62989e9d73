"""Consistency checks of a dataset on disk: tables, links, chains, files, geometry, splits.

Works on the raw JSON tables (plus one load through ``nuscenes-devkit``) so that it can describe a
broken dataset that :class:`devkit.dataset.CoUAVs` would refuse. Every check is a function of the
loaded :class:`Tables` returning problem lines, each naming the offending file or token.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.geometry_utils import view_points
from PIL import Image, UnidentifiedImageError
from tqdm import tqdm

from coperception_uavs import geometry
from coperception_uavs.errors import DatasetError

#: The 13 nuScenes tables, in the devkit's loading order.
TABLES: tuple[str, ...] = (
    "category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose",
    "log", "scene", "sample", "sample_data", "sample_annotation", "map",
)  # fmt: skip
#: Extension files of the format (docs/dataset_format.md) that the checks read.
EXTENSIONS: tuple[str, ...] = ("splits", "image_annotations", "bev_map", "uav", "semantic")
SPLITS: tuple[str, ...] = ("train", "val", "test")
SIDECARS: tuple[str, ...] = ("seg", "inst", "depth")

UNIT_QUATERNION_TOL = 1e-6
_NEAR_M = 0.1  # points closer to the camera plane than this count as behind it
_MAX_LISTED = 200  # problems shown by Report.format()

_PNG_END = b"IEND\xaeB`\x82"
_JPEG_END = b"\xff\xd9"
_MODES = {
    "jpg": {"RGB"},
    "seg": {"P"},
    "inst": {"I;16", "I;16B", "I"},
    "depth": {"I;16", "I;16B", "I"},
}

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
    "instance": {"token": _S, "category_token": _S, "nbr_annotations": _I,
                 "first_annotation_token": _S, "last_annotation_token": _S},
    "sensor": {"token": _S, "channel": _S, "modality": _S},
    "calibrated_sensor": {"token": _S, "sensor_token": _S, "translation": _L, "rotation": _L,
                          "camera_intrinsic": _L},
    "ego_pose": {"token": _S, "timestamp": _I, "rotation": _L, "translation": _L},
    "log": {"token": _S, "logfile": _S, "vehicle": _S, "date_captured": _S, "location": _S},
    "scene": {"token": _S, "log_token": _S, "nbr_samples": _I, "first_sample_token": _S,
              "last_sample_token": _S, "name": _S, "description": _S},
    "sample": {"token": _S, "timestamp": _I, "prev": _S, "next": _S, "scene_token": _S},
    "sample_data": {"token": _S, "sample_token": _S, "ego_pose_token": _S,
                    "calibrated_sensor_token": _S, "timestamp": _I, "fileformat": _S,
                    "is_key_frame": bool, "height": _I, "width": _I, "filename": _S, "prev": _S,
                    "next": _S},
    "sample_annotation": {"token": _S, "sample_token": _S, "instance_token": _S,
                          "visibility_token": _S, "attribute_tokens": _L, "translation": _L,
                          "size": _L, "rotation": _L, "prev": _S, "next": _S,
                          "num_lidar_pts": _I, "num_radar_pts": _I},
    "map": {"token": _S, "log_tokens": _L, "category": _S, "filename": _S},
    "image_annotations": {"sample_annotation_token": _S, "sample_data_token": _S,
                          "instance_token": _S, "category_name": _S, "attribute_tokens": _L,
                          "visibility_token": _S, "bbox_corners": _L, "filename": _S,
                          "visible_pixels": _I, "silhouette_pixels": _I,
                          "visible_fraction": _N, "instance_id": _I},
    "bev_map": {"token": _S, "sample_token": _S, "uav": _I, "filename": _S, "translation": _L,
                "rotation": _L},
}  # fmt: skip


# --------------------------------------------------------------------------- locating and loading
def find_version_dir(dataroot: str | os.PathLike, version: str | None = None) -> Path:
    """The folder ``DATAROOT/<version>`` holding the tables; the only one if ``version`` is None.

    :raises DatasetError: ``dataroot`` is not a dataset, or holds several versions and none is named.
    """
    root = Path(dataroot)
    if not root.is_dir():
        raise DatasetError(f"not a dataset: {root} is not a directory")
    if version is not None:
        if not _holds_tables(root / version):
            raise DatasetError(f"not a dataset: {root / version} holds no nuScenes table")
        return root / version
    found = sorted(p for p in root.iterdir() if p.is_dir() and _holds_tables(p))
    if not found:
        raise DatasetError(f"not a dataset: no version folder with nuScenes tables under {root}")
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise DatasetError(f"{root} holds several versions ({names}); choose one with --version")
    return found[0]


def _holds_tables(folder: Path) -> bool:
    return folder.is_dir() and any((folder / f"{t}.json").is_file() for t in (*TABLES, "splits"))


@dataclass
class Tables:
    """The raw tables of one dataset version; ``broken`` names tables that did not load."""

    dataroot: Path
    version_dir: Path
    records: dict[str, list[dict[str, Any]]]
    splits: dict[str, Any]
    bev: dict[str, Any]
    broken: set[str]
    index: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)

    def get(self, table: str, token: Any) -> dict[str, Any] | None:
        return self.index.get(table, {}).get(token) if isinstance(token, str) else None


def load_tables(dataroot: Path, version_dir: Path) -> tuple[Tables, list[str]]:
    """Read every table and extension file; a missing or malformed one is a problem, not an error."""
    problems: list[str] = []
    raw: dict[str, Any] = {}
    for name in (*TABLES, *EXTENSIONS):
        path = version_dir / f"{name}.json"
        try:
            raw[name] = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            problems.append(f"{name}.json: missing")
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
    tables = Tables(dataroot, version_dir, records, splits or {}, bev or {}, broken)
    tables.index = {
        name: {r["token"]: r for r in recs}
        for name, recs in records.items()
        if name != "image_annotations"
    }
    return tables, problems


def _is_record(rec: Any, keyed: bool) -> bool:
    return isinstance(rec, dict) and (not keyed or isinstance(rec.get("token"), str))


# --------------------------------------------------------------------------- pure value checks
def quaternion_problem(q: Any, tol: float = UNIT_QUATERNION_TOL) -> str | None:
    """Why ``q`` is not a unit quaternion ``[w, x, y, z]`` (None if it is)."""
    v = _finite_vector(q, 4)
    if v is None:
        return f"rotation {q!r} is not 4 finite numbers"
    norm = float(np.linalg.norm(v))
    return (
        None
        if abs(norm - 1.0) <= tol
        else f"rotation {q!r} is not a unit quaternion (norm {norm:.9g})"
    )


def intrinsic_problem(k: Any) -> str | None:
    """Why ``k`` is not a 3×3 camera matrix with positive focal lengths (None if it is)."""
    try:
        m = np.asarray(k, dtype=float)
    except (TypeError, ValueError):
        m = np.zeros(0)
    if m.shape != (3, 3) or not np.isfinite(m).all():
        return f"camera_intrinsic {k!r} is not a finite 3x3 matrix"
    if m[0, 0] <= 0 or m[1, 1] <= 0:
        return f"camera_intrinsic has non-positive focal lengths fx={m[0, 0]:g} fy={m[1, 1]:g}"
    return None


def size_problem(size: Any) -> str | None:
    """Why ``size`` is not three positive finite numbers ``[w, l, h]`` (None if it is)."""
    v = _finite_vector(size, 3)
    return None if v is not None and (v > 0).all() else f"size {size!r} is not 3 positive numbers"


def translation_problem(t: Any) -> str | None:
    return (
        None if _finite_vector(t, 3) is not None else f"translation {t!r} is not 3 finite numbers"
    )


def path_problem(name: Any) -> str | None:
    """Why the file name ``name`` may leave DATAROOT (absolute, ``..``, backslashes), or None."""
    if not isinstance(name, str) or not name:
        return f"file name {name!r} is not a non-empty string"
    path = PurePosixPath(name)
    if path.is_absolute() or "\\" in name or (len(name) > 1 and name[1] == ":"):
        return f"file name {name!r} is not relative to DATAROOT"
    if ".." in path.parts:
        return f"file name {name!r} leaves DATAROOT ('..')"
    return None


def _finite_vector(values: Any, n: int) -> np.ndarray | None:
    if not isinstance(values, list | tuple) or len(values) != n:
        return None
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return None
    v = np.asarray(values, dtype=float)
    return v if np.isfinite(v).all() else None


def chain_problems(
    table: str,
    records: list[dict[str, Any]],
    group: str,
    first: str | None = None,
    last: str | None = None,
) -> list[str]:
    """Problems of the prev/next chain that must run once through ``records`` (one group).

    ``first``/``last``: tokens the group's owner records as its ends. Timestamps, where present,
    must increase along the chain.
    """
    by_token = {r["token"]: r for r in records}
    problems = []
    for r in records:
        for key, back in (("next", "prev"), ("prev", "next")):
            other = r.get(key)
            if other == "":
                continue
            if other not in by_token:
                problems.append(f"{table}.json: {r['token']}: {key} {other!r} is not in {group}")
            elif by_token[other].get(back) != r["token"]:
                problems.append(
                    f"{table}.json: {r['token']}: {key} {other} does not link back ({back} is "
                    f"{by_token[other].get(back)!r})"
                )
    heads = [r["token"] for r in records if r.get("prev") == ""]
    if len(heads) != 1:
        problems.append(f"{table}.json: {group}: {len(heads)} chain starts, expected 1")
        return problems
    order = _walk(heads[0], by_token)
    if len(order) != len(records):
        problems.append(
            f"{table}.json: {group}: chain from {heads[0]} reaches {len(order)} of {len(records)} records"
        )
    stamps = [by_token[t].get("timestamp") for t in order]
    if all(isinstance(s, int) for s in stamps) and any(
        b <= a for a, b in zip(stamps, stamps[1:], strict=False)
    ):
        problems.append(f"{table}.json: {group}: timestamps do not increase along the chain")
    if first is not None and first != heads[0]:
        problems.append(
            f"{table}.json: {group}: recorded first {first} is not the chain start {heads[0]}"
        )
    if last is not None and order and last != order[-1]:
        problems.append(
            f"{table}.json: {group}: recorded last {last} is not the chain end {order[-1]}"
        )
    return problems


def _walk(start: str, by_token: dict[str, dict[str, Any]]) -> list[str]:
    order, seen, token = [], set(), start
    while token in by_token and token not in seen:
        order.append(token)
        seen.add(token)
        token = by_token[token].get("next")
    return order


# --------------------------------------------------------------------------- table checks
def field_problem(value: Any, kind: type) -> str | None:
    """Why ``value`` is not of JSON type ``kind`` (bool is no integer; integers are numbers)."""
    if kind is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    return None if ok else f"is {type(value).__name__}, expected {kind.__name__}"


def check_fields(t: Tables) -> list[str]:
    """Every record carries the fields of its table (:data:`FIELDS`) with the right JSON type."""
    problems = []
    for table, fields in FIELDS.items():
        for i, rec in enumerate(t.records[table]):
            for key, kind in fields.items():
                why = "missing" if key not in rec else field_problem(rec[key], kind)
                if why:
                    problems.append(f"{table}.json: {_label(rec, i)}: field {key!r} {why}")
    return problems


def check_unique_tokens(t: Tables) -> list[str]:
    problems = []
    for name, recs in t.records.items():
        if name == "image_annotations":
            continue
        for token, n in Counter(r["token"] for r in recs).items():
            if n > 1:
                problems.append(f"{name}.json: token {token} appears {n} times")
    return problems


def check_references(t: Tables) -> list[str]:
    problems = []
    for table, key, target in REFERENCES:
        if target in t.broken:
            continue  # already reported as missing
        for i, rec in enumerate(t.records[table]):
            values = rec.get(key)
            values = values if isinstance(values, list) and key.endswith("s") else [values]
            for value in values:
                if t.get(target, value) is None:
                    problems.append(
                        f"{table}.json: {_label(rec, i)}: {key} {value!r} is not in {target}.json"
                    )
    if "map" not in t.broken:
        mapped = {tok for m in t.records["map"] for tok in m.get("log_tokens") or []}
        problems += [
            f"log.json: {r['token']}: no map record lists this log"
            for r in t.records["log"]
            if r["token"] not in mapped
        ]
    return problems


def _label(rec: dict[str, Any], i: int) -> str:
    if "token" in rec:
        return str(rec["token"])
    return f"record {i} (sample_annotation {rec.get('sample_annotation_token')}, sample_data {rec.get('sample_data_token')})"


def check_chains(t: Tables) -> list[str]:
    """Samples per scene, sample_data per (scene, channel), annotations per instance; counts."""
    problems = []
    samples = _group(t.records["sample"], lambda r: r.get("scene_token"))
    for scene in t.records["scene"]:
        recs = samples.get(scene["token"], [])
        group = f"scene {scene.get('name', scene['token'])}"
        problems += chain_problems(
            "sample", recs, group, scene.get("first_sample_token"), scene.get("last_sample_token")
        )
        if scene.get("nbr_samples") != len(recs):
            problems.append(
                f"scene.json: {scene['token']}: nbr_samples {scene.get('nbr_samples')!r} but {len(recs)} samples"
            )
    for (scene, channel), recs in _group(
        t.records["sample_data"], lambda r: _scene_channel(t, r)
    ).items():
        if scene is not None and channel is not None:
            problems += chain_problems("sample_data", recs, f"scene {scene} channel {channel}")
    annotations = _group(t.records["sample_annotation"], lambda r: r.get("instance_token"))
    for inst in t.records["instance"]:
        recs = annotations.get(inst["token"], [])
        group = f"instance {inst['token']}"
        problems += chain_problems(
            "sample_annotation",
            recs,
            group,
            inst.get("first_annotation_token"),
            inst.get("last_annotation_token"),
        )
        if inst.get("nbr_annotations") != len(recs):
            problems.append(
                f"instance.json: {inst['token']}: nbr_annotations {inst.get('nbr_annotations')!r} but {len(recs)} annotations"
            )
    return problems


def _group(
    records: Iterable[dict[str, Any]], key: Callable[[dict[str, Any]], Any]
) -> dict[Any, list]:
    groups: dict[Any, list] = defaultdict(list)
    for r in records:
        groups[key(r)].append(r)
    return groups


def _scene_channel(t: Tables, sd: dict[str, Any]) -> tuple[str | None, str | None]:
    sample = t.get("sample", sd.get("sample_token"))
    scene = t.get("scene", (sample or {}).get("scene_token"))
    return (scene or {}).get("name"), _channel(t, sd)


def _channel(t: Tables, sd: dict[str, Any]) -> str | None:
    cs = t.get("calibrated_sensor", sd.get("calibrated_sensor_token"))
    sensor = t.get("sensor", (cs or {}).get("sensor_token"))
    return (sensor or {}).get("channel")


def check_sample_contents(t: Tables) -> list[str]:
    """Each sample holds one key frame per sensor channel, all at the sample's timestamp."""
    problems = []
    channels = {s.get("channel") for s in t.records["sensor"]}
    by_sample = _group(t.records["sample_data"], lambda r: r.get("sample_token"))
    for sample in t.records["sample"]:
        recs = by_sample.get(sample["token"], [])
        counts = Counter(_channel(t, r) for r in recs)
        missing = sorted(str(c) for c in channels - set(counts))
        doubled = sorted(str(c) for c, n in counts.items() if n > 1)
        if missing or doubled:
            problems.append(
                f"sample.json: {sample['token']}: channels missing {missing}, repeated {doubled}"
            )
        late = [
            r["token"]
            for r in recs
            if r.get("timestamp") != sample.get("timestamp")
            or (t.get("ego_pose", r.get("ego_pose_token")) or {}).get("timestamp")
            != r.get("timestamp")
        ]
        if late:
            problems.append(
                f"sample_data.json: {late[0]}: timestamp or its ego_pose's differs from sample {sample['token']} ({len(late)} such)"
            )
    return problems


def check_values(t: Tables) -> list[str]:
    """Unit quaternions, finite translations, camera matrices, positive sizes."""
    checks: dict[str, tuple[tuple[str, Callable[[Any], str | None]], ...]] = {
        "calibrated_sensor": (
            ("rotation", quaternion_problem),
            ("translation", translation_problem),
            ("camera_intrinsic", intrinsic_problem),
        ),
        "ego_pose": (("rotation", quaternion_problem), ("translation", translation_problem)),
        "sample_annotation": (
            ("rotation", quaternion_problem),
            ("translation", translation_problem),
            ("size", size_problem),
        ),
        "bev_map": (("rotation", quaternion_problem), ("translation", translation_problem)),
    }
    problems = []
    for table, fields in checks.items():
        for rec in t.records[table]:
            for key, check in fields:
                why = check(rec.get(key))
                if why:
                    problems.append(f"{table}.json: {rec['token']}: {why}")
    for sd in t.records["sample_data"]:
        if not all(isinstance(sd.get(k), int) and sd[k] > 0 for k in ("width", "height")):
            problems.append(
                f"sample_data.json: {sd['token']}: width/height {sd.get('width')!r}x{sd.get('height')!r} not positive"
            )
    return problems


def check_paths(t: Tables) -> list[str]:
    problems = []
    for table in ("sample_data", "bev_map", "map", "image_annotations"):
        for i, rec in enumerate(t.records[table]):
            why = path_problem(rec.get("filename"))
            if why:
                problems.append(f"{table}.json: {_label(rec, i)}: {why}")
    return problems


def check_image_annotations(t: Tables) -> list[str]:
    """2D records name their image, carry the box's category and stay inside the image."""
    problems = []
    for i, rec in enumerate(t.records["image_annotations"]):
        sd = t.get("sample_data", rec.get("sample_data_token"))
        if sd is None:
            continue
        label = _label(rec, i)
        if rec.get("filename") != sd.get("filename"):
            problems.append(
                f"image_annotations.json: {label}: filename {rec.get('filename')!r} is not {sd.get('filename')!r}"
            )
        ann = t.get("sample_annotation", rec.get("sample_annotation_token"))
        if ann is not None and rec.get("instance_token") != ann.get("instance_token"):
            problems.append(
                f"image_annotations.json: {label}: instance_token {rec.get('instance_token')!r} is not its annotation's"
            )
        inst = t.get("instance", (ann or {}).get("instance_token"))
        cat = t.get("category", (inst or {}).get("category_token"))
        if cat is not None and rec.get("category_name") != cat.get("name"):
            problems.append(
                f"image_annotations.json: {label}: category_name {rec.get('category_name')!r} is not {cat.get('name')!r}"
            )
        for key in ("bbox_corners", "tight_bbox"):
            box = rec.get(key)
            if box is not None and not _box_inside(box, sd.get("width"), sd.get("height")):
                problems.append(
                    f"image_annotations.json: {label}: {key} {box!r} outside the {sd.get('width')}x{sd.get('height')} image"
                )
    return problems


def _box_inside(box: Any, width: Any, height: Any) -> bool:
    v = _finite_vector(box, 4)
    if v is None or not isinstance(width, int) or not isinstance(height, int):
        return False
    x1, y1, x2, y2 = v
    return 0 <= x1 <= x2 <= width and 0 <= y1 <= y2 <= height


def check_splits(t: Tables) -> list[str]:
    """splits.json names every scene exactly once, in non-empty train/val/test splits."""
    if not t.splits:
        return []
    problems = []
    scenes = {s.get("name") for s in t.records["scene"]}
    seen: dict[str, list[str]] = defaultdict(list)
    for split in SPLITS:
        names = t.splits.get(split)
        if not isinstance(names, list):
            problems.append(f"splits.json: split {split!r} is not a list of scene names")
            continue
        if not names and len(scenes) >= len(SPLITS):
            problems.append(f"splits.json: split {split!r} is empty")
        for name in names:
            seen[name].append(split)
    problems += [f"splits.json: unknown split {k!r}" for k in t.splits if k not in SPLITS]
    problems += [f"splits.json: scene {n!r} is not in scene.json" for n in seen if n not in scenes]
    problems += [
        f"splits.json: scene {n!r} is in {len(s)} splits {s}" for n, s in seen.items() if len(s) > 1
    ]
    problems += [
        f"splits.json: scene {n!r} is in no split" for n in sorted(map(str, scenes - set(seen)))
    ]
    return problems


# --------------------------------------------------------------------------- files
def image_problem(path: Path, size: tuple[int, int] | None, modes: set[str] | None) -> str | None:
    """Why the image at ``path`` is unusable: missing, undecodable, truncated, wrong size or mode.

    Reads the header and the last bytes only (a JPEG must end with EOI, a PNG with IEND).
    """
    try:
        with Image.open(path) as im:
            found, fmt, mode = im.size, im.format, im.mode
    except FileNotFoundError:
        return "missing"
    except (OSError, UnidentifiedImageError, ValueError) as e:
        return f"does not decode ({e})"
    if size is not None and found != tuple(size):
        return f"size {found[0]}x{found[1]}, expected {size[0]}x{size[1]}"
    if modes is not None and mode not in modes:
        return f"pixel mode {mode}, expected {'/'.join(sorted(modes))}"
    end = {"JPEG": _JPEG_END, "PNG": _PNG_END}.get(fmt or "")
    if end is not None and not _ends_with(path, end):
        return "truncated (no end-of-image marker)"
    return None


def _ends_with(path: Path, end: bytes) -> bool:
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        f.seek(max(0, f.tell() - len(end)))
        return f.read() == end


def file_jobs(t: Tables) -> list[tuple[str, str, tuple[int, int] | None, set[str] | None]]:
    """(owner, file name, expected (width, height), allowed pixel modes) of every referenced file."""
    jobs = []
    for sd in t.records["sample_data"]:
        name = sd.get("filename")
        if path_problem(name):
            continue
        size = (sd.get("width"), sd.get("height"))
        owner = f"sample_data {sd['token']}"
        jobs.append((owner, name, size, _MODES["jpg"]))
        stem = name.rsplit(".", 1)[0]
        jobs += [(owner, f"{stem}_{kind}.png", size, _MODES[kind]) for kind in SIDECARS]
    px = t.bev.get("size_px")
    for rec in t.records["bev_map"]:
        if not path_problem(rec.get("filename")):
            jobs.append(
                (
                    f"bev_map {rec['token']}",
                    rec["filename"],
                    (px, px) if isinstance(px, int) else None,
                    {"P"},
                )
            )
    for rec in t.records["map"]:
        if not path_problem(rec.get("filename")):
            jobs.append((f"map {rec['token']}", rec["filename"], _map_size(rec), None))
    return jobs


def _map_size(rec: dict[str, Any]) -> tuple[int, int] | None:
    extent, res = rec.get("extent_m"), rec.get("resolution_m")
    if isinstance(extent, int | float) and isinstance(res, int | float) and res > 0:
        n = round(extent / res)
        return n, n
    return None


def check_files(t: Tables) -> list[str]:
    problems = []
    jobs = file_jobs(t)
    for owner, name, size, modes in tqdm(
        jobs, desc="validate files", unit="file", file=sys.stderr, delay=1.0, leave=False
    ):
        why = image_problem(t.dataroot / name, size, modes)
        if why:
            problems.append(f"{name}: {why} ({owner})")
    return problems


# --------------------------------------------------------------------------- projection
def frustum_hits(points: np.ndarray, k: np.ndarray, width: int, height: int) -> np.ndarray:
    """Which camera-frame points <float: 3, n> lie inside the image frustum: <bool: n>."""
    in_front = points[2] > _NEAR_M
    uv = view_points(points, k, normalize=True)
    return in_front & (uv[0] >= 0) & (uv[0] < width) & (uv[1] >= 0) & (uv[1] < height)


def global_to_camera(ego: dict[str, Any], cs: dict[str, Any]) -> np.ndarray:
    """4×4 transform global → camera (OpenCV axes) from an ego_pose and a calibrated_sensor."""
    ego_to_global = geometry.make_transform(ego["rotation"], ego["translation"])
    cam_to_ego = geometry.make_transform(cs["rotation"], cs["translation"])
    return geometry.invert_transform(ego_to_global @ cam_to_ego)


def check_projection(t: Tables) -> list[str]:
    """Every annotated box has its centre or a corner inside some camera frustum of its sample."""
    problems = []
    cameras = _sample_cameras(t)
    for sample_token, anns in _group(
        t.records["sample_annotation"], lambda r: r.get("sample_token")
    ).items():
        anns = [a for a in anns if _pose_ok(a) and not size_problem(a.get("size"))]
        if not anns or sample_token not in cameras:
            continue
        pts = np.concatenate([_box_points(a) for a in anns])  # [9 * m, 3] global
        seen = np.zeros(len(pts), dtype=bool)
        for to_cam, k, w, h in cameras[sample_token]:
            seen |= frustum_hits(geometry.transform_points(to_cam, pts).T, k, w, h)
        for a, hit in zip(anns, seen.reshape(len(anns), 9).any(axis=1), strict=True):
            if not hit:
                problems.append(
                    f"sample_annotation.json: {a['token']}: box projects into no camera of sample {sample_token}"
                )
    return problems


def _pose_ok(rec: dict[str, Any]) -> bool:
    return not (
        quaternion_problem(rec.get("rotation")) or translation_problem(rec.get("translation"))
    )


def _box_points(ann: dict[str, Any]) -> np.ndarray:
    """Centre and 8 corners <float: 9, 3> of an annotation's box."""
    corners = geometry.box_corners(ann["translation"], ann["size"], ann["rotation"])
    return np.concatenate([np.asarray(ann["translation"], dtype=float)[None], corners])


def _sample_cameras(t: Tables) -> dict[str, list[tuple[np.ndarray, np.ndarray, int, int]]]:
    """Per sample token: (global→camera, K, width, height) of each camera with valid records."""
    cameras: dict[str, list] = defaultdict(list)
    for sd in t.records["sample_data"]:
        ego = t.get("ego_pose", sd.get("ego_pose_token"))
        cs = t.get("calibrated_sensor", sd.get("calibrated_sensor_token"))
        sized = isinstance(sd.get("width"), int) and isinstance(sd.get("height"), int)
        if (
            ego
            and cs
            and sized
            and _pose_ok(ego)
            and _pose_ok(cs)
            and not intrinsic_problem(cs.get("camera_intrinsic"))
        ):
            k = np.asarray(cs["camera_intrinsic"], dtype=float)
            cameras[sd.get("sample_token")].append(
                (global_to_camera(ego, cs), k, sd["width"], sd["height"])
            )
    return cameras


# --------------------------------------------------------------------------- devkit and report
def check_devkit_load(t: Tables) -> list[str]:
    """The official devkit must open the dataset (it asserts on, e.g., missing map files)."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            NuScenes(version=t.version_dir.name, dataroot=str(t.dataroot), verbose=False)
    except Exception as e:  # noqa: BLE001 — any failure of the devkit's loader is the finding
        return [
            f"{t.version_dir.name}/: nuscenes-devkit cannot load the dataset: {type(e).__name__}: {e}"
        ]
    return []


#: Every check, in report order.
CHECKS: tuple[Callable[[Tables], list[str]], ...] = (
    check_fields,
    check_unique_tokens,
    check_references,
    check_chains,
    check_sample_contents,
    check_values,
    check_paths,
    check_image_annotations,
    check_splits,
    check_files,
    check_projection,
    check_devkit_load,
)


@dataclass(frozen=True)
class Report:
    """Outcome of :func:`validate`: problem lines and record counts."""

    dataroot: Path
    version: str
    problems: list[str]
    summary: dict[str, int]

    @property
    def ok(self) -> bool:
        return not self.problems

    def format(self) -> str:
        """Human-readable report: a verdict line, the counts, then up to 200 problem lines."""
        verdict = "OK" if self.ok else f"{len(self.problems)} problem(s)"
        counts = ", ".join(f"{n} {name}" for name, n in self.summary.items())
        lines = [f"validate {self.dataroot} ({self.version}): {verdict}", f"  {counts}"]
        lines += [f"  - {p}" for p in self.problems[:_MAX_LISTED]]
        if len(self.problems) > _MAX_LISTED:
            lines.append(f"  ... and {len(self.problems) - _MAX_LISTED} more")
        return "\n".join(lines)


def validate(dataroot: str | os.PathLike, version: str | None = None) -> Report:
    """Check the dataset under ``dataroot``; see :data:`CHECKS`.

    :raises DatasetError: ``dataroot`` is not a dataset at all (no version folder with tables).
    """
    root = Path(dataroot)
    version_dir = find_version_dir(root, version)
    tables, problems = load_tables(root, version_dir)
    for check in CHECKS:
        problems += check(tables)
    summary = {
        name: len(tables.records[name])
        for name in ("scene", "sample", "sample_data", "sample_annotation", "instance")
    }
    summary["files checked"] = len(file_jobs(tables))
    return Report(root, version_dir.name, problems, summary)
