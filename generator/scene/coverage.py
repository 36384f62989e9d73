"""Which vehicles a swarm's cameras have in view, without rendering (pure numpy).

A box is *in view* of a camera when one of its corners projects inside the image and lies
more than 0.1 m in front of the camera, as nuscenes-devkit's ``box_in_image`` with
``BoxVisibility.ANY`` decides. Rendering annotates only the vehicles some camera actually sees
(:mod:`generator.export.annotate`); here that is estimated by a line of sight from the camera to
the top of the box above the town's obstacle heights (:meth:`Town.obstacle_heights`, which
inflates every solid by half a cell: a lower bound of what is seen). So
:func:`boxes_in_view` approximates, per image, the count devkit's ``get_sample_data(...,
box_vis_level=BoxVisibility.ANY)`` returns on the written dataset.
"""

from __future__ import annotations

import numpy as np

from coperception_uavs.core import geometry
from coperception_uavs.core.geometry import Grid
from generator.scene.rig import Camera
from generator.scene.town import Town
from generator.scene.traffic import Traffic

_IN_FRONT_M = 0.1  # devkit box_in_image: corners closer than this do not count
_LOS_STEP_M = 1.0
_LOS_M_PER_PX = 0.5


def camera_poses(
    positions: np.ndarray, quaternions: np.ndarray, rig: tuple[Camera, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Camera→global rotations <float: N·C, 3, 3> and positions <float: N·C, 3> of a swarm with
    UAV body poses ``positions`` <N, 3> / ``quaternions`` <N, 4>, cameras UAV by UAV."""
    body = geometry.quat_to_matrix(np.asarray(quaternions, dtype=float))  # [N, 3, 3]
    rot = np.stack([body @ cam.rotation for cam in rig], axis=1)  # [N, C, 3, 3]
    pos = np.stack([positions + body @ cam.translation for cam in rig], axis=1)  # [N, C, 3]
    return rot.reshape(-1, 3, 3), pos.reshape(-1, 3)


def in_view(
    corners: np.ndarray, rotation: np.ndarray, position: np.ndarray, camera: Camera
) -> np.ndarray:
    """<bool: I, V> whether each box (corners <V, 8, 3>, global) is in view of each camera
    (``rotation`` <I, 3, 3> camera→global, ``position`` <I, 3>) by devkit's ANY rule."""
    rel = corners[None] - position[:, None, None]  # [I, V, 8, 3]
    cam = np.einsum("ivkj,ijm->ivkm", rel, rotation)  # global -> camera: R^T (x - t)
    z = cam[..., 2]
    uv = cam[..., :2] @ camera.intrinsic[:2, :2].T / np.maximum(z, 1e-9)[..., None]
    uv += camera.intrinsic[:2, 2]
    inside = (uv[..., 0] > 0) & (uv[..., 0] < camera.width)
    inside &= (uv[..., 1] > 0) & (uv[..., 1] < camera.height) & (z > _IN_FRONT_M)
    return inside.any(axis=-1)


def line_of_sight(town: Town, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """<bool: n> whether the segments ``start`` → ``end`` <n, 3> pass above every solid of the
    town (sampled every :data:`_LOS_STEP_M` horizontally, the end's own cell left out)."""
    heights = town.obstacle_heights(_LOS_M_PER_PX)
    grid = Grid(town.extent_m, _LOS_M_PER_PX, "north_up")
    span = np.linalg.norm(end[:, :2] - start[:, :2], axis=1)
    steps = int(np.ceil(span.max(initial=0.0) / _LOS_STEP_M)) + 1
    f = np.linspace(0.0, 1.0, steps)[None]  # [1, S]
    reach = np.clip(1.0 - _LOS_M_PER_PX / np.maximum(span, 1e-9), 0.0, 1.0)[:, None]
    f = f * reach  # stop a cell short of the target
    pts = start[:, None] + f[..., None] * (end - start)[:, None]  # [n, S, 3]
    rows, cols = grid.cell_of(pts[..., :2].reshape(-1, 2))
    last = heights.shape[0] - 1
    inside = (rows >= 0) & (rows <= last) & (cols >= 0) & (cols <= last)
    h = np.where(inside, heights[np.clip(rows, 0, last), np.clip(cols, 0, last)], 0.0)
    return np.all(h.reshape(pts.shape[:2]) < pts[..., 2], axis=1)


def boxes_in_view(
    town: Town,
    traffic: Traffic,
    t: float,
    positions: np.ndarray,
    quaternions: np.ndarray,
    rig: tuple[Camera, ...],
    range_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Per image <int: N·C>: boxes in view (devkit ANY) among the vehicles estimated to be
    annotated at ``t``, and <bool: V> those vehicles (in view and in line of sight of some
    camera, within ``range_m`` horizontally of the nearest UAV)."""
    state = traffic.state(t)
    sizes = np.array([v.size for v in traffic.vehicles], dtype=float).reshape(-1, 3)
    centres = state.centers(traffic.vehicles)
    corners = geometry.box_corners(centres, sizes, state.quaternions())  # [V, 8, 3]
    rot, pos = camera_poses(positions, quaternions, rig)
    per_cam = len(rig)
    view = np.zeros((len(pos), len(sizes)), dtype=bool)
    for c, cam in enumerate(rig):
        view[c::per_cam] = in_view(corners, rot[c::per_cam], pos[c::per_cam], cam)
    near = np.linalg.norm(centres[:, None, :2] - positions[None, :, :2], axis=-1).min(axis=1)
    view &= (near <= range_m)[None]
    seen = np.zeros(len(sizes), dtype=bool)
    img, veh = np.nonzero(view)
    top = centres[veh] + np.array([0.0, 0.0, 1.0]) * (sizes[veh, 2:] / 2)
    clear = line_of_sight(town, pos[img], top) if len(img) else np.zeros(0, dtype=bool)
    seen[veh[clear]] = True
    return (view & seen[None]).sum(axis=1), seen
