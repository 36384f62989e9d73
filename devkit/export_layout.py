"""Copies of a dataset in the layout that public CoPerception-UAVs loaders read (``cpuav export``).

This toolkit stores each UAV's body pose in ``ego_pose`` and a fixed camera→body transform in
``calibrated_sensor`` (docs/dataset_format.md). The public loaders of the original AirSim release
(DVDET / Where2comm-UAV, github.com/PhyllisH/DVDET, ``src/tools/transformation.py`` and
``src/tools/convert_airsimcam_to_multiview.py``) instead read each camera's *global* pose from
``calibrated_sensor``, in AirSim conventions, and never read ``ego_pose``. Layout ``cop-uavs``
writes a copy those loaders read:

- ``calibrated_sensor``: one record per ``sample_data``; ``translation`` = camera centre in AirSim
  NED (x north, y east, z down; north = our +y, east = our +x); ``rotation`` = [w, x, y, z] of the
  AirSim camera frame (x along the optical axis, y right, z down) → NED; ``camera_intrinsic`` as
  in the source.
- ``ego_pose``: the UAV body (x forward, y right, z down) → NED, same conventions.
- ``sample_annotation``: boxes in the loader's global frame (north, east, up) = (our y, our x,
  our z), the one in which its ``global_points_to_image`` (NED z negated) projects them;
  ``size`` stays [w, l, h]; ``rotation`` maps the box's length axis onto its heading there.
- one version folder per flight altitude, ``v1.0-<altitude>m-group`` (the loader's naming), scenes
  renamed ``scene_<k>`` (its naming), ``splits.json`` per version with those names;
- ``samples/``: pictures hard-linked (copied across file systems); ``_seg.png`` rewritten with the
  vehicle classes in the colour the loader tests for (BGR [229, 90, 95]).

The copy is built in a temporary folder beside the output and renamed onto it at the end.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import struct
import tempfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coperception_uavs.core import geometry, io, schema
from coperception_uavs.core.errors import DatasetError
from coperception_uavs.core.schema import NUSCENES_TABLES
from coperception_uavs.core.tokens import make_token
from devkit import coco, layouts
from devkit.dataset import CoUAVs, pose_matrix
from devkit.index import SPLITS_FILE
from devkit.layouts import ENU_TO_NED, EXPORT_FILE, FRD_TO_FLU, FRD_TO_OPENCV

log = logging.getLogger(__name__)

SPLIT_NAMES = ("train", "val", "test")
#: The tables whose records link to poses in our frames once a dataset is read.
_POSED = ("sample_data", "sample_annotation")

#: The intrinsics DVDET hard-codes for every camera (it ignores ``camera_intrinsic``).
LOADER_INTRINSIC = np.array([[400.0, 0.0, 400.0], [0.0, 400.0, 225.0], [0.0, 0.0, 1.0]])
LOADER_IMAGE_SIZE = (800, 450)  # (width, height) it clips boxes to
#: The seg colour (cv2's BGR order) DVDET requires at a box centre to keep the box.
LOADER_VEHICLE_BGR = (229, 90, 95)


# --------------------------------------------------------------------------- pose conventions
def airsim_camera_record(cam_to_global: np.ndarray) -> tuple[list[float], list[float]]:
    """(translation, rotation [w, x, y, z]) of a camera in AirSim NED conventions.

    :param cam_to_global: <float64: 4, 4> camera (OpenCV) -> our global (ENU).
    """
    rotation = ENU_TO_NED @ cam_to_global[:3, :3] @ FRD_TO_OPENCV
    return _rounded(ENU_TO_NED @ cam_to_global[:3, 3]), _rounded(geometry.matrix_to_quat(rotation))


def airsim_body_record(ego_to_global: np.ndarray) -> tuple[list[float], list[float]]:
    """(translation, rotation [w, x, y, z]) of a UAV body (FRD) -> NED, from our body -> ENU."""
    rotation = ENU_TO_NED @ ego_to_global[:3, :3] @ FRD_TO_FLU
    return _rounded(ENU_TO_NED @ ego_to_global[:3, 3]), _rounded(geometry.matrix_to_quat(rotation))


def loader_box_record(translation: Any, rotation: Any) -> tuple[list[float], list[float]]:
    """(translation, rotation) of a box in the loader's (north, east, up) frame.

    The frame is a reflection of ours, so the box rotation is reflected on both sides: the box's
    length axis (x) keeps pointing along the vehicle's heading and the rotation stays proper.
    """
    r = geometry.quat_to_matrix(np.asarray(rotation, dtype=float))
    center, quaternion = layouts.box_from_ours(layouts.COP_UAVS, translation, r)
    return _rounded(center), _rounded(quaternion)


def _rounded(values: np.ndarray) -> list[float]:
    return [round(float(v), 9) for v in values]


def version_name(altitude_m: float) -> str:
    """The loader's version folder of one altitude: ``v1.0-40m-group``."""
    return f"v1.0-{altitude_m:g}m-group"


# --------------------------------------------------------------------------- result
@dataclass(frozen=True)
class ExportSummary:
    """What :func:`export` wrote."""

    out: Path
    layout: str
    versions: tuple[str, ...]
    flights: int
    linked: int
    copied: int
    recoloured: int = 0
    intrinsics_match_loader: bool = True

    def __str__(self) -> str:
        recoloured = f", {self.recoloured} _seg.png recoloured" if self.layout == "cop-uavs" else ""
        text = (
            f"exported {self.flights} flights to {self.out} in layout {self.layout} "
            f"(versions: {', '.join(self.versions)}; files: {self.linked} hard-linked, "
            f"{self.copied} copied{recoloured})"
        )
        if not self.intrinsics_match_loader:
            text += (
                "; note: the cameras are not 800x450 at 90 deg hfov, while DVDET assumes that "
                "fixed K and ignores camera_intrinsic"
            )
        return text


# --------------------------------------------------------------------------- export
@dataclass(frozen=True)
class ExportOptions:
    """``coco_box``: the ``bbox`` of layout coco (:data:`devkit.coco.BOX_KINDS`);
    ``copy_files``: copy the pictures instead of hard-linking them."""

    coco_box: str = "tight"
    copy_files: bool = False


def export(
    dataroot: str | Path,
    out: str | Path,
    layout: str = "cop-uavs",
    version: str | None = None,
    options: ExportOptions | None = None,
) -> ExportSummary:
    """Write a copy of dataset ``dataroot`` into the new directory ``out`` in ``layout``.

    :raises DatasetError: an unknown layout, ``out`` not empty or inside the dataset, or a
        dataset that does not open.
    """
    if layout not in LAYOUTS:
        raise DatasetError(f"unknown layout {layout!r} (have: {', '.join(LAYOUTS)})")
    ds = CoUAVs(dataroot, version=version)
    out = Path(out).absolute()
    _check_out(ds.dataroot, out)
    with _staging_dir(out) as staging:
        summary = LAYOUTS[layout](ds, staging, options or ExportOptions())
    return ExportSummary(out=out, layout=layout, **summary)


def _check_out(dataroot: Path, out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out} exists and is not an empty directory; export writes a new one")
    resolved = out.resolve()
    if resolved.is_relative_to(dataroot) or dataroot.is_relative_to(resolved):
        raise DatasetError(f"{out} overlaps the dataset {dataroot}; export writes elsewhere")


def _umask_dir_mode() -> int:
    """0o777 under the process umask: what ``mkdir`` would have given (mkdtemp gives 0o700)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o777 & ~umask


_DIR_MODE = _umask_dir_mode()


@contextlib.contextmanager
def _staging_dir(out: Path) -> Iterator[Path]:
    """A temporary folder beside ``out``, renamed onto it on success and removed on failure."""
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=io.TMP_SUFFIX, dir=out.parent))
    try:
        yield staging
        os.chmod(staging, _DIR_MODE)
        if out.exists():
            out.rmdir()  # empty, checked before
        os.replace(staging, out)
    finally:
        if staging.exists():
            shutil.rmtree(staging)


def _export_cop_uavs(ds: CoUAVs, staging: Path, options: ExportOptions) -> dict[str, Any]:
    """Layout ``cop-uavs`` (module docstring); returns the fields of :class:`ExportSummary`."""
    _check_seg_sidecars(ds)
    tables = tables_in_our_frames(ds)
    tables["sample_data"] = _keyframes_only(tables["sample_data"])
    cam_to_global = {
        view.sample_data_token: view.cam_to_global
        for sample in tables["sample"]
        for agent in ds.agents(sample["token"])
        for view in agent.cameras.values()
    }
    new_names = {scene["name"]: f"scene_{k}" for k, scene in enumerate(tables["scene"])}
    split_of = {new_names[name]: split for split in SPLIT_NAMES for name in ds.split(split)}
    groups: dict[float, set[str]] = {}
    for flight in ds.flights:
        groups.setdefault(flight.altitude_m, set()).add(flight.token)
    versions = tuple(version_name(altitude) for altitude in sorted(groups))
    for version, altitude in zip(versions, sorted(groups), strict=True):
        group = _group_tables(tables, groups[altitude])
        group.update(_loader_poses(group, tables, cam_to_global))
        group["sample_annotation"] = [_loader_annotation(a) for a in group["sample_annotation"]]
        group["scene"] = [{**s, "name": new_names[s["name"]]} for s in group["scene"]]
        _write_version(staging / version, group, ds, new_names, split_of)
    place = _copy if options.copy_files else _link_or_copy
    counts = _write_pictures(ds, tables["sample_data"], tables["map"], staging, place)
    match = _intrinsics_match_loader(tables)
    if not match:
        log.info("cameras differ from the loader's fixed K %s", LOADER_INTRINSIC.tolist())
    return {
        "versions": versions,
        "flights": len(tables["scene"]),
        **counts,
        "intrinsics_match_loader": match,
    }


def _keyframes_only(sample_data: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The keyframes, chained per camera without the sweeps between them (the public loaders
    read keyframes only)."""
    keyframes = [{**sd, "prev": "", "next": ""} for sd in sample_data if sd["is_key_frame"]]
    by_camera: dict[str, list[dict[str, Any]]] = {}
    for sd in keyframes:
        by_camera.setdefault(sd["calibrated_sensor_token"], []).append(sd)
    for chain in by_camera.values():
        chain.sort(key=lambda sd: sd["timestamp"])
        for prev, nxt in zip(chain, chain[1:], strict=False):
            prev["next"], nxt["prev"] = nxt["token"], prev["token"]
    return keyframes


def tables_in_our_frames(ds: CoUAVs) -> dict[str, list[dict[str, Any]]]:
    """The 13 tables of ``ds`` as its files hold them, but with every pose as ``ds`` reads it,
    in our frames (:func:`devkit.layouts.convert_to_ours`): ``ego_pose`` (a UAV3D dataset gets
    the body poses derived from its cameras), the ``sample_data`` links to them, and the
    boxes and visibility of ``sample_annotation``. ``calibrated_sensor`` keeps the source's
    records: the writers take the camera poses from ``ds.agents``."""
    tables = {name: io.read_json(ds.table_root / f"{name}.json") for name in NUSCENES_TABLES}
    read = {name: {r["token"]: r for r in getattr(ds.nusc, name)} for name in _POSED}
    source_egos = {r["token"]: r for r in tables["ego_pose"]}
    pose_keys = ("token", "timestamp", "translation", "rotation")
    tables["ego_pose"] = [
        {**source_egos.get(r["token"], {}), **{k: r[k] for k in pose_keys}}
        for r in ds.nusc.ego_pose
    ]
    tables["sample_data"] = [
        {**sd, "ego_pose_token": read["sample_data"][sd["token"]]["ego_pose_token"]}
        for sd in tables["sample_data"]
    ]
    box_keys = ("translation", "rotation", "visibility_token")
    tables["sample_annotation"] = [
        {**a, **{k: read["sample_annotation"][a["token"]][k] for k in box_keys}}
        for a in tables["sample_annotation"]
    ]
    return tables


def _check_seg_sidecars(ds: CoUAVs) -> None:
    """Refuse, before writing anything, a dataset without the ``_seg.png`` beside each image
    (the loader keeps a box only where its seg image shows a vehicle); sweeps have none and are
    not exported."""
    for sd in (sd for sd in ds.nusc.sample_data if sd["is_key_frame"]):
        seg = ds.resolve(_sidecar(str(sd["filename"]), "seg"))
        if not seg.is_file():
            raise DatasetError(
                f"{seg} is missing: layout cop-uavs needs the _seg.png of every image, which "
                f"this {ds.layout} dataset lacks; cannot export"
            )


def _intrinsics_match_loader(tables: dict[str, list]) -> bool:
    """Whether every camera has the image size and K that DVDET hard-codes."""
    sizes = {(sd["width"], sd["height"]) for sd in tables["sample_data"]}
    return sizes == {LOADER_IMAGE_SIZE} and all(
        np.allclose(c["camera_intrinsic"], LOADER_INTRINSIC) for c in tables["calibrated_sensor"]
    )


def _group_tables(tables: dict[str, list], scene_tokens: set[str]) -> dict[str, list]:
    """The records of the flights ``scene_tokens`` (shared tables kept whole)."""
    scenes = [s for s in tables["scene"] if s["token"] in scene_tokens]
    log_tokens = {s["log_token"] for s in scenes}
    samples = [s for s in tables["sample"] if s["scene_token"] in scene_tokens]
    sample_tokens = {s["token"] for s in samples}
    sample_data = [sd for sd in tables["sample_data"] if sd["sample_token"] in sample_tokens]
    annotations = [a for a in tables["sample_annotation"] if a["sample_token"] in sample_tokens]
    instance_tokens = {a["instance_token"] for a in annotations}
    maps = [
        {**m, "log_tokens": [t for t in m["log_tokens"] if t in log_tokens]}
        for m in tables["map"]
        if log_tokens.intersection(m["log_tokens"])
    ]
    return {
        **{name: tables[name] for name in ("attribute", "category", "sensor", "visibility")},
        "log": [r for r in tables["log"] if r["token"] in log_tokens],
        "map": maps,
        "scene": scenes,
        "sample": samples,
        "sample_data": sample_data,
        "sample_annotation": annotations,
        "instance": [r for r in tables["instance"] if r["token"] in instance_tokens],
    }


def _loader_poses(
    group: dict[str, list], tables: dict[str, list], cam_to_global: dict[str, np.ndarray]
) -> dict[str, list]:
    """New ``calibrated_sensor`` (one per sample_data), ``ego_pose`` and ``sample_data``."""
    source_calib = {c["token"]: c for c in tables["calibrated_sensor"]}
    calibrated, sample_data = [], []
    for sd in group["sample_data"]:
        translation, rotation = airsim_camera_record(cam_to_global[sd["token"]])
        source = source_calib[sd["calibrated_sensor_token"]]
        token = make_token(0, "cop-uavs/calibrated_sensor", sd["token"])
        calibrated.append(
            {**source, "token": token, "translation": translation, "rotation": rotation}
        )
        sample_data.append({**sd, "calibrated_sensor_token": token})
    ego_tokens = {sd["ego_pose_token"] for sd in group["sample_data"]}
    egos = []
    for record in tables["ego_pose"]:
        if record["token"] in ego_tokens:
            translation, rotation = airsim_body_record(pose_matrix(record))
            egos.append({**record, "translation": translation, "rotation": rotation})
    return {"calibrated_sensor": calibrated, "sample_data": sample_data, "ego_pose": egos}


def _loader_annotation(record: dict[str, Any]) -> dict[str, Any]:
    translation, rotation = loader_box_record(record["translation"], record["rotation"])
    return {**record, "translation": translation, "rotation": rotation}


def _write_version(
    folder: Path,
    group: dict[str, list],
    ds: CoUAVs,
    new_names: dict[str, str],
    split_of: dict[str, str],
) -> None:
    """The 13 tables, ``splits.json`` (new scene names) and ``export.json`` of one version."""
    for name in NUSCENES_TABLES:
        io.write_json(folder / f"{name}.json", group[name])
    names = [s["name"] for s in group["scene"]]
    splits = {split: [n for n in names if split_of.get(n) == split] for split in SPLIT_NAMES}
    io.write_json(folder / SPLITS_FILE, splits)
    old_names = {new: old for old, new in new_names.items()}
    io.write_json(
        folder / EXPORT_FILE,
        {
            "layout": "cop-uavs",
            "reader": "github.com/PhyllisH/DVDET src/tools/convert_airsimcam_to_multiview.py",
            "source": {"dataroot": str(ds.dataroot), "version": ds.version},
            "scenes": {n: old_names[n] for n in names},
            "calibrated_sensor": "camera -> NED: x optical axis, y right, z down; per sample_data",
            "ego_pose": "UAV body -> NED: x forward, y right, z down",
            "sample_annotation": "global (north, east, up) = (our y, our x, our z)",
        },
    )


# --------------------------------------------------------------------------- pictures
def _write_pictures(
    ds: CoUAVs, sample_data: list[dict], maps: list[dict], staging: Path, place: coco.Place
) -> dict[str, int]:
    """Link each camera image, its instance and depth sidecars and the town maps; recolour its
    ``_seg.png``. Returns the counts ``linked``, ``copied`` (links refused), ``recoloured``."""
    counts = {"linked": 0, "copied": 0, "recoloured": 0}
    optional = [m["filename"] for m in maps]
    for sd in sample_data:
        image, seg = str(sd["filename"]), _sidecar(str(sd["filename"]), "seg")
        (image_src, image_dst), (seg_src, seg_dst) = (_paths(ds, n, staging) for n in (image, seg))
        for src in (image_src, seg_src):
            if not src.is_file():
                raise DatasetError(f"{src} is missing; cannot export")
        counts["linked" if place(image_src, image_dst) else "copied"] += 1
        _recolour_seg(seg_src, seg_dst)
        counts["recoloured"] += 1
        optional += [_sidecar(image, "inst"), _sidecar(image, "depth")]
    for src, dst in (_paths(ds, name, staging) for name in optional):
        if src.is_file():
            counts["linked" if place(src, dst) else "copied"] += 1
    return counts


def _paths(ds: CoUAVs, name: str, staging: Path) -> tuple[Path, Path]:
    """(source, destination) of a record's file name; both provably inside their roots."""
    src = ds.resolve(name)
    return src, staging / src.relative_to(ds.dataroot)


def _sidecar(image: str, kind: str) -> str:
    """``samples/C/x.jpg`` -> ``samples/C/x_<kind>.png`` (docs/dataset_format.md)."""
    return image.rsplit(".", 1)[0] + f"_{kind}.png"


def _link_or_copy(src: Path, dst: Path) -> bool:
    """Hard-link ``src`` to ``dst`` (True), or copy it where links are refused (False)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
        return True
    except OSError:
        return _copy(src, dst)


def _copy(src: Path, dst: Path) -> bool:
    """Copy ``src`` to ``dst`` (False: not a link)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src, dst)
    return False


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _recolour_seg(src: Path, dst: Path) -> None:
    """Copy a palette ``_seg.png`` with the vehicle classes' palette entries set to the loader's
    vehicle colour; only the PLTE chunk changes (the pixel data are not re-encoded)."""
    data = src.read_bytes()
    if not data.startswith(_PNG_SIGNATURE):
        raise DatasetError(f"{src} is not a PNG file")
    r, g, b = LOADER_VEHICLE_BGR[::-1]
    chunks, pos = [_PNG_SIGNATURE], len(_PNG_SIGNATURE)
    while pos + 8 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], bytearray(data[pos + 8 : pos + 8 + length])
        if kind == b"PLTE":
            for class_id in schema.VEHICLE_SEMANTIC_IDS:
                if 3 * class_id + 3 <= len(body):
                    body[3 * class_id : 3 * class_id + 3] = bytes((r, g, b))
        crc = struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
        chunks.append(struct.pack(">I", len(body)) + kind + bytes(body) + crc)
        pos += 12 + length
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(b"".join(chunks))


#: Layout name -> writer of its tables and pictures into a staging folder.
def _export_coco(ds: CoUAVs, staging: Path, options: ExportOptions) -> dict[str, Any]:
    place = _copy if options.copy_files else _link_or_copy
    return coco.write_coco(ds, staging, options.coco_box, place)


LAYOUTS: dict[str, Callable[[CoUAVs, Path, ExportOptions], dict[str, Any]]] = {
    "cop-uavs": _export_cop_uavs,
    "coco": _export_coco,
}
