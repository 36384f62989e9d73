"""A copy of the tiny dataset written in UAV3D's own layout, by its published converter's
conventions (github.com/huiyegit/UAV3D: its dataset page, ``tools/data_converter/uav_converter.py``):

- the tree: ``DATAROOT/{maps, samples, sweeps/<town>_row<k>/..., v1.0-trainval/}``;
- channels ``CAMERA_<DIR>_id_<k>``, scenes ``scene_<NNNN>`` (split by index mod 20);
- ``calibrated_sensor``: each camera's *global* pose in CARLA's left-handed world (x, y, z up),
  its ``rotation`` the [w, x, y, z] quaternion of CARLA's (roll, pitch, yaw) as transforms3d's
  ``euler2quat`` (axes ``sxyz``) builds it, which the converter decodes with ``quat2euler`` and
  CARLA's ``get_matrix``; the camera body is (forward, right, up);
- ``ego_pose``: one per sample_data, rotation the identity (the converter composes it with the
  camera's and overwrites its translation);
- ``sample_annotation``: boxes in the CARLA world, quaternions as above, ``visibility_token``
  empty (the converter lists ``''`` among the visibilities); categories named as CARLA's
  blueprints, ``vehicle.<make>.<model>``: the converter reads the part before the first dot and
  maps ``vehicle`` to its one class ``car``; no splits.json and none of our extension tables.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from coperception_uavs.core import geometry
from coperception_uavs.core.schema import NUSCENES_TABLES
from devkit.dataset import CoUAVs

#: CARLA's world is ours with y negated.
FLIP_Y = np.diag([1.0, -1.0, 1.0])
#: CARLA camera body (forward, right, up) -> OpenCV: (right, -up, forward).
BODY_TO_OPENCV = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
VERSION = "v1.0-trainval"
#: Our categories -> the CARLA blueprint names the fixture gives them.
BLUEPRINTS = {
    "vehicle.car": "vehicle.tesla.model3",
    "vehicle.truck": "vehicle.carlamotors.carlacola",
    "vehicle.bus.rigid": "vehicle.mitsubishi.fusorosa",
}
TOWN = "town03_row1"


def carla_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """UAV3D's converter's ``get_matrix`` (CARLA's transform), angles in radians."""
    cy, sy, cr, sr = math.cos(yaw), math.sin(yaw), math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.array(
        [
            [cp * cy, cy * sp * sr - sy * cr, -cy * sp * cr - sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, -sy * sp * cr + cy * sr],
            [sp, -cp * sr, cp * cr],
        ]
    )


def carla_quaternion(m: np.ndarray) -> list[float]:
    """The stored quaternion (transforms3d's ``euler2quat(roll, pitch, yaw)``, axes sxyz) of a
    CARLA rotation matrix ``m``, found by solving ``get_matrix`` for its angles (a nadir camera,
    pitch -90 deg, with yaw 0 and the turn in roll, as transforms3d decomposes it)."""
    pitch = math.asin(np.clip(m[2, 0], -1.0, 1.0))
    if abs(math.cos(pitch)) < 1e-6:
        roll, yaw = math.atan2(m[1, 2], m[1, 1]), 0.0
    else:
        roll, yaw = math.atan2(-m[2, 1], m[2, 2]), math.atan2(m[1, 0], m[0, 0])
    np.testing.assert_allclose(carla_matrix(roll, pitch, yaw), m, atol=1e-9)
    q = geometry.matrix_to_quat(geometry.rpy_to_matrix(roll, pitch, yaw))
    return [float(v) for v in q]


def transforms3d_sxyz(m: np.ndarray) -> tuple[float, float, float]:
    """transforms3d's ``mat2euler(m, 'sxyz')`` (the converter's ``quat2euler``), written out."""
    cy = math.hypot(m[0, 0], m[1, 0])
    if cy > 1e-6:
        return math.atan2(m[2, 1], m[2, 2]), math.atan2(-m[2, 0], cy), math.atan2(m[1, 0], m[0, 0])
    return math.atan2(-m[1, 2], m[1, 1]), math.atan2(-m[2, 0], cy), 0.0


def write_uav3d(source: Path, out: Path) -> None:
    """Write the dataset at ``source`` into ``out`` in UAV3D's layout (module docstring)."""
    ds = CoUAVs(source)
    tables = {n: json.loads((ds.table_root / f"{n}.json").read_text()) for n in NUSCENES_TABLES}
    for category in tables["category"]:
        category["name"] = BLUEPRINTS[category["name"]]
    for sensor in tables["sensor"]:
        sensor["channel"] = sensor["channel"].replace("CAM_", "CAMERA_")
    views = {
        v.sample_data_token: v
        for s in tables["sample"]
        for a in ds.agents(s["token"])
        for v in a.cameras.values()
    }
    sensor_of = {c["token"]: c["sensor_token"] for c in tables["calibrated_sensor"]}
    calibrated, egos = [], []
    for sd in tables["sample_data"]:
        view = views[sd["token"]]
        pose = view.cam_to_global
        translation = (FLIP_Y @ pose[:3, 3]).tolist()
        calibrated.append(
            {
                "token": "cs" + sd["token"],
                "sensor_token": sensor_of[sd["calibrated_sensor_token"]],
                "translation": translation,
                "rotation": carla_quaternion(FLIP_Y @ pose[:3, :3] @ BODY_TO_OPENCV),
                "camera_intrinsic": view.intrinsic.tolist(),
            }
        )
        egos.append(
            {
                "token": "ep" + sd["token"],
                "timestamp": sd["timestamp"],
                "rotation": [1.0, 0.0, 0.0, 0.0],
                "translation": translation,
            }
        )
        sd["calibrated_sensor_token"], sd["ego_pose_token"] = "cs" + sd["token"], "ep" + sd["token"]
        channel = view.channel.replace("CAM_", "CAMERA_")
        sd["filename"] = f"sweeps/{TOWN}/{channel}/{sd['token']}.png"
        (out / sd["filename"]).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out / sd["filename"]), cv2.imread(str(view.image_path)))
    tables["calibrated_sensor"], tables["ego_pose"] = calibrated, egos
    tables["map"] = [
        {
            "token": "map",
            "category": "semantic_prior",
            "filename": "maps/town.png",
            "log_tokens": [r["token"] for r in tables["log"]],
        }
    ]
    (out / "maps").mkdir(parents=True)
    (out / "samples").mkdir()
    cv2.imwrite(str(out / "maps" / "town.png"), np.zeros((4, 4), np.uint8))
    for ann in tables["sample_annotation"]:
        rotation = FLIP_Y @ geometry.quat_to_matrix(np.asarray(ann["rotation"])) @ FLIP_Y
        ann["translation"] = (FLIP_Y @ np.asarray(ann["translation"])).tolist()
        ann["rotation"] = carla_quaternion(rotation)
        ann["visibility_token"] = ""
    for k, scene in enumerate(tables["scene"]):
        scene["name"] = f"scene_{(0, 1, 11)[k]:04d}"  # train, val, test by UAV3D's rule
        scene["description"] = "UAV3D"
    (out / VERSION).mkdir(parents=True)
    for name, records in tables.items():
        (out / VERSION / f"{name}.json").write_text(json.dumps(records))
