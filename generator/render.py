"""Offscreen rendering of a :class:`~generator.world.World`: the only owner of a ``mujoco.Renderer``.

One renderer serves every camera and timestamp of a flight. Per camera it draws up to three passes
(RGB, one segmentation pass that gives both semantic and instance ids through lookup tables, and
z-depth). Ground-plane pixels take their semantic class from ``town.ground_classes`` at the point
where the pixel's ray meets the ground (back-projected with the depth pass).

Pixel convention: the image spans ``[0, W] × [0, H]`` in the rig's K; pixel ``(r, c)`` covers
``[c, c+1) × [r, r+1)`` and its centre is ``(c + 0.5, r + 0.5)`` — a projected point ``(u, v)``
falls in pixel ``(floor(v), floor(u))``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Iterable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from types import TracebackType  # noqa: E402
from typing import TYPE_CHECKING  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from coperception_uavs import geometry  # noqa: E402
from generator.world import STATIC_GROUP, VEHICLE_GROUP, World  # noqa: E402

if TYPE_CHECKING:
    from generator.town import Town

PASSES: tuple[str, ...] = ("rgb", "segmentation", "depth")

#: Depth-buffer values this close to the far plane count as "nothing hit" (sky).
_FAR_FRACTION = 0.999


class GeomBudgetError(RuntimeError):
    """The scene holds more geoms than the renderer was built for (some would silently vanish)."""


@dataclass(frozen=True)
class CameraFrame:
    """One camera's images; a pass that was not asked for is ``None``.

    rgb <uint8: H, W, 3>; semantic <uint8: H, W> (schema.SEM ids, sky 0); instance <uint16: H, W>
    (Vehicle.instance, 0 = no vehicle); depth <float32: H, W> metres along the optical axis, 0 = sky.
    """

    rgb: np.ndarray | None
    semantic: np.ndarray | None
    instance: np.ndarray | None
    depth: np.ndarray | None


class SceneRenderer:
    """Renders the rig cameras of a world; reuse one instance for all cameras and timestamps.

    ``max_geom`` bounds the geoms of one scene (default: every geom of the model fits).
    """

    def __init__(self, world: World, max_geom: int | None = None) -> None:
        self.world = world
        model = world.model
        self.height = max(cam.height for cam in world.rig)
        self.width = max(cam.width for cam in world.rig)
        if any((cam.height, cam.width) != (self.height, self.width) for cam in world.rig):
            raise ValueError("all rig cameras must share one image size")
        max_geom = model.ngeom + 16 if max_geom is None else max_geom
        self._renderer = mujoco.Renderer(model, self.height, self.width, max_geom=max_geom)
        self._world_option = _scene_option(visible=(STATIC_GROUP, VEHICLE_GROUP))
        self._vehicle_option = _scene_option(visible=(VEHICLE_GROUP,))
        # Index with objid + 1 so that "no object" (-1) maps to 0.
        self._semantic_lut = np.concatenate([[0], world.geom_semantic]).astype(np.uint8)
        self._instance_lut = np.concatenate([[0], world.geom_instance]).astype(np.uint16)
        self._segment = np.empty((self.height, self.width, 2), dtype=np.int32)
        self._depth = np.empty((self.height, self.width), dtype=np.float32)
        self._far = float(model.vis.map.zfar * model.stat.extent)
        self._rays = {
            cam.direction: _pixel_rays(cam.intrinsic, self.width, self.height) for cam in world.rig
        }

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ passes
    def render(self, channel: str, passes: Iterable[str] = PASSES) -> CameraFrame:
        """Render ``channel`` (e.g. ``CAM_FRONT_id_2``) in its UAV's current pose."""
        passes = frozenset(passes)
        unknown = passes - set(PASSES)
        if unknown:
            raise ValueError(
                f"unknown render passes {sorted(unknown)}; allowed: {', '.join(PASSES)}"
            )
        self._update(channel, self._world_option)
        rgb = self._pass_rgb() if "rgb" in passes else None
        depth = semantic = instance = None
        if "depth" in passes or "segmentation" in passes:
            depth = self._pass_depth(out=None if "depth" in passes else self._depth)
        if "segmentation" in passes:
            objid = self._pass_segment()
            semantic = self._semantic_lut[objid + 1]
            instance = self._instance_lut[objid + 1]
            self._label_ground(channel, objid, depth, semantic)
        return CameraFrame(rgb, semantic, instance, depth if "depth" in passes else None)

    def geom_ids(self, channel: str) -> np.ndarray:
        """Geom id per pixel <int32: H, W> of the full scene, -1 where nothing was hit."""
        self._update(channel, self._world_option)
        return self._pass_segment().copy()

    def silhouettes(self, channel: str) -> np.ndarray:
        """Vehicle instance ids <uint16: H, W> with the static world hidden (no occluders).

        Only buildings, trees, props and the ground are hidden: vehicles still occlude each other.
        """
        self._update(channel, self._vehicle_option)
        return self._instance_lut[self._pass_segment() + 1]

    def camera_pose(self, channel: str) -> tuple[np.ndarray, np.ndarray]:
        """Current camera→global pose of ``channel`` in OpenCV axes: (R <3, 3>, t <3>)."""
        cam_id = self.world.model.camera(channel).id
        r_mj = self.world.data.cam_xmat[cam_id].reshape(3, 3)
        return geometry.mujoco_to_opencv_rotation(r_mj), self.world.data.cam_xpos[cam_id].copy()

    # ------------------------------------------------------------------ internals
    def _update(self, channel: str, option: mujoco.MjvOption) -> None:
        self._renderer.update_scene(self.world.data, camera=channel, scene_option=option)
        scene = self._renderer.scene
        if scene.ngeom >= scene.maxgeom:
            raise GeomBudgetError(
                f"{channel}: the scene needs more than max_geom={scene.maxgeom} geoms; "
                f"build SceneRenderer with a larger max_geom (model has {self.world.model.ngeom})"
            )

    def _pass_rgb(self) -> np.ndarray:
        self._renderer.disable_depth_rendering()
        self._renderer.disable_segmentation_rendering()
        return self._renderer.render()

    def _pass_depth(self, out: np.ndarray | None) -> np.ndarray:
        self._renderer.enable_depth_rendering()
        depth = self._renderer.render(out=out)
        depth[depth >= _FAR_FRACTION * self._far] = 0.0
        return depth

    def _pass_segment(self) -> np.ndarray:
        """Geom id per pixel <int32: H, W>, -1 where no geom was hit (a view into a reused buffer)."""
        self._renderer.enable_segmentation_rendering()
        return self._renderer.render(out=self._segment)[..., 0]

    def _label_ground(
        self, channel: str, objid: np.ndarray, depth: np.ndarray, semantic: np.ndarray
    ) -> None:
        """Write ``town.ground_classes`` at the ground point of every ground-plane pixel."""
        flat = np.flatnonzero(objid == self.world.ground_geom)
        if flat.size == 0:
            return
        r_cv, t = self.camera_pose(channel)
        direction = self.world.camera(channel).direction
        # Ground xy = t + R[:2] @ (ray * z); float32 keeps the ~300k-pixel sweep cheap.
        directions = self._rays[direction][flat] @ r_cv[:2].T.astype(np.float32)  # [n, 2]
        xy = directions * depth.ravel()[flat, None] + t[:2].astype(np.float32)
        semantic.ravel()[flat] = ground_class_at(self.world.town, xy)


def ground_class_at(town: Town, xy: np.ndarray) -> np.ndarray:
    """``town.ground_classes`` <uint8: n> at global points ``xy`` <float: n, 2> (edges clamped)."""
    classes = town.ground_classes
    rows, cols = classes.shape
    half = town.extent_m / 2
    c = np.clip(((xy[:, 0] + half) / town.m_per_px).astype(np.int64), 0, cols - 1)
    r = np.clip(((half - xy[:, 1]) / town.m_per_px).astype(np.int64), 0, rows - 1)
    return classes[r, c]


def _scene_option(visible: tuple[int, ...]) -> mujoco.MjvOption:
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    for group in visible:
        option.geomgroup[group] = 1
    return option


def _pixel_rays(k: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera-frame rays <float32: H*W, 3> with z = 1 through the pixel centres (row-major)."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    pixels = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    return (pixels @ np.linalg.inv(k).T).astype(np.float32)
