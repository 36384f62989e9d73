"""Geometric check of the annotations: every box is seen by some camera of its sample."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from nuscenes.utils.geometry_utils import view_points

from coperception_uavs.core import geometry
from devkit import layouts
from devkit.validate.records import group_by
from devkit.validate.tables import Tables
from devkit.validate.values import (
    intrinsic_problem,
    quaternion_problem,
    size_problem,
    translation_problem,
)

_NEAR_M = 0.1  # points closer to the camera plane than this count as behind it


class Camera(NamedTuple):
    """One camera of a sample, ready to project global points."""

    global_to_camera: np.ndarray  # <float64: 4, 4> global -> camera (OpenCV axes)
    intrinsic: np.ndarray  # <float64: 3, 3>
    width: int
    height: int


def frustum_hits(points: np.ndarray, k: np.ndarray, width: int, height: int) -> np.ndarray:
    """Which camera-frame points <float: 3, n> lie inside the image frustum: <bool: n>."""
    in_front = points[2] > _NEAR_M
    uv = view_points(points, k, normalize=True)
    return in_front & (uv[0] >= 0) & (uv[0] < width) & (uv[1] >= 0) & (uv[1] < height)


def global_to_camera(ego: dict[str, Any], cs: dict[str, Any], layout: str) -> np.ndarray:
    """4×4 transform our global → camera (OpenCV axes) from an ego_pose and a calibrated_sensor
    of ``layout``: ours composes body → global with camera → body; the others hold each
    camera's global pose in calibrated_sensor (:func:`devkit.layouts.camera_pose`)."""
    if layout != layouts.OURS:
        return geometry.invert_transform(layouts.camera_pose(layout, cs))
    ego_to_global = geometry.make_transform(ego["rotation"], ego["translation"])
    cam_to_ego = geometry.make_transform(cs["rotation"], cs["translation"])
    return geometry.invert_transform(ego_to_global @ cam_to_ego)


def check_projection(t: Tables) -> list[str]:
    """Every annotated box has its centre or a corner inside some camera frustum of its sample.

    Samples with a camera whose own records are invalid are left out: those records are the
    problem already reported, and a box seen only by that camera would be a false second one.
    """
    problems = []
    cameras = _sample_cameras(t)
    annotations = group_by(t.records["sample_annotation"], lambda r: r.get("sample_token"))
    for sample_token, anns in annotations.items():
        anns = [a for a in anns if _pose_ok(a) and not size_problem(a.get("size"))]
        views = cameras.get(sample_token)
        if not anns or not views or None in views:
            continue
        pts = np.concatenate([_box_points(a, t.layout) for a in anns])  # [9 * m, 3] global
        seen = np.zeros(len(pts), dtype=bool)
        for cam in views:
            local = geometry.transform_points(cam.global_to_camera, pts).T  # [3, 9 * m]
            seen |= frustum_hits(local, cam.intrinsic, cam.width, cam.height)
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


def _box_points(ann: dict[str, Any], layout: str) -> np.ndarray:
    """Centre and 8 corners <float: 9, 3> in our global frame of an annotation's box."""
    centre, rotation = layouts.box_to_ours(layout, ann["translation"], ann["rotation"])
    corners = geometry.box_corners(centre, ann["size"], geometry.matrix_to_quat(rotation))
    return np.concatenate([centre[None], corners])


def _sample_cameras(t: Tables) -> dict[str, list[Camera | None]]:
    """Per sample token: its cameras, ``None`` for one whose records are invalid or dangling."""
    cameras: dict[str, list[Camera | None]] = {}
    for sd in t.records["sample_data"]:
        cameras.setdefault(sd.get("sample_token"), []).append(_camera(t, sd))
    return cameras


def _camera(t: Tables, sd: dict[str, Any]) -> Camera | None:
    ego = t.get("ego_pose", sd.get("ego_pose_token"))
    cs = t.get("calibrated_sensor", sd.get("calibrated_sensor_token"))
    width, height = sd.get("width"), sd.get("height")
    if not (ego and cs and isinstance(width, int) and isinstance(height, int)):
        return None
    if not (_pose_ok(ego) and _pose_ok(cs)) or intrinsic_problem(cs.get("camera_intrinsic")):
        return None
    k = np.asarray(cs["camera_intrinsic"], dtype=float)
    return Camera(global_to_camera(ego, cs, t.layout), k, width, height)
