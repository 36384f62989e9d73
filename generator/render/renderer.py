"""Offscreen rendering of a :class:`~generator.render.world.World`: the only owner of a ``mujoco.Renderer``.

One renderer serves every camera and timestamp of a flight. Per camera it draws up to three passes
(RGB, one segmentation pass that gives both semantic and instance ids through lookup tables, and
z-depth). Ground-plane pixels take their semantic class from ``town.ground_classes`` at the point
where the pixel's ray meets the ground (back-projected with the depth pass).

Pixel convention: the image spans ``[0, W] × [0, H]`` in the rig's K; pixel ``(r, c)`` covers
``[c, c+1) × [r, r+1)`` and its centre is ``(c + 0.5, r + 0.5)`` — a projected point ``(u, v)``
falls in pixel ``(floor(v), floor(u))``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from types import TracebackType

import mujoco
import numpy as np

from coperception_uavs.core import geometry
from generator.render import gl
from generator.render.world import STATIC_GROUP, VEHICLE_GROUP, World
from generator.scene.town import Town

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

    It drives MuJoCo's public low-level API (``GLContext``, ``MjrContext``, ``mjv_updateScene``,
    ``mjr_render``, ``mjr_readPixels``) instead of ``mujoco.Renderer``: per camera one
    segmentation render yields semantic ids, instance ids *and* depth from the same frame (one
    ``mjr_readPixels`` of colour and depth), and one render gives RGB — two renders where
    ``mujoco.Renderer`` needs three, and no Python loop over the scene's geoms per frame.
    ``max_geom`` bounds the geoms of one scene (default: every geom of the model fits).
    """

    def __init__(self, world: World, max_geom: int | None = None) -> None:
        self.world = world
        model = world.model
        self.height = max(cam.height for cam in world.rig)
        self.width = max(cam.width for cam in world.rig)
        if any((cam.height, cam.width) != (self.height, self.width) for cam in world.rig):
            raise ValueError("all rig cameras must share one image size")
        if self.width > model.vis.global_.offwidth or self.height > model.vis.global_.offheight:
            raise ValueError(
                "the model's offscreen buffer (offwidth/offheight) is smaller than the rig"
            )
        self._gl = gl.context(self.width, self.height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(
            model, maxgeom=model.ngeom + 16 if max_geom is None else max_geom
        )
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._world_option = _scene_option(visible=(STATIC_GROUP, VEHICLE_GROUP))
        self._vehicle_option = _scene_option(visible=(VEHICLE_GROUP,))
        self._tables: dict[int, _SegmentTable] = {}
        self._culler = _FrustumCuller(world, self.width, self.height)
        self._in_scene: np.ndarray | None = None
        self._colour = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._segment_colour = np.empty((self.height, self.width, 4), dtype=np.uint8)
        self._zbuffer = np.empty((self.height, self.width), dtype=np.float32)
        self._decoder = _Decoder.of(world, self.width, self.height)
        self._closed = False

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._culler.restore()
            self._context.free()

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
        return self.render_raw(channel, passes).finish()

    def render_raw(self, channel: str, passes: Iterable[str] = PASSES) -> RawFrame:
        """The GL work of :meth:`render` only: the readbacks, to be finished on any thread."""
        passes = frozenset(passes)
        unknown = passes - set(PASSES)
        if unknown:
            raise ValueError(
                f"unknown render passes {sorted(unknown)}; allowed: {', '.join(PASSES)}"
            )
        self._update(channel, self._world_option)
        rgb = self._pass_rgb() if "rgb" in passes else None
        colour = zbuffer = table = None
        if passes & {"depth", "segmentation"}:
            colour, zbuffer = self._pass_segment(with_depth=True)
            table = self._table(self._world_option)
        direction = self.world.camera(channel).direction
        pose = self.camera_pose(channel)
        return RawFrame(passes, rgb, colour, zbuffer, table, pose, direction, self._decoder)

    def geom_ids(self, channel: str) -> np.ndarray:
        """Geom id per pixel <int32: H, W> of the full scene, -1 where nothing was hit."""
        self._update(channel, self._world_option)
        colour, _ = self._pass_segment(with_depth=False)
        return self._table(self._world_option).geom[_segment_ids(colour)]

    def silhouettes(self, channel: str) -> np.ndarray:
        """Vehicle instance ids <uint16: H, W> with the static world hidden (no occluders).

        Only buildings, trees, props and the ground are hidden: vehicles still occlude each other.
        """
        return self.silhouettes_raw(channel).finish()

    def silhouettes_raw(self, channel: str) -> RawSilhouette:
        """The GL work of :meth:`silhouettes` only, to be finished on any thread."""
        self._update(channel, self._vehicle_option)
        colour, _ = self._pass_segment(with_depth=False)
        return RawSilhouette(colour, self._table(self._vehicle_option))

    def camera_pose(self, channel: str) -> tuple[np.ndarray, np.ndarray]:
        """Current camera→global pose of ``channel`` in OpenCV axes: (R <3, 3>, t <3>)."""
        cam_id = self.world.model.camera(channel).id
        r_mj = self.world.data.cam_xmat[cam_id].reshape(3, 3)
        return geometry.mujoco_to_opencv_rotation(r_mj), self.world.data.cam_xpos[cam_id].copy()

    # ------------------------------------------------------------------ internals
    def _update(self, channel: str, option: mujoco.MjvOption) -> None:
        if self._closed:
            raise RuntimeError("render called after close")
        self._camera.fixedcamid = self.world.model.camera(channel).id
        self._in_scene = self._culler.cull(*self.camera_pose(channel), option)
        mujoco.mjv_updateScene(
            self.world.model,
            self.world.data,
            option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        if self._scene.ngeom >= self._scene.maxgeom:
            raise GeomBudgetError(
                f"{channel}: the scene needs more than max_geom={self._scene.maxgeom} geoms; "
                f"build SceneRenderer with a larger max_geom (model has {self.world.model.ngeom})"
            )

    def _bind(self) -> None:
        """Make this renderer's framebuffer and fog range current (renderers share the process's
        GL context, whose fog range the last ``MjrContext`` made would otherwise set)."""
        self._gl.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        gl.apply_fog(self._context)

    def _pass_rgb(self) -> np.ndarray:
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = self.world.fog
        self._bind()
        mujoco.mjr_render(self._rect, self._scene, self._context)
        self._context.readPixelFormat = gl.READ_RGB
        mujoco.mjr_readPixels(self._colour, None, self._rect, self._context)
        return self._colour[::-1].copy()  # OpenGL rows run bottom-up

    def _pass_segment(self, with_depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Copies of the segmentation colours <uint8: H, W, 4> (RGBA: one 32-bit word per pixel)
        and, if asked, of the depth buffer <float32: H, W>, both in OpenGL row order (bottom row
        first)."""
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        self._scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = False
        self._bind()
        mujoco.mjr_render(self._rect, self._scene, self._context)
        self._context.readPixelFormat = gl.READ_RGBA
        mujoco.mjr_readPixels(
            self._segment_colour, self._zbuffer if with_depth else None, self._rect, self._context
        )
        return self._segment_colour.copy(), self._zbuffer.copy() if with_depth else None

    def _table(self, option: mujoco.MjvOption) -> _SegmentTable:
        """Lookup tables of the scene just updated (segment id i = i-th geom in the scene)."""
        if self._in_scene is not None and self._in_scene.size == self._scene.ngeom:
            return _SegmentTable.from_geoms(self._in_scene, self.world)
        key = id(option)  # culling off (shadows): the scene holds the same geoms every frame
        table = self._tables.get(key)
        if table is None or table.ngeom != self._scene.ngeom:
            table = _SegmentTable.of(self._scene, self.world)
            self._tables[key] = table
        return table


@dataclass(frozen=True)
class _SegmentTable:
    """Per scene geom (indexed by segment id + 1; 0 = background): geom id, semantic, instance.

    ``mjv_updateScene`` gives scene geom i the segment id i and adds the model's geoms in order,
    so for a fixed set of visible groups the table is the same every frame.
    """

    ngeom: int
    geom: np.ndarray  # <int32: ngeom + 1>
    semantic: np.ndarray  # <uint8: ngeom + 1>
    instance: np.ndarray  # <uint16: ngeom + 1>
    ground: int  # segment id + 1 of the ground plane (-1 when it is hidden)

    @classmethod
    def of(cls, scene: mujoco.MjvScene, world: World) -> _SegmentTable:
        """From the scene's own geom records (a Python loop over the scene: the slow path)."""
        geom = np.full(scene.ngeom, -1, dtype=np.int32)
        for i, g in enumerate(scene.geoms[: scene.ngeom]):
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.segid >= 0:
                geom[i] = g.objid
        return cls.from_geoms(geom, world)

    @classmethod
    def from_geoms(cls, scene_geoms: np.ndarray, world: World) -> _SegmentTable:
        """From the model geom id of each scene geom, in scene order (-1: not a model geom)."""
        geom = np.concatenate([[-1], scene_geoms]).astype(np.int32)
        known = geom >= 0
        semantic = np.zeros(geom.shape, dtype=np.uint8)
        instance = np.zeros(geom.shape, dtype=np.uint16)
        semantic[known] = world.geom_semantic[geom[known]]
        instance[known] = world.geom_instance[geom[known]]
        hits = np.flatnonzero(geom == world.ground_geom)
        return cls(geom.size - 1, geom, semantic, instance, int(hits[0]) if hits.size else -1)


def _segment_ids(colour: np.ndarray) -> np.ndarray:
    """Segment id + 1 per pixel <uint32: H, W> (0 = nothing hit) of RGBA segmentation colours
    <uint8: H, W, 4> in OpenGL row order, flipped to image rows: red is the low byte, so each
    pixel's little-endian word less its alpha byte is the id."""
    return colour[::-1].view("<u4")[..., 0] & np.uint32(0xFFFFFF)


@dataclass(frozen=True, eq=False)
class _Decoder:
    """What turning readbacks into labels and metres takes; read-only, shared by threads."""

    c: float  # reversed-Z (mjDEPTH_ZEROFAR) to metres, in float32 like glFrustum: z = d / (b + c)
    d: float
    far: float
    rays: dict[str, tuple[np.ndarray, np.ndarray]]  # per direction, :func:`_ray_tables`
    town: Town

    @classmethod
    def of(cls, world: World, width: int, height: int) -> _Decoder:
        model = world.model
        near = np.float32(model.vis.map.znear * model.stat.extent)
        far = np.float32(model.vis.map.zfar * model.stat.extent)
        c_coef = -(far + near) / (far - near)
        d_coef = -(np.float32(2) * far * near) / (far - near)
        rays = {cam.direction: _ray_tables(cam.intrinsic, width, height) for cam in world.rig}
        return cls(
            float(np.float32(-0.5) * c_coef - np.float32(0.5)),
            float(np.float32(-0.5) * d_coef),
            float(far),
            rays,
            world.town,
        )

    def depth(self, zbuffer: np.ndarray, segid: np.ndarray) -> np.ndarray:
        """Metres along the optical axis <float32: H, W>, 0 where nothing was hit."""
        metres = np.add(zbuffer[::-1], self.c, dtype=np.float64)  # z widened exactly, then + c
        depth = np.divide(self.d, metres, out=metres).astype(np.float32)
        depth[(segid == 0) | (depth >= _FAR_FRACTION * self.far)] = 0.0
        return depth

    def label_ground(
        self, frame: RawFrame, ground: np.ndarray, depth: np.ndarray, semantic: np.ndarray
    ) -> None:
        """Write ``town.ground_classes`` at the ground point of every ground-plane pixel."""
        flat = np.flatnonzero(ground)
        if flat.size == 0:
            return
        rows, cols = np.divmod(flat, ground.shape[1])
        ray_x, ray_y = self.rays[frame.direction]
        r_cv, t = frame.pose
        r32, t32 = r_cv[:2].astype(np.float32), t[:2].astype(np.float32)
        z = depth.ravel()[flat]
        # Ground xy = t + R[:2] @ (ray * z), ray = (x[col], y[row], 1): per axis a column term
        # plus a row term, gathered from tables of W and H entries (float32: a ~300k-pixel sweep).
        xy = np.empty((flat.size, 2), dtype=np.float32)
        for axis in (0, 1):
            by_col = r32[axis, 0] * ray_x
            by_row = r32[axis, 1] * ray_y + r32[axis, 2]
            coord = np.add(by_col[cols], by_row[rows], out=xy[:, axis])
            coord *= z
            coord += t32[axis]
        semantic.ravel()[flat] = self.town.ground_class_at(xy)


@dataclass(frozen=True, eq=False)
class RawFrame:
    """One camera's readbacks, copied off the GL buffers (the render thread's only work);
    :meth:`finish`, on any thread, does the numpy work that makes the :class:`CameraFrame`."""

    passes: frozenset[str]
    rgb: np.ndarray | None  # <uint8: H, W, 3> final
    colour: np.ndarray | None  # <uint8: H, W, 4> segmentation RGBA, OpenGL row order
    zbuffer: np.ndarray | None  # <float32: H, W> OpenGL row order
    table: _SegmentTable | None
    pose: tuple[np.ndarray, np.ndarray]  # camera -> global (R_cv, t) when rendered
    direction: str
    decoder: _Decoder

    @property
    def may_show_vehicles(self) -> bool:
        """Whether a vehicle geom was drawn (a vehicle may still be hidden behind buildings)."""
        return self.table is not None and bool(self.table.instance.any())

    def finish(self) -> CameraFrame:
        if self.colour is None or self.table is None or self.zbuffer is None:
            return CameraFrame(self.rgb, None, None, None)
        segid = _segment_ids(self.colour)
        depth = self.decoder.depth(self.zbuffer, segid)
        semantic = instance = None
        if "segmentation" in self.passes:
            index = segid.astype(np.intp)  # once for both tables (numpy would cast per lookup)
            semantic = np.take(self.table.semantic, index)
            instance = np.take(self.table.instance, index)
            self.decoder.label_ground(self, segid == self.table.ground, depth, semantic)
        return CameraFrame(self.rgb, semantic, instance, depth if "depth" in self.passes else None)


@dataclass(frozen=True, eq=False)
class RawSilhouette:
    """The readback of a silhouette pass; :meth:`finish` gives its instance ids <uint16: H, W>."""

    colour: np.ndarray
    table: _SegmentTable

    def finish(self) -> np.ndarray:
        return self.table.instance[_segment_ids(self.colour)]


class _FrustumCuller:
    """Hides the geoms outside a camera's view before the scene is built (alpha 0 makes
    ``mjv_updateScene`` skip a geom): llvmpipe's cost grows with the geoms drawn, and a camera
    sees a small part of a town. The test is conservative (bounding spheres), so every geom that
    can touch a pixel is kept. Disabled when a light casts shadows (off-screen geoms cast them).
    """

    def __init__(self, world: World, width: int, height: int) -> None:
        model = world.model
        self._model, self._data = model, world.data
        self._alpha = world.geom_alpha  # not the model's: another renderer may be culling it
        self._radius = model.geom_rbound.copy()
        self._always = (model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE) | (self._radius <= 0)
        k = world.rig[0].intrinsic
        self._tan = np.array([width / 2 / k[0, 0], height / 2 / k[1, 1]])  # half-FoV tangents
        self._sec = np.sqrt(1.0 + self._tan**2)
        self.enabled = not bool(np.any(model.light_castshadow))

    def cull(self, r_cv: np.ndarray, t: np.ndarray, option: mujoco.MjvOption) -> np.ndarray | None:
        """Set the alphas for this camera; return the model ids of the geoms the scene will hold."""
        if not self.enabled:
            return None
        p = (self._data.geom_xpos - t) @ r_cv  # [G, 3] camera frame (OpenCV)
        r = self._radius
        ahead = p[:, 2] > -r
        inside_x = np.abs(p[:, 0]) - self._tan[0] * p[:, 2] <= r * self._sec[0]
        inside_y = np.abs(p[:, 1]) - self._tan[1] * p[:, 2] <= r * self._sec[1]
        keep = (ahead & inside_x & inside_y) | self._always
        self._model.geom_rgba[:, 3] = np.where(keep, self._alpha, 0.0)
        groups = np.asarray(option.geomgroup, dtype=bool)[np.clip(self._model.geom_group, 0, 5)]
        return np.flatnonzero(keep & groups & (self._alpha > 0)).astype(np.int32)

    def restore(self) -> None:
        self._model.geom_rgba[:, 3] = self._alpha


def _scene_option(visible: tuple[int, ...]) -> mujoco.MjvOption:
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    for group in visible:
        option.geomgroup[group] = 1
    return option


def _ray_tables(k: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The camera-frame rays with z = 1 through the pixel centres, as their x per column
    <float32: W> and their y per row <float32: H>: for a pinhole without skew (MuJoCo's camera)
    x depends on the column only and y on the row only."""
    if k[0, 1] != 0 or k[1, 0] != 0 or tuple(k[2]) != (0, 0, 1):
        raise ValueError(f"the rig's intrinsics are not a pinhole without skew: {k.tolist()}")
    k_inv = np.linalg.inv(k)
    x = (np.arange(width) + 0.5) * k_inv[0, 0] + k_inv[0, 2]
    y = (np.arange(height) + 0.5) * k_inv[1, 1] + k_inv[1, 2]
    return x.astype(np.float32), y.astype(np.float32)
