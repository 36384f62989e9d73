"""Pure numpy geometry: quaternions ``[w, x, y, z]``, rigid transforms, cameras and boxes.

Frames (docs/architecture.md, "Frames"): global z-up metres; UAV body x forward, y left, z up; camera OpenCV
(x right, y down, z forward). MuJoCo cameras look along -z with y up; the conversion between
the two camera conventions lives here only (:data:`MJ_TO_CV`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Right-multiplying a MuJoCo camera rotation by this gives the OpenCV camera rotation.
MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------- quaternions
def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) with w >= 0 (the canonical one of q and -q). ``q``: <float: ..., 4>."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` (rotate by b, then by a). Broadcasts over leading axes."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix <float: ..., 3, 3> of quaternion(s) <float: ..., 4> (normalised first)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Canonical unit quaternion (w >= 0) of a rotation matrix <float: 3, 3> (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    trace = np.trace(r)
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return quat_normalize(np.array(q))


def axis_angle_quat(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def yaw_quat(yaw: float | np.ndarray) -> np.ndarray:
    """Quaternion(s) <..., 4> of a rotation by ``yaw`` radians about +z."""
    half = np.asarray(yaw, dtype=float) / 2
    zero = np.zeros_like(half)
    return np.stack([np.cos(half), zero, zero, np.sin(half)], axis=-1)


def quat_yaw(q: np.ndarray) -> float:
    """Heading (rotation of the body x axis about +z) of quaternion ``q``, in radians."""
    r = quat_to_matrix(q)
    return float(np.arctan2(r[1, 0], r[0, 0]))


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (intrinsic z-y'-x''), radians."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


# --------------------------------------------------------------------------- transforms
def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4×4 homogeneous transform from a 3×3 rotation (or a [w,x,y,z] quaternion) and a translation."""
    rotation = np.asarray(rotation, dtype=float)
    if rotation.shape == (4,):
        rotation = quat_to_matrix(rotation)
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = np.asarray(translation, dtype=float)
    return t


def invert_transform(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform (exact, no general matrix inverse)."""
    inv = np.eye(4)
    rt = t[:3, :3].T
    inv[:3, :3] = rt
    inv[:3, 3] = -rt @ t[:3, 3]
    return inv


def transform_points(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 transform to points <float: n, 3>."""
    points = np.asarray(points, dtype=float)
    return points @ t[:3, :3].T + t[:3, 3]


# --------------------------------------------------------------------------- cameras
def intrinsic_matrix(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """Pinhole K with square pixels and the principal point at the image centre."""
    f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


#: Camera (OpenCV) axes in the body frame for a camera looking along body +x, level.
_CV_LEVEL_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_mount_rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Rotation camera(OpenCV)→body of a camera at ``yaw`` about body z, ``pitch`` (<0 is down)."""
    return rot_z(np.radians(yaw_deg)) @ rot_y(-np.radians(pitch_deg)) @ _CV_LEVEL_FORWARD


def mujoco_to_opencv_rotation(r_mj: np.ndarray) -> np.ndarray:
    """Camera rotation in OpenCV convention from MuJoCo's (−z forward, y up); self-inverse."""
    return np.asarray(r_mj, dtype=float) @ MJ_TO_CV


def project_points(k: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    """Pixel coordinates <float: n, 2> of camera-frame points <float: n, 3> (z must be > 0)."""
    uvw = np.asarray(points_cam, dtype=float) @ np.asarray(k, dtype=float).T
    return uvw[:, :2] / uvw[:, 2:3]


def scale_intrinsics(k: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of the same camera after resizing the image by (sx, sy)."""
    out = np.array(k, dtype=float)
    out[0] *= sx
    out[1] *= sy
    return out


# --------------------------------------------------------------------------- boxes
#: Corner signs along the box's (length, width, height) axes, in devkit ``Box.corners()`` order.
_CORNER_SIGNS = np.array(
    [
        [1, 1, 1],
        [1, -1, 1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, 1],
        [-1, -1, 1],
        [-1, -1, -1],
        [-1, 1, -1],
    ],
    dtype=float,
)


def box_corners(center: np.ndarray, size_wlh: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Corners <float: ..., 8, 3> of box(es), in nuscenes-devkit ``Box.corners()`` order.

    ``center`` <..., 3>; ``size_wlh`` <..., 3> = [w, l, h] (l along the box x axis);
    ``rotation`` quaternion(s) <..., 4> or matrices <..., 3, 3>. Leading axes broadcast, so one
    call gives the corners of a whole fleet.
    """
    w, length, h = np.moveaxis(np.asarray(size_wlh, dtype=float), -1, 0)
    half_lwh = np.stack([length / 2, w / 2, h / 2], axis=-1)
    rotation = np.asarray(rotation, dtype=float)
    r = quat_to_matrix(rotation) if rotation.shape[-1] == 4 else rotation
    local = _CORNER_SIGNS * half_lwh[..., None, :]
    return local @ np.swapaxes(r, -1, -2) + np.asarray(center, dtype=float)[..., None, :]


def bev_box_polygon(center_xy: np.ndarray, length: float, width: float, yaw: float) -> np.ndarray:
    """Footprint <float: 4, 2> (counter-clockwise) of a yawed rectangle."""
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * np.array([length / 2, width / 2])
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center_xy, dtype=float)


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def ground_footprint(
    k: np.ndarray,
    width: int,
    height: int,
    cam_to_global: np.ndarray,
    per_edge: int = 8,
    max_distance_m: float = 250.0,
) -> np.ndarray:
    """Where the rays through the image border meet the ground z = 0: polygon <float: 4·e, 2>.

    Rays that miss the ground (above the horizon), or meet it farther than ``max_distance_m``
    horizontally, stop at that distance along their heading.
    """
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    border = np.concatenate(
        [
            np.stack([t * width, 0 * t], 1),
            np.stack([width + 0 * t, t * height], 1),
            np.stack([width - t * width, height + 0 * t], 1),
            np.stack([0 * t, height - t * height], 1),
        ]
    )
    rays = np.concatenate([border, np.ones((len(border), 1))], axis=1) @ np.linalg.inv(k).T
    rays = rays @ np.asarray(cam_to_global)[:3, :3].T  # [n, 3] global directions
    origin = np.asarray(cam_to_global)[:3, 3]
    horizontal = np.linalg.norm(rays[:, :2], axis=1) + 1e-12
    with np.errstate(divide="ignore"):
        reach = np.where(rays[:, 2] < 0, -origin[2] / rays[:, 2], np.inf) * horizontal
    reach = np.minimum(reach, max_distance_m)
    return origin[:2] + rays[:, :2] / horizontal[:, None] * reach[:, None]


# --------------------------------------------------------------------------- grids
#: Grid layouts: how (row, col) of a raster map to the metric axes of its plane.
#: ``"forward_left"``: the UAV-aligned BEV frame — row 0 is the +x (forward) edge, column 0 the
#: +y (left) edge. ``"north_up"``: a map of the global plane — row 0 is the +y (north) edge,
#: column 0 the −x (west) edge.
GRID_LAYOUTS = ("forward_left", "north_up")


@dataclass(frozen=True)
class Grid:
    """A raster of ``rows`` × ``cols`` cells over a ``range_m`` × ``width_m`` rectangle of a plane.

    The one home of raster ↔ metric arithmetic (town rasters, BEV maps, BEV feature grids).
    ``range_m`` is the extent along the rows (x for ``forward_left``, y for ``north_up``),
    ``width_m`` along the columns (y, resp. x); ``width_m = 0`` (the default) makes the grid
    square. Both are centred on the origin. Continuous cell coordinates: cell (r, c) spans
    ``[r, r+1) × [c, c+1)`` and has its centre at ``(r + 0.5, c + 0.5)``. With
    ``layout="forward_left"`` the centre of cell (r, c) is ``x = R/2 − (r + 0.5)·res``,
    ``y = W/2 − (c + 0.5)·res``; with ``"north_up"`` it is ``x = −W/2 + (c + 0.5)·res``,
    ``y = R/2 − (r + 0.5)·res``.
    """

    range_m: float
    m_per_cell: float
    layout: str = "forward_left"
    width_m: float = 0.0

    def __post_init__(self) -> None:
        if self.layout not in GRID_LAYOUTS:
            raise ValueError(f"unknown grid layout {self.layout!r}; choose from {GRID_LAYOUTS}")
        if self.width_m == 0:
            object.__setattr__(self, "width_m", float(self.range_m))
        if not 0 < self.m_per_cell <= min(self.range_m, self.width_m):
            raise ValueError(f"grid needs 0 < m_per_cell <= range_m, width_m, got {self}")

    @property
    def rows(self) -> int:
        """Cells along the row axis (192 for 192 m at 1 m)."""
        return int(round(self.range_m / self.m_per_cell))

    @property
    def cols(self) -> int:
        """Cells along the column axis."""
        return int(round(self.width_m / self.m_per_cell))

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``, the shape of a map on this grid."""
        return self.rows, self.cols

    @property
    def num_cells(self) -> int:
        return self.rows * self.cols

    @property
    def is_square(self) -> bool:
        return self.rows == self.cols

    @property
    def size(self) -> int:
        """Cells per side of a square grid (192 for 96 m at 0.5 m); a rectangle has none."""
        self._require_square()
        return self.rows

    @property
    def half(self) -> float:
        """Half the side of a square grid."""
        self._require_square()
        return self.range_m / 2

    def _require_square(self) -> None:
        if not self.is_square:
            raise ValueError(f"a {self.rows}x{self.cols} grid is not square: use rows, cols")

    @property
    def reach_m(self) -> float:
        """Largest distance from the centre to a point of the grid (half the diagonal)."""
        return float(np.hypot(self.range_m, self.width_m) / 2)

    def to_cells(self, xy: np.ndarray, dtype: type = np.float64) -> np.ndarray:
        """Continuous (row, col) <float: n, 2> of plane points <float: n, 2>, computed in
        ``dtype`` (``np.float32`` keeps a float32 sweep in float32, rounding included)."""
        xy = np.asarray(xy, dtype=dtype).reshape(-1, 2)
        half_rows, half_cols, res = self.range_m / 2, self.width_m / 2, self.m_per_cell
        if self.layout == "forward_left":
            return np.stack([(half_rows - xy[:, 0]) / res, (half_cols - xy[:, 1]) / res], axis=1)
        return np.stack([(half_rows - xy[:, 1]) / res, (xy[:, 0] + half_cols) / res], axis=1)

    def to_xy(self, cells: np.ndarray) -> np.ndarray:
        """Plane points <float: n, 2> of continuous (row, col) <float: n, 2>; inverse of ``to_cells``."""
        cells = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
        half_rows, half_cols, res = self.range_m / 2, self.width_m / 2, self.m_per_cell
        rows, cols = cells[:, 0], cells[:, 1]
        if self.layout == "forward_left":
            return np.stack([half_rows - rows * res, half_cols - cols * res], axis=1)
        return np.stack([cols * res - half_cols, half_rows - rows * res], axis=1)

    def cell_of(self, xy: np.ndarray, dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray]:
        """Integer ``(rows <int64: n>, cols <int64: n>)`` holding points; off-grid = outside
        ``[0, rows) × [0, cols)``."""
        cells = np.floor(self.to_cells(xy, dtype)).astype(np.int64)
        return cells[:, 0], cells[:, 1]

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """<bool: n> whether each point lies on the grid."""
        cells = self.to_cells(xy)
        return np.all((cells >= 0) & (cells < np.array(self.shape)), axis=1)

    def centre_coordinates(self) -> np.ndarray:
        """<float: rows> the metric coordinate of the cell centres along the row axis
        (x for ``forward_left``, y for ``north_up``), in row order."""
        return self.range_m / 2 - (np.arange(self.rows) + 0.5) * self.m_per_cell

    def column_centre_coordinates(self) -> np.ndarray:
        """<float: cols> the metric coordinate of the cell centres along the column axis
        (y for ``forward_left``, x for ``north_up``), in column order."""
        centres = (np.arange(self.cols) + 0.5) * self.m_per_cell
        if self.layout == "forward_left":
            return self.width_m / 2 - centres
        return centres - self.width_m / 2

    def cell_centres(self) -> np.ndarray:
        """<float: rows, cols, 2> plane coordinates (x, y) of every cell centre."""
        rows, cols = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        centres = self.to_xy(np.stack([rows.ravel(), cols.ravel()], axis=1) + 0.5)
        return centres.reshape(self.rows, self.cols, 2)


def bev_to_global(ego_to_global: np.ndarray) -> np.ndarray:
    """BEV frame → global <float64: 4, 4> of a UAV body pose <4, 4>.

    The UAV-aligned BEV frame is gravity-aligned: the body's heading only (roll and pitch
    dropped), with its origin on the ground z = 0 below the UAV.
    """
    ego_to_global = np.asarray(ego_to_global, dtype=np.float64)
    yaw = np.arctan2(ego_to_global[1, 0], ego_to_global[0, 0])
    translation = np.array([ego_to_global[0, 3], ego_to_global[1, 3], 0.0])
    return make_transform(rot_z(yaw), translation)


def global_to_bev_points(ego_to_global: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Global points <float: n, 3> (or n, 2 on the ground) in the BEV frame of a UAV pose."""
    points = np.asarray(points, dtype=np.float64)
    flat = points.shape[-1] == 2
    if flat:
        points = np.concatenate([points, np.zeros((len(points), 1))], axis=1)
    out = transform_points(invert_transform(bev_to_global(ego_to_global)), points)
    return out[:, :2] if flat else out


def bev_points_to_global(ego_to_global: np.ndarray, points: np.ndarray) -> np.ndarray:
    """BEV-frame points <float: n, 3> (or n, 2) of a UAV pose in the global frame."""
    points = np.asarray(points, dtype=np.float64)
    flat = points.shape[-1] == 2
    if flat:
        points = np.concatenate([points, np.zeros((len(points), 1))], axis=1)
    out = transform_points(bev_to_global(ego_to_global), points)
    return out[:, :2] if flat else out
