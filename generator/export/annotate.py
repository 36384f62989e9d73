"""2D boxes, visibility and the choice of annotated vehicles, from rendered instance maps.

Pure numpy on arrays the renderer produced; no MuJoCo here.

Per camera, :func:`annotate_camera` turns the camera's instance map (vehicles as seen, the static
world occluding them) and its silhouette map (vehicles only, static world hidden) into one
:class:`CameraBox` per vehicle with at least one visible pixel:

- ``projected``: the nuscenes-devkit 2D box (``export_2d_annotations_as_json.py``): the box corners
  in front of the camera are projected, and the bounds of their convex hull clipped to the image
  are kept (:func:`project_box_2d`);
- ``tight``: the tight box of the vehicle's visible pixels, ``(x1, y1, x2, y2)`` with exclusive max;
- ``visible_fraction`` = visible pixels / silhouette pixels, clipped to [0, 1].

Per sample, :func:`annotate_sample` gathers the swarm's cameras: a vehicle gets a 3D annotation
iff it has at least ``cfg.min_visible_pixels`` visible pixels in at least one camera and its
horizontal distance to the nearest UAV is at most ``cfg.range_m``. The result keeps, per selected
vehicle, the best visible fraction over the cameras that see it, its nuScenes visibility token,
its total visible pixels and those cameras; and per channel the boxes of the selected vehicles.
A selected vehicle appears in every camera that sees at least one of its pixels, even where that
camera alone has fewer than ``cfg.min_visible_pixels``.

``projected`` is None where the devkit would export no box (the box misses the image, or fewer
than three of its corners are in front of the camera) even though pixels are visible; the
writer then has only ``tight``. Per sample::

    corners = vehicle_box_corners(states, vehicles)
    boxes = {channel: annotate_camera(instance, silhouette, cam_to_global, k, w, h, corners), ...}
    result = annotate_sample(boxes, states.xy, uav_positions[:, :2], vehicles, cfg.annotation)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.config import AnnotationConfig
from generator.export.protocols import VehiclePoses, VehicleRecord

Box2D = tuple[float, float, float, float]
PixelBox = tuple[int, int, int, int]


# --------------------------------------------------------------------------- projected boxes
def project_box_2d(
    corners_global: np.ndarray, cam_to_global: np.ndarray, k: np.ndarray, width: int, height: int
) -> Box2D | None:
    """The devkit's exported 2D box of a 3D box, or None when it misses the image.

    Same semantics as nuscenes-devkit ``get_2d_boxes``: corners with camera z > 0 are projected
    (``view_points(..., normalize=True)``), and ``post_process_coords`` returns the bounds of their
    convex hull intersected with the image ``[0, width] × [0, height]``. Where the devkit's
    intersection has no area (fewer than three corners in front, or a hull that only touches the
    image; the devkit itself fails there), this returns None.

    :param corners_global: <float: 8, 3> box corners in the global frame.
    :param cam_to_global: <float: 4, 4> camera (OpenCV axes) to global transform.
    :param k: <float: 3, 3> camera intrinsics.
    :return: ``(x1, y1, x2, y2)`` in pixels, or None.
    """
    return project_boxes_2d(np.asarray(corners_global)[None], cam_to_global, k, width, height)[0]


def project_boxes_2d(
    corners_global: np.ndarray, cam_to_global: np.ndarray, k: np.ndarray, width: int, height: int
) -> list[Box2D | None]:
    """:func:`project_box_2d` of many boxes <float: B, 8, 3> seen by one camera."""
    corners = np.asarray(corners_global, dtype=float).reshape(-1, 8, 3)
    global_to_cam = geometry.invert_transform(cam_to_global)
    cam = corners @ global_to_cam[:3, :3].T + global_to_cam[:3, 3]  # [B, 8, 3]
    uvw = cam @ np.asarray(k, dtype=float).T
    front = cam[..., 2] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[..., :2] / uvw[..., 2:3]  # [B, 8, 2]; only corners in front are used
    in_image = front & np.all((uv >= 0) & (uv <= [width, height]), axis=-1)
    # A box whose corners are all in front and in the image is its own clipped hull's bounds.
    lo, hi = uv.min(axis=1).tolist(), uv.max(axis=1).tolist()
    boxes: list[Box2D | None] = []
    for b, whole in enumerate(in_image.all(axis=1).tolist()):
        if whole:
            boxes.append((lo[b][0], lo[b][1], hi[b][0], hi[b][1]))
        else:
            boxes.append(_clipped_hull_bounds(uv[b][front[b]].tolist(), width, height))
    return boxes


#: Clipped hulls of smaller area (px²) only touch the image: the devkit has no box for them.
_MIN_AREA_PX2 = 1e-9


def _clipped_hull_bounds(points: list[list[float]], width: int, height: int) -> Box2D | None:
    """Bounds of the convex hull of 2D points clipped to the image; None if that has no area."""
    hull = _convex_hull(points)
    if len(hull) < 3:  # fewer than three corners in front, or all on one line
        return None
    clipped = _clip_to_rectangle(hull, float(width), float(height))
    if len(clipped) < 3 or _polygon_area(clipped) <= _MIN_AREA_PX2:
        return None
    xs, ys = zip(*clipped, strict=True)
    return min(xs), min(ys), max(xs), max(ys)


def _convex_hull(points: list[list[float]]) -> list[tuple[float, float]]:
    """Counter-clockwise convex hull (Andrew's monotone chain) of a few 2D points."""
    pts = sorted({(p[0], p[1]) for p in points})
    if len(pts) < 3:
        return pts

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and _cross(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return lower[:-1] + upper[:-1]


def _cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _clip_to_rectangle(
    polygon: list[tuple[float, float]], width: float, height: float
) -> list[tuple[float, float]]:
    """Sutherland–Hodgman clip of a convex polygon to ``[0, width] × [0, height]``."""
    # Each half-plane as (axis, bound, keep_below).
    for axis, bound, below in (
        (0, 0.0, False),
        (0, width, True),
        (1, 0.0, False),
        (1, height, True),
    ):
        if not polygon:
            break
        polygon = _clip_half_plane(polygon, axis, bound, below)
    return polygon


def _clip_half_plane(
    polygon: list[tuple[float, float]], axis: int, bound: float, below: bool
) -> list[tuple[float, float]]:
    def inside(p: tuple[float, float]) -> bool:
        return p[axis] <= bound if below else p[axis] >= bound

    out: list[tuple[float, float]] = []
    prev = polygon[-1]
    for cur in polygon:
        if inside(cur) != inside(prev):
            t = (bound - prev[axis]) / (cur[axis] - prev[axis])
            crossing = (prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1]))
            out.append((bound, crossing[1]) if axis == 0 else (crossing[0], bound))
        if inside(cur):
            out.append(cur)
        prev = cur
    return out


def _polygon_area(polygon: list[tuple[float, float]]) -> float:
    twice = sum(
        a[0] * b[1] - b[0] * a[1] for a, b in zip(polygon, polygon[1:] + polygon[:1], strict=True)
    )
    return 0.5 * abs(twice)


# --------------------------------------------------------------------------- instance maps
@dataclass(frozen=True)
class InstanceStats:
    """Every non-zero instance of a map: ``ids`` <int: K> ascending, ``pixels`` <int: K>,
    ``boxes`` <int: K, 4> tight ``(x1, y1, x2, y2)`` with exclusive max."""

    ids: np.ndarray
    pixels: np.ndarray
    boxes: np.ndarray


def tight_box(instance_map: np.ndarray, instance_id: int) -> PixelBox | None:
    """Tight box ``(x1, y1, x2, y2)`` (exclusive max) of one instance's pixels, or None if absent.

    :param instance_map: <uint16: H, W> instance ids, 0 = none.
    """
    mask = instance_map == instance_id
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def instance_pixel_counts(instance_map: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(ids <int: K>, pixels <int: K>)`` of every non-zero instance of <uint16: H, W>."""
    flat = instance_map.ravel()
    counts = np.bincount(flat[flat != 0])
    ids = np.flatnonzero(counts)
    return ids, counts[ids]


def instance_stats(instance_map: np.ndarray) -> InstanceStats:
    """Pixel counts and tight boxes of all instances of <uint16: H, W> in one pass."""
    width = instance_map.shape[1]
    flat = instance_map.ravel()
    index = np.flatnonzero(flat != 0)
    # A stable sort keeps each instance's pixels in raster order: first/last give the row range.
    order = np.argsort(flat[index], kind="stable")
    index = index[order]
    counts = np.bincount(flat[index])
    ids = np.flatnonzero(counts)
    pixels = counts[ids]
    if ids.size == 0:
        return InstanceStats(ids, pixels, np.zeros((0, 4), dtype=np.int64))
    start = np.cumsum(pixels) - pixels
    rows, cols = np.divmod(index, width)
    boxes = np.stack(
        [
            np.minimum.reduceat(cols, start),
            rows[start],
            np.maximum.reduceat(cols, start) + 1,
            rows[start + pixels - 1] + 1,
        ],
        axis=1,
    )
    return InstanceStats(ids, pixels, boxes)


# --------------------------------------------------------------------------- per camera
@dataclass(frozen=True)
class CameraBox:
    """One vehicle seen by one camera."""

    instance: int
    projected: Box2D | None  # devkit 2D box, None when it has no area in the image
    tight: PixelBox  # (x1, y1, x2, y2), exclusive max, of the visible pixels
    visible_pixels: int
    silhouette_pixels: int  # pixels of the vehicle with the static world hidden
    visible_fraction: float  # visible / silhouette in [0, 1]; 0 when the silhouette is empty


def visible_fraction(visible_pixels: int, silhouette_pixels: int) -> float:
    """``visible / silhouette`` clipped to [0, 1]; 0 for an empty silhouette."""
    if silhouette_pixels <= 0:
        return 0.0
    return float(min(1.0, max(0.0, visible_pixels / silhouette_pixels)))


def annotate_camera(
    instance_map: np.ndarray,
    silhouette_map: np.ndarray | None,
    camera_to_global: np.ndarray,
    k: np.ndarray,
    width: int,
    height: int,
    corners_by_instance: Mapping[int, np.ndarray],
) -> list[CameraBox]:
    """Boxes of the vehicles with at least one visible pixel, sorted by instance id.

    :param instance_map: <uint16: height, width> vehicle instance ids as rendered, 0 = none.
    :param silhouette_map: <uint16: height, width> the same with the static world hidden; may be
        None only when ``instance_map`` shows no vehicle.
    :param camera_to_global: <float: 4, 4> camera (OpenCV axes) to global transform.
    :param k: <float: 3, 3> intrinsics.
    :param corners_by_instance: instance id -> <float: 8, 3> global box corners
        (:func:`vehicle_box_corners`); must hold every id in ``instance_map``.
    :raises ValueError: on a map of another size, an unknown instance id, or a missing silhouette.
    """
    if instance_map.shape != (height, width):
        raise ValueError(f"instance map is {instance_map.shape}, camera is {(height, width)}")
    stats = instance_stats(instance_map)
    if stats.ids.size == 0:
        return []
    if silhouette_map is None:
        raise ValueError("vehicles are visible but no silhouette map was given")
    if silhouette_map.shape != instance_map.shape:
        raise ValueError(
            f"silhouette map is {silhouette_map.shape}, instance map is {instance_map.shape}"
        )
    unknown = [int(i) for i in stats.ids if int(i) not in corners_by_instance]
    if unknown:
        raise ValueError(f"instance ids without a 3D box: {unknown}")
    silhouette = _counts_lookup(*instance_pixel_counts(silhouette_map))
    ids = stats.ids.tolist()
    corners = np.stack([corners_by_instance[i] for i in ids])
    projected = project_boxes_2d(corners, camera_to_global, k, width, height)
    boxes = []
    for instance, visible, tight, box in zip(
        ids, stats.pixels.tolist(), stats.boxes.tolist(), projected, strict=True
    ):
        sil = silhouette.get(instance, 0)
        fraction = visible_fraction(visible, sil)
        boxes.append(CameraBox(instance, box, tuple(tight), visible, sil, fraction))
    return boxes


def _counts_lookup(ids: np.ndarray, pixels: np.ndarray) -> dict[int, int]:
    return dict(zip(ids.tolist(), pixels.tolist(), strict=True))


# --------------------------------------------------------------------------- per sample
@dataclass(frozen=True)
class AnnotatedVehicle:
    """A vehicle selected for a 3D annotation in one sample."""

    instance: int
    best_fraction: float  # best visible fraction over the cameras that see it
    visibility_token: str  # nuScenes bin of best_fraction (schema.visibility_token)
    visible_pixels: int  # summed over the swarm's cameras
    channels: tuple[str, ...]  # cameras with >= 1 visible pixel, in the input's channel order
    distance_m: float  # horizontal distance to the nearest UAV


@dataclass(frozen=True)
class SampleAnnotation:
    """Selected vehicles (sorted by instance) and, per channel, their boxes (sorted by instance)."""

    vehicles: tuple[AnnotatedVehicle, ...]
    camera_boxes: dict[str, tuple[CameraBox, ...]]

    @property
    def instances(self) -> tuple[int, ...]:
        return tuple(v.instance for v in self.vehicles)

    @property
    def visibility(self) -> tuple[str, ...]:
        """Visibility tokens, parallel to :attr:`instances`."""
        return tuple(v.visibility_token for v in self.vehicles)


def annotate_sample(
    camera_boxes: Mapping[str, Sequence[CameraBox]],
    vehicle_xy: np.ndarray,
    uav_xy: np.ndarray,
    vehicles: Sequence[VehicleRecord],
    cfg: AnnotationConfig,
) -> SampleAnnotation:
    """Choose the vehicles of a sample's 3D annotations from all the swarm's camera boxes.

    :param camera_boxes: channel -> :func:`annotate_camera` boxes, for every camera of the sample.
    :param vehicle_xy: <float: V, 2> global vehicle positions (``VehicleStates.xy``).
    :param uav_xy: <float: N, 2> global positions of the UAVs.
    :param vehicles: the flight's ``traffic.Vehicle`` records (``instance``), ``vehicle_xy`` order.
    :raises ValueError: when a box names an instance that is not one of ``vehicles``.
    """
    ids = [int(v.instance) for v in vehicles]
    distances = _nearest_uav_distance(
        np.asarray(vehicle_xy, dtype=float), np.asarray(uav_xy, dtype=float)
    )
    distance_of = dict(zip(ids, distances.tolist(), strict=True))
    seen: dict[int, list[tuple[str, CameraBox]]] = {}
    for channel, boxes in camera_boxes.items():
        for box in boxes:
            if box.instance not in distance_of:
                raise ValueError(
                    f"{channel}: instance {box.instance} is not a vehicle of the flight"
                )
            seen.setdefault(box.instance, []).append((channel, box))
    selected = {
        instance: _aggregate(instance, views, distance_of[instance])
        for instance, views in sorted(seen.items())
        if distance_of[instance] <= cfg.range_m
        and max(b.visible_pixels for _, b in views) >= cfg.min_visible_pixels
    }
    per_channel = {
        channel: tuple(
            sorted((b for b in boxes if b.instance in selected), key=lambda b: b.instance)
        )
        for channel, boxes in camera_boxes.items()
    }
    return SampleAnnotation(tuple(selected.values()), per_channel)


def _nearest_uav_distance(vehicle_xy: np.ndarray, uav_xy: np.ndarray) -> np.ndarray:
    """<float: V> horizontal distance of each vehicle <V, 2> to the nearest UAV <N, 2>."""
    if len(vehicle_xy) == 0:
        return np.zeros(0)
    diff = vehicle_xy.reshape(-1, 1, 2) - uav_xy.reshape(1, -1, 2)
    return np.sqrt((diff**2).sum(axis=-1)).min(axis=1)


def _aggregate(
    instance: int, views: list[tuple[str, CameraBox]], distance: float
) -> AnnotatedVehicle:
    best = max(b.visible_fraction for _, b in views)
    return AnnotatedVehicle(
        instance=instance,
        best_fraction=best,
        visibility_token=schema.visibility_token(best),
        visible_pixels=sum(b.visible_pixels for _, b in views),
        channels=tuple(channel for channel, _ in views),
        distance_m=float(distance),
    )


# --------------------------------------------------------------------------- 3D boxes
def vehicle_box_corners(
    states: VehiclePoses, vehicles: Sequence[VehicleRecord]
) -> dict[int, np.ndarray]:
    """Global box corners <float: 8, 3> (devkit ``Box.corners()`` order) per vehicle instance.

    :param states: ``traffic.VehicleStates`` (``xy`` <V, 2>, ``yaw`` <V>), in ``vehicles`` order.
    :param vehicles: ``traffic.Vehicle`` records (``instance``, ``size`` = [w, l, h]).
    """
    sizes = np.array([v.size for v in vehicles], dtype=float).reshape(-1, 3)
    centers = np.column_stack([np.asarray(states.xy, dtype=float).reshape(-1, 2), sizes[:, 2] / 2])
    quats = geometry.yaw_quat(np.asarray(states.yaw, dtype=float).reshape(-1))
    boxes = geometry.box_corners(centers, sizes, quats)
    return {int(v.instance): box for v, box in zip(vehicles, boxes, strict=True)}
