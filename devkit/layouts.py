"""The dataset layouts the reading side understands, and their poses converted to ours on read.

Three layouts hold nuScenes tables (docs/devkit.md, "Training on the public releases"):

- ``couavs``, ours: ``ego_pose`` = UAV body (x forward, y left, z up) -> global (east, north,
  up); ``calibrated_sensor`` = camera (OpenCV) -> body, one record per rig camera; channels
  ``CAM_<DIR>_id_<k>``; extension tables (splits.json, image_annotations.json, uav.json, ...).
- ``cop-uavs``, the public CoPerception-UAVs release as the DVDET / Where2comm-UAV loaders read
  it (and as ``cpuav export --layout cop-uavs`` writes it): ``calibrated_sensor`` = each camera's
  *global* pose in AirSim conventions (camera x along the optical axis, y right, z down -> NED),
  one record per sample_data; ``ego_pose`` = UAV body (forward, right, down) -> NED; boxes in
  (north, east, up); channels ``CAM_<DIR>_id_<k>``.
- ``uav3d``, the UAV3D release (CARLA): ``calibrated_sensor`` = each camera's global pose, its
  rotation the quaternion of CARLA's (roll, pitch, yaw) of the camera body (x forward, y right,
  z up) in CARLA's left-handed world (x, y, z up), the convention its converter
  (``tools/data_converter/uav_converter.py``, ``get_matrix``) decodes; ``ego_pose`` unused
  by it; boxes in the CARLA world; channels ``CAMERA_<DIR>_id_<k>``; scenes ``scene_<NNNN>``
  split by the rule its converter lists (index mod 20 in {1, 3, 5}: val, {11, 13, 15}: test).

:func:`convert_to_ours` rewrites a loaded ``NuScenes``'s pose records, once, so that every query
above it (``CoUAVs``, the torch dataset, evaluation) sees our frames only.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.errors import DatasetError
from coperception_uavs.core.tokens import make_token
from devkit.version_folder import find_version_dir

log = logging.getLogger(__name__)

OURS, COP_UAVS, UAV3D = "couavs", "cop-uavs", "uav3d"
LAYOUT_NAMES: tuple[str, ...] = (OURS, COP_UAVS, UAV3D)
EXPORT_FILE = "export.json"

#: v_ned = ENU_TO_NED @ v_enu (our global frame is east-north-up; a proper rotation).
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: v_flu = FRD_TO_FLU @ v_frd: AirSim body (forward, right, down) -> our body (forward, left, up).
FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])
#: v_opencv = FRD_TO_OPENCV @ v_frd: AirSim camera (x optical axis, y right, z down) -> OpenCV.
FRD_TO_OPENCV = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
#: v_loader = ENU_TO_LOADER @ v_enu: the DVDET loader's global frame (north, east, up).
ENU_TO_LOADER = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: Reflects a box's own y axis; with a reflected world it keeps the box rotation proper.
BOX_FLIP = np.diag([1.0, -1.0, 1.0])
#: v_ours = CARLA_TO_OURS @ v_carla: CARLA's left-handed world (x, y, z up) -> right-handed.
CARLA_TO_OURS = np.diag([1.0, -1.0, 1.0])
#: v_opencv = CARLA_CAM_TO_OPENCV @ v_body: CARLA camera body (forward, right, up) -> OpenCV.
CARLA_CAM_TO_OPENCV = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])

_CHANNEL = re.compile(r"^(CAM|CAMERA)_([A-Z]+)_id_(\d+)$")
_UAV3D_SCENE = re.compile(r"^scene_(\d+)$")
_GIMBAL_LOCK = 1e-6
_UAV3D_VAL, _UAV3D_TEST = frozenset((1, 3, 5)), frozenset((11, 13, 15))

#: Our extension tables and what needs each; a dataset without one still loads.
EXTENSIONS: dict[str, str] = {
    "image_annotations.json": "per-camera 2D boxes and visible fractions (visible_boxes, "
    "collaboration potential, COCO export)",
    "bev_map.json": "BEV semantic maps",
    "semantic.json": "semantic class names",
    "uav.json": "rig description",
    "generation.json": "generation config",
}


#: Per layout: the files besides the 13 tables that a dataset of it must hold (``splits.json``
#: and our extension tables; UAV3D's splits follow from its scene names) ...
REQUIRED_FILES: dict[str, tuple[str, ...]] = {
    OURS: ("splits.json", *(n for n in EXTENSIONS if n != "generation.json")),
    COP_UAVS: ("splits.json",),
    UAV3D: (),
}
#: ... the image sidecars (``_<kind>.png`` beside each image) it must hold (the cop-uavs loaders
#: read ``_seg.png``; others are checked where present) ...
REQUIRED_SIDECARS: dict[str, tuple[str, ...]] = {
    OURS: ("seg", "inst", "depth"),
    COP_UAVS: ("seg",),
    UAV3D: (),
}
#: ... and the split names of its splits.json (ours: the names the nuScenes devkit resolves,
#: :data:`coperception_uavs.core.schema.SPLIT_FILE_NAMES`; an export writes the plain ones).
SPLIT_KEYS: dict[str, tuple[str, ...]] = {
    OURS: tuple(schema.SPLIT_FILE_NAMES.values()),
    COP_UAVS: tuple(schema.SPLIT_FILE_NAMES),
    UAV3D: tuple(schema.SPLIT_FILE_NAMES),
}


# --------------------------------------------------------------------------- channels
def parse_channel(channel: str) -> tuple[str, int]:
    """``CAM_FRONT_id_2`` or ``CAMERA_FRONT_id_2`` -> ``("FRONT", 2)``.

    :raises DatasetError: not a rig camera channel.
    """
    match = _CHANNEL.match(channel)
    if match is None or match.group(2) not in schema.DIRECTIONS:
        raise DatasetError(f"not a rig camera channel: {channel!r}")
    return match.group(2), int(match.group(3))


# --------------------------------------------------------------------------- detection
def evidence(table_root: Path, channels: Iterable[str]) -> tuple[str | None, str]:
    """(layout, why): the layout that the data of a version folder settle, with the fact that
    settles it, or (None, what was seen) where they leave it open.

    Our extension tables (:data:`EXTENSIONS`) settle ``couavs``; an ``export.json`` names
    the layout an export wrote; ``CAMERA_*`` channels settle ``uav3d``. ``CAM_*`` channels alone
    fit ``cop-uavs`` and ours (without its extension tables) both.

    :raises DatasetError: an ``export.json`` that does not read.
    """
    for name in EXTENSIONS:
        if (table_root / name).is_file():
            return OURS, f"it has our extension table {name}"
    export = table_root / EXPORT_FILE
    if export.is_file():
        try:
            layout = json.loads(export.read_text(encoding="utf-8")).get("layout")
        except (OSError, ValueError, AttributeError) as e:
            raise DatasetError(f"{export}: cannot read: {e}") from e
        if layout in LAYOUT_NAMES:
            return layout, f"its {EXPORT_FILE} says {layout}"
    prefixes = _prefixes(channels)
    if prefixes == {"CAMERA"}:
        return UAV3D, "its camera channels are CAMERA_*"
    return None, f"camera channels {', '.join(p + '_*' for p in sorted(prefixes)) or 'none'}"


def _prefixes(channels: Iterable[str]) -> set[str]:
    """``{"CAM"}``, ``{"CAMERA"}``, both or none: the prefixes of the rig camera channels."""
    return {c.split("_", 1)[0] for c in channels if _CHANNEL.match(c)}


def detect(table_root: Path, channels: Iterable[str]) -> str:
    """The layout of a version folder: the one :func:`evidence` settles, else ``cop-uavs`` if
    its channels are ``CAM_*``."""
    channels = set(channels)
    layout, seen = evidence(table_root, channels)
    if layout is not None:
        return layout
    if _prefixes(channels) == {"CAM"}:
        return COP_UAVS
    raise DatasetError(
        f"{table_root}: cannot tell its layout ({seen}); "
        f"name it with --layout ({', '.join(LAYOUT_NAMES)})"
    )


def resolve(table_root: Path, channels: Iterable[str], layout: str | None) -> str:
    """``layout`` checked against the data, or the one :func:`detect` finds (``layout`` None).

    :raises DatasetError: an unknown name, or a named layout that the data contradict (the line
        names the layout detected and why); ``CAM_*`` channels rule out ``uav3d`` and
        ``CAMERA_*`` every other layout.
    """
    if not layout:
        return detect(table_root, channels)
    check_layout(layout)
    channels = set(channels)
    settled, why = evidence(table_root, channels)
    if settled is None and layout == UAV3D and "CAM" in _prefixes(channels):
        settled, why = COP_UAVS, "its camera channels are CAM_*, not UAV3D's CAMERA_*"
    if settled is not None and settled != layout:
        raise DatasetError(
            f"--layout {layout} contradicts {table_root}: detected {settled} ({why}); "
            "leave --layout out to use the detected one"
        )
    return layout


def check_layout(name: str) -> str:
    """``name`` if it is one of :data:`LAYOUT_NAMES`.

    :raises DatasetError: an unknown layout.
    """
    if name not in LAYOUT_NAMES:
        raise DatasetError(f"unknown layout {name!r} (have: {', '.join(LAYOUT_NAMES)})")
    return name


def of_dataset(dataroot: str | Path, version: str | None, layout: str | None) -> tuple[str, bool]:
    """(layout, named): ``layout`` checked against the data (:func:`resolve`), or the one
    detected, from the version's sensor table alone (no other table is loaded), so that a
    command reports it up front.

    :raises DatasetError: an unknown name, a name the data contradict, not a dataset, or a
        layout that cannot be told.
    """
    if layout:
        check_layout(layout)
    table_root = find_version_dir(dataroot, version)
    sensor = table_root / "sensor.json"
    try:
        channels = {s["channel"] for s in json.loads(sensor.read_text(encoding="utf-8"))}
    except (OSError, ValueError, TypeError, KeyError) as e:
        raise DatasetError(f"{sensor}: cannot read its camera channels: {e}") from e
    return resolve(table_root, channels, layout), bool(layout)


def unavailable(table_root: Path) -> list[str]:
    """The features of :data:`EXTENSIONS` whose table is missing from ``table_root``."""
    return [what for name, what in EXTENSIONS.items() if not (table_root / name).is_file()]


# --------------------------------------------------------------------------- categories
def uav3d_category(name: str) -> str | None:
    """The category a UAV3D box reads as: one of our detection classes unchanged, any other
    ``vehicle.*`` name as ``vehicle.car`` (UAV3D's converter maps every category whose name
    starts with ``vehicle`` to its one class, car), None for any other name (dropped)."""
    if name in schema.DETECTION_CLASSES:
        return name
    return "vehicle.car" if name.split(".", 1)[0] == "vehicle" else None


def _map_uav3d_categories(nusc: Any) -> None:
    """Each box's ``category_name`` by :func:`uav3d_category`; the boxes of unknown categories
    leave their samples, with one warning that counts them."""
    dropped: Counter[str] = Counter()
    for ann in nusc.sample_annotation:
        mapped = uav3d_category(ann["category_name"])
        if mapped is None:
            dropped[ann["category_name"]] += 1
        else:
            ann["category_name"] = mapped
    if not dropped:
        return
    for sample in nusc.sample:
        sample["anns"] = [
            t
            for t in sample["anns"]
            if nusc.get("sample_annotation", t)["category_name"] not in dropped
        ]
    names = ", ".join(f"{name} ({n})" for name, n in sorted(dropped.items()))
    log.warning(
        "%d UAV3D boxes dropped: their categories map to no detection class "
        "(only vehicle.* do): %s",
        sum(dropped.values()),
        names,
    )


# --------------------------------------------------------------------------- splits
def uav3d_split(scene_name: str) -> str | None:
    """The split UAV3D's converter gives ``scene_<NNNN>`` (None for other names)."""
    match = _UAV3D_SCENE.match(scene_name)
    if match is None:
        return None
    rest = int(match.group(1)) % 20
    return "val" if rest in _UAV3D_VAL else "test" if rest in _UAV3D_TEST else "train"


def derived_splits(scene_names: Iterable[str]) -> dict[str, list[str]]:
    """``{train, val, test}`` of UAV3D scene names by :func:`uav3d_split`."""
    splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for name in scene_names:
        split = uav3d_split(name)
        if split is not None:
            splits[split].append(name)
    return splits


# --------------------------------------------------------------------------- pose conventions
def _rigid(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, translation
    return out


def airsim_camera_to_ours(translation: Any, rotation: Any) -> np.ndarray:
    """<4, 4> camera (OpenCV) -> our global, of a camera record in AirSim NED conventions."""
    r = ENU_TO_NED.T @ geometry.quat_to_matrix(np.asarray(rotation, float)) @ FRD_TO_OPENCV.T
    return _rigid(r, ENU_TO_NED.T @ np.asarray(translation, float))


def airsim_body_to_ours(translation: Any, rotation: Any) -> np.ndarray:
    """<4, 4> our UAV body -> our global, of a UAV body (FRD) -> NED record."""
    r = ENU_TO_NED.T @ geometry.quat_to_matrix(np.asarray(rotation, float)) @ FRD_TO_FLU.T
    return _rigid(r, ENU_TO_NED.T @ np.asarray(translation, float))


def loader_box_to_ours(translation: Any, rotation: Any) -> tuple[np.ndarray, np.ndarray]:
    """(centre, rotation <3, 3>) in our frame of a box in DVDET's (north, east, up) frame."""
    r = ENU_TO_LOADER.T @ geometry.quat_to_matrix(np.asarray(rotation, float)) @ BOX_FLIP
    return ENU_TO_LOADER.T @ np.asarray(translation, float), r


def carla_rotation(quaternion: Any) -> np.ndarray:
    """<3, 3> CARLA's rotation matrix (its ``get_matrix``) of a UAV3D quaternion.

    The quaternion is the standard one of (roll about x, pitch about y, yaw about z) that CARLA
    reports; CARLA builds its matrix from those angles with pitch and roll of opposite sign
    (its world is left-handed), i.e. ``Rz(yaw) Ry(-pitch) Rx(-roll)``.
    """
    roll, pitch, yaw = _xyz_euler(geometry.quat_to_matrix(np.asarray(quaternion, float)))
    return geometry.rpy_to_matrix(-roll, -pitch, yaw)


def _xyz_euler(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with ``r = Rz(yaw) Ry(pitch) Rx(roll)``, decomposed as transforms3d's
    ``quat2euler`` (axes ``sxyz``, the converter's call) does: at gimbal lock (a nadir camera)
    yaw is 0 and roll takes the turn about the vertical. Its threshold is 4 machine epsilons;
    this one is 1e-6, as below that the decomposition is only rounding noise."""
    cos_pitch = math.hypot(r[0, 0], r[1, 0])
    pitch = math.atan2(-r[2, 0], cos_pitch)
    if cos_pitch > _GIMBAL_LOCK:
        return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])
    return math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0


def carla_camera_to_ours(translation: Any, rotation: Any) -> np.ndarray:
    """<4, 4> camera (OpenCV) -> our global, of a UAV3D calibrated_sensor record."""
    r = CARLA_TO_OURS @ carla_rotation(rotation) @ CARLA_CAM_TO_OPENCV.T
    return _rigid(r, CARLA_TO_OURS @ np.asarray(translation, float))


def carla_box_to_ours(translation: Any, rotation: Any) -> tuple[np.ndarray, np.ndarray]:
    """(centre, rotation <3, 3>) in our frame of a UAV3D box (reflected on both sides, so the
    box's length axis keeps pointing along the vehicle's heading)."""
    r = CARLA_TO_OURS @ carla_rotation(rotation) @ CARLA_TO_OURS
    return CARLA_TO_OURS @ np.asarray(translation, float), r


def box_to_ours(layout: str, translation: Any, rotation: Any) -> tuple[np.ndarray, np.ndarray]:
    """(centre, rotation <3, 3>) in our frame of a sample_annotation box of ``layout``."""
    if layout == COP_UAVS:
        return loader_box_to_ours(translation, rotation)
    if layout == UAV3D:
        return carla_box_to_ours(translation, rotation)
    return np.asarray(translation, float), geometry.quat_to_matrix(np.asarray(rotation, float))


def box_from_ours(layout: str, centre: Any, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation, quaternion [w, x, y, z]) that ``layout`` stores for a box at ``centre`` with
    rotation <3, 3> in our frame: the inverse of :func:`box_to_ours`."""
    centre, rotation = np.asarray(centre, float), np.asarray(rotation, float)
    if layout == COP_UAVS:
        r = ENU_TO_LOADER @ rotation @ BOX_FLIP
        return ENU_TO_LOADER @ centre, geometry.matrix_to_quat(r)
    if layout == UAV3D:
        roll, pitch, yaw = _xyz_euler(CARLA_TO_OURS @ rotation @ CARLA_TO_OURS)
        quaternion = geometry.matrix_to_quat(geometry.rpy_to_matrix(-roll, -pitch, yaw))
        return CARLA_TO_OURS @ centre, quaternion
    return centre, geometry.matrix_to_quat(rotation)


def detections_from_ours(records: Iterable[dict[str, Any]], layout: str) -> list[dict[str, Any]]:
    """nuScenes detection results (``translation``, ``rotation`` [w, x, y, z] in our global
    frame) placed as ``layout`` stores its boxes (:func:`box_from_ours`), so that they compare
    with that layout's ``sample_annotation`` as written."""
    if layout == OURS:
        return list(records)
    out = []
    for record in records:
        rotation = geometry.quat_to_matrix(np.asarray(record["rotation"], float))
        centre, quaternion = box_from_ours(layout, record["translation"], rotation)
        out.append({**record, "translation": centre.tolist(), "rotation": quaternion.tolist()})
    return out


def predictions_in_ours(payload: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The ``results`` of a detection-results file (what ``cpuav evaluate`` writes) in our frame:
    the inverse of :func:`detections_from_ours` for the layout its ``meta.layout`` names (ours
    where it names none).

    :raises DatasetError: an unknown layout; KeyError, TypeError: not such a file.
    """
    layout = check_layout(payload.get("meta", {}).get("layout", OURS))
    results: dict[str, list[dict[str, Any]]] = payload["results"]
    if layout == OURS:
        return results
    out: dict[str, list[dict[str, Any]]] = {}
    for token, records in results.items():
        out[token] = []
        for record in records:
            centre, rotation = box_to_ours(layout, record["translation"], record["rotation"])
            quaternion = geometry.matrix_to_quat(rotation)
            out[token].append(
                {**record, "translation": centre.tolist(), "rotation": quaternion.tolist()}
            )
    return out


def body_from_cameras(cam_to_global: dict[str, np.ndarray]) -> np.ndarray:
    """<4, 4> a UAV body pose from its cameras' global poses (UAV3D records none it uses):
    origin at the BOTTOM camera (else the mean camera centre), x along the FRONT camera's
    optical axis on the ground plane (else the BOTTOM image's up direction), z up."""
    bottom = cam_to_global.get("BOTTOM")
    origin = (bottom if bottom is not None else np.mean(list(cam_to_global.values()), 0))[:3, 3]
    if "FRONT" in cam_to_global:
        forward = cam_to_global["FRONT"][:3, 2]
    elif bottom is not None:
        forward = -bottom[:3, 1]
    else:
        forward = np.array([1.0, 0.0, 0.0])
    return _rigid(geometry.rot_z(math.atan2(forward[1], forward[0])), origin)


# --------------------------------------------------------------------------- conversion
def convert_to_ours(nusc: Any, layout: str) -> None:
    """Rewrite, in place and once, the pose records of a loaded ``NuScenes`` of ``layout`` into
    our frames (ego_pose: body -> global, calibrated_sensor: camera -> body, boxes global).

    :raises DatasetError: a camera record shared by sample_data of different poses.
    """
    if layout == OURS:
        return
    cam_to_global = {
        sd["token"]: camera_pose(
            layout, nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        )
        for sd in nusc.sample_data
    }
    if layout == COP_UAVS:
        for record in nusc.ego_pose:
            _set_pose(record, airsim_body_to_ours(record["translation"], record["rotation"]))
    else:
        _uav3d_bodies(nusc, cam_to_global)
    _camera_records(nusc, cam_to_global)
    for ann in nusc.sample_annotation:
        centre, rotation = box_to_ours(layout, ann["translation"], ann["rotation"])
        ann["translation"] = centre.tolist()
        ann["rotation"] = geometry.matrix_to_quat(rotation).tolist()
        if layout == UAV3D and not ann.get("visibility_token"):
            ann["visibility_token"] = "4"  # UAV3D leaves it empty: count every box as visible
    if layout == UAV3D:
        _map_uav3d_categories(nusc)


def camera_pose(layout: str, calib: dict[str, Any]) -> np.ndarray:
    """<4, 4> camera (OpenCV) -> our global of a ``calibrated_sensor`` record of ``cop-uavs`` or
    ``uav3d`` (both hold each camera's global pose)."""
    if layout == COP_UAVS:
        return airsim_camera_to_ours(calib["translation"], calib["rotation"])
    return carla_camera_to_ours(calib["translation"], calib["rotation"])


def _set_pose(record: dict[str, Any], pose: np.ndarray) -> None:
    record["translation"] = pose[:3, 3].tolist()
    record["rotation"] = geometry.matrix_to_quat(pose[:3, :3]).tolist()


def _uav3d_bodies(nusc: Any, cam_to_global: dict[str, np.ndarray]) -> None:
    """New ego_pose records, one per (sample, UAV), from each UAV's cameras."""
    for sample in nusc.sample:
        by_uav: dict[int, dict[str, str]] = {}
        for channel, sd_token in sample["data"].items():
            direction, uav = parse_channel(channel)
            by_uav.setdefault(uav, {})[direction] = sd_token
        for uav, views in by_uav.items():
            body = body_from_cameras({d: cam_to_global[t] for d, t in views.items()})
            token = make_token(0, "uav3d/ego_pose", f"{sample['token']}/{uav}")
            record = {"token": token, "timestamp": sample["timestamp"]}
            _set_pose(record, body)
            _add_record(nusc, "ego_pose", record)
            for sd_token in views.values():
                nusc.get("sample_data", sd_token)["ego_pose_token"] = token


def _camera_records(nusc: Any, cam_to_global: dict[str, np.ndarray]) -> None:
    """calibrated_sensor rewritten as camera -> body of its sample_data's (converted) ego."""
    done: dict[str, np.ndarray] = {}
    for sd in nusc.sample_data:
        calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ego = nusc.get("ego_pose", sd["ego_pose_token"])
        cam_to_ego = (
            np.linalg.inv(geometry.make_transform(np.asarray(ego["rotation"]), ego["translation"]))
            @ cam_to_global[sd["token"]]
        )
        previous = done.setdefault(calib["token"], cam_to_ego)
        if not np.allclose(previous, cam_to_ego, atol=1e-6):
            raise DatasetError(
                f"calibrated_sensor {calib['token']} is shared by cameras of different poses; "
                "this layout needs one record per sample_data"
            )
    for token, cam_to_ego in done.items():
        _set_pose(nusc.get("calibrated_sensor", token), cam_to_ego)


def _add_record(nusc: Any, table: str, record: dict[str, Any]) -> None:
    """Append a record to a loaded ``NuScenes`` table, indexed so that ``nusc.get`` finds it."""
    rows = getattr(nusc, table)
    nusc._token2ind[table][record["token"]] = len(rows)
    rows.append(record)
