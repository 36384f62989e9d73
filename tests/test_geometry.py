"""geometry.py against MuJoCo's own routines, pyquaternion and nuscenes-devkit, over random inputs."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from nuscenes.utils.data_classes import Box
from pyquaternion import Quaternion

from coperception_uavs.core import geometry, schema

N = 1000


@pytest.fixture
def quats() -> np.ndarray:
    q = np.random.default_rng(0).normal(size=(N, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)  # [N, 4], both signs of w


def _same_rotation(a: np.ndarray, b: np.ndarray) -> None:
    """Quaternions equal up to sign (q and -q are one rotation)."""
    sign = np.sign(np.sum(a * b, axis=-1, keepdims=True))
    np.testing.assert_allclose(a, sign * b, atol=1e-9)


def _mj_mat(q: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, q)
    return out.reshape(3, 3)


def test_quat_to_matrix(quats):
    r = geometry.quat_to_matrix(quats)
    for q, m in zip(quats, r, strict=True):
        np.testing.assert_allclose(m, _mj_mat(q), atol=1e-12)
        np.testing.assert_allclose(m, Quaternion(q).rotation_matrix, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


def test_matrix_to_quat(quats):
    for q in quats:
        mat = _mj_mat(q)
        ours = geometry.matrix_to_quat(mat)
        assert ours[0] >= 0
        _same_rotation(ours, q)
        theirs = np.zeros(4)
        mujoco.mju_mat2Quat(theirs, mat.ravel())
        _same_rotation(ours, theirs)


def test_matrix_to_quat_near_half_turns():
    for axis in np.eye(3):
        for angle in (np.pi, np.pi - 1e-7):
            q = geometry.axis_angle_quat(axis, angle)
            _same_rotation(geometry.matrix_to_quat(geometry.quat_to_matrix(q)), q)


def test_quat_multiply_and_rotation(quats):
    a, b = quats, np.roll(quats, 1, axis=0)
    ours = geometry.quat_multiply(a, b)
    v = np.random.default_rng(1).normal(size=(N, 3))
    for qa, qb, qab, vec in zip(a, b, ours, v, strict=True):
        theirs = np.zeros(4)
        mujoco.mju_mulQuat(theirs, qa, qb)
        np.testing.assert_allclose(qab, theirs, atol=1e-12)
        np.testing.assert_allclose(qab, (Quaternion(qa) * Quaternion(qb)).elements, atol=1e-12)
        rotated = np.zeros(3)
        mujoco.mju_rotVecQuat(rotated, vec, qa)
        np.testing.assert_allclose(geometry.quat_to_matrix(qa) @ vec, rotated, atol=1e-12)
    # a ⊗ b rotates by b first, then by a.
    np.testing.assert_allclose(
        geometry.quat_to_matrix(ours),
        geometry.quat_to_matrix(a) @ geometry.quat_to_matrix(b),
        atol=1e-12,
    )


def test_quat_normalize_is_canonical(quats):
    q = geometry.quat_normalize(3.0 * quats)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    _same_rotation(q, quats)


def test_transforms_round_trip(quats):
    rng = np.random.default_rng(2)
    points = rng.normal(size=(50, 3)) * 10
    for q in quats[:200]:
        t = geometry.make_transform(q, rng.normal(size=3) * 100)
        np.testing.assert_allclose(geometry.make_transform(t[:3, :3], t[:3, 3]), t)
        inv = geometry.invert_transform(t)
        np.testing.assert_allclose(inv @ t, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(inv, np.linalg.inv(t), atol=1e-9)
        moved = geometry.transform_points(t, points)
        np.testing.assert_allclose(moved, points @ t[:3, :3].T + t[:3, 3])
        np.testing.assert_allclose(geometry.transform_points(inv, moved), points, atol=1e-9)


def test_box_corners_match_devkit(quats):
    rng = np.random.default_rng(3)
    centers, sizes = rng.normal(size=(300, 3)) * 50, rng.uniform(0.5, 12, (300, 3))
    expected = np.stack(
        [
            Box(c, s, Quaternion(q)).corners().T
            for c, s, q in zip(centers, sizes, quats[:300], strict=True)
        ]
    )  # [300, 8, 3]
    for i in range(0, 300, 7):  # one box at a time
        np.testing.assert_allclose(
            geometry.box_corners(centers[i], sizes[i], quats[i]), expected[i], atol=1e-9
        )
    # A whole fleet in one call, by quaternions or by matrices
    np.testing.assert_allclose(
        geometry.box_corners(centers, sizes, quats[:300]), expected, atol=1e-9
    )
    matrices = geometry.quat_to_matrix(quats[:300])
    np.testing.assert_allclose(geometry.box_corners(centers, sizes, matrices), expected, atol=1e-9)


def test_bev_box_polygon_matches_box_corners():
    rng = np.random.default_rng(4)
    for yaw in rng.uniform(-np.pi, np.pi, 100):
        center, (w, length) = rng.normal(size=2) * 30, rng.uniform(1, 10, 2)
        polygon = geometry.bev_box_polygon(center, length, w, yaw)
        corners = geometry.box_corners([*center, 1.0], [w, length, 2.0], geometry.yaw_quat(yaw))
        # Footprint = the box's top face (corners 0, 4, 5, 1 turn counter-clockwise seen from above).
        np.testing.assert_allclose(polygon, corners[[0, 4, 5, 1], :2], atol=1e-9)
        x, y = polygon[:, 0], polygon[:, 1]
        assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_intrinsics_default_rig():
    k = geometry.intrinsic_matrix(800, 450, 90.0)
    np.testing.assert_allclose(k, [[400, 0, 400], [0, 400, 225], [0, 0, 1]], atol=1e-9)
    hfov = np.degrees(2 * np.arctan(k[0, 2] / k[0, 0]))
    np.testing.assert_allclose(hfov, 90.0)
    np.testing.assert_allclose(
        geometry.scale_intrinsics(k, 0.5, 0.5), geometry.intrinsic_matrix(400, 225, 90)
    )


def test_project_points():
    k = geometry.intrinsic_matrix(800, 450, 90.0)
    pts = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 1.0], [0.0, -2.0, 4.0]])
    np.testing.assert_allclose(geometry.project_points(k, pts), [[400, 225], [800, 225], [400, 25]])


def _axes(yaw: float, pitch: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = geometry.camera_mount_rotation(yaw, pitch)
    return r[:, 0], r[:, 1], r[:, 2]  # image right, image down, optical axis (body frame)


def test_camera_mount_rotation():
    s = np.sqrt(0.5)
    right, down, axis = _axes(*schema.RIG_MOUNTS["BOTTOM"])
    np.testing.assert_allclose(axis, [0, 0, -1], atol=1e-12)  # straight down
    np.testing.assert_allclose(down, [-1, 0, 0], atol=1e-12)  # image top = forward
    right, down, axis = _axes(*schema.RIG_MOUNTS["FRONT"])
    np.testing.assert_allclose(axis, [s, 0, -s], atol=1e-12)  # -45° pitch toward +x
    np.testing.assert_allclose(right, [0, -1, 0], atol=1e-12)  # image right = body -y
    assert down[2] < 0  # image rows go downhill
    for name, expected in {"BACK": [-s, 0, -s], "LEFT": [0, s, -s], "RIGHT": [0, -s, -s]}.items():
        np.testing.assert_allclose(_axes(*schema.RIG_MOUNTS[name])[2], expected, atol=1e-12)
    for yaw, pitch in np.random.default_rng(5).uniform([-180, -90], [180, 0], (100, 2)):
        r = geometry.camera_mount_rotation(yaw, pitch)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(r), 1.0)
        assert abs(r[2, 0]) < 1e-12  # no roll: image x stays horizontal


def test_angles(quats):
    a = np.random.default_rng(6).uniform(-20, 20, N)
    w = geometry.wrap_angle(a)
    assert (w >= -np.pi).all() and (w < np.pi).all()
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-9)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-9)
    assert geometry.wrap_angle(np.pi) == pytest.approx(-np.pi)
    for yaw in w[:200]:
        q = geometry.yaw_quat(yaw)
        np.testing.assert_allclose(geometry.quat_to_matrix(q), geometry.rot_z(yaw), atol=1e-12)
        assert geometry.quat_yaw(q) == pytest.approx(float(yaw), abs=1e-9)
        assert Quaternion(q).yaw_pitch_roll[0] == pytest.approx(float(yaw), abs=1e-9)
    batch = geometry.yaw_quat(w[:200])  # [200, 4], one call for a whole fleet
    expected = np.stack([geometry.rot_z(a) for a in w[:200]])
    np.testing.assert_allclose(geometry.quat_to_matrix(batch), expected, atol=1e-12)
    # Heading of the body x axis survives small roll and pitch.
    for yaw, roll, pitch in np.random.default_rng(7).uniform(
        [-3, -0.1, -0.1], [3, 0.1, 0.1], (200, 3)
    ):
        q = geometry.matrix_to_quat(geometry.rpy_to_matrix(roll, pitch, yaw))
        assert geometry.quat_yaw(q) == pytest.approx(yaw, abs=1e-9)


# --------------------------------------------------------------------------- MuJoCo camera convention
def _camera_model(cam_quat: np.ndarray, cam_pos: np.ndarray, fovy: float) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="uav", pos=[3.0, -2.0, 20.0], quat=geometry.yaw_quat(0.7))
    body.add_camera(name="cam", pos=cam_pos, quat=cam_quat, fovy=fovy)
    ball = spec.worldbody.add_body(name="ball", mocap=True)
    ball.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.6, 0, 0], rgba=[1, 0, 0, 1])
    return spec.compile()


def test_mujoco_camera_to_opencv():
    """A MuJoCo camera's -z is the OpenCV +z; OpenCV projection equals MuJoCo's camera-frame maths."""
    rng = np.random.default_rng(8)
    k = geometry.intrinsic_matrix(800, 450, 90.0)
    for _ in range(20):
        q = rng.normal(size=4)
        model = _camera_model(q / np.linalg.norm(q), rng.normal(size=3), 60.0)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        r_mj, c = data.cam_xmat[0].reshape(3, 3), data.cam_xpos[0]
        r_cv = geometry.mujoco_to_opencv_rotation(r_mj)
        np.testing.assert_allclose(r_cv, r_mj @ geometry.MJ_TO_CV)
        np.testing.assert_allclose(r_cv[:, 2], -r_mj[:, 2])  # optical axis
        np.testing.assert_allclose(r_cv[:, 1], -r_mj[:, 1])  # image down = MuJoCo -y (y is up)
        np.testing.assert_allclose(geometry.mujoco_to_opencv_rotation(r_cv), r_mj)  # self-inverse
        point = c + r_cv @ np.array([*rng.uniform(-3, 3, 2), rng.uniform(2, 30)])
        p_mj = r_mj.T @ (point - c)
        depth = -p_mj[2]  # MuJoCo looks along -z
        expected = [400 + 400 * p_mj[0] / depth, 225 - 400 * p_mj[1] / depth]  # rows go down
        p_cv = geometry.transform_points(
            geometry.invert_transform(geometry.make_transform(r_cv, c)), point[None]
        )
        np.testing.assert_allclose(geometry.project_points(k, p_cv)[0], expected, atol=1e-8)


def test_mujoco_render_matches_projection():
    """A red ball rendered by MuJoCo lands where the OpenCV projection (K from fovy) puts it."""
    width, height, hfov = 160, 90, 90.0
    k = geometry.intrinsic_matrix(width, height, hfov)
    fovy = np.degrees(2 * np.arctan(height / 2 / k[1, 1]))  # MuJoCo's vertical field of view
    cam_to_body = geometry.camera_mount_rotation(*schema.RIG_MOUNTS["FRONT"])
    cam_quat = geometry.matrix_to_quat(cam_to_body @ geometry.MJ_TO_CV)  # MuJoCo camera frame
    model = _camera_model(cam_quat, np.zeros(3), fovy)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    r_cv = geometry.mujoco_to_opencv_rotation(data.cam_xmat[0].reshape(3, 3))
    c = data.cam_xpos[0]
    target = c + r_cv @ np.array([3.0, 1.5, 12.0])  # right of and below the image centre
    data.mocap_pos[0] = target
    mujoco.mj_forward(model, data)
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as e:  # no OpenGL on this machine
        pytest.skip(f"no MuJoCo rendering context: {e}")
    with renderer:
        renderer.update_scene(data, camera="cam")
        rgb = renderer.render().astype(int)
    red = rgb[..., 0] > rgb[..., 1] + 60  # lit by MuJoCo's headlight
    assert red.sum() > 10
    rows, cols = np.nonzero(red)
    u, v = geometry.project_points(k, (r_cv.T @ (target - c))[None])[0]
    assert abs(cols.mean() + 0.5 - u) < 1.0 and abs(rows.mean() + 0.5 - v) < 1.0


# --------------------------------------------------------------------------- grids
def test_forward_left_grid_convention() -> None:
    grid = geometry.Grid(96.0, 0.5)
    assert grid.size == 192
    # row 0 = forward edge, column 0 = left edge; cell centres at R/2 - (i + 0.5) res
    np.testing.assert_allclose(grid.to_xy([[0.5, 0.5]]), [[47.75, 47.75]])
    np.testing.assert_allclose(grid.to_cells([[47.75, -47.75]]), [[0.5, 191.5]])


def test_north_up_grid_convention() -> None:
    grid = geometry.Grid(200.0, 0.1, "north_up")
    # row 0 = north edge (y = +R/2), column 0 = west edge (x = -R/2)
    np.testing.assert_allclose(grid.to_xy([[0.5, 0.5]]), [[-99.95, 99.95]])
    rows, cols = grid.cell_of(np.array([[-99.99, 99.99], [99.99, -99.99], [100.0, 0.0]]))
    assert rows.tolist() == [0, 1999, 1000] and cols.tolist() == [0, 1999, 2000]
    assert grid.contains(np.array([[100.0, 0.0], [0.0, 0.0]])).tolist() == [False, True]


@pytest.mark.parametrize("layout", geometry.GRID_LAYOUTS)
def test_grid_round_trips_points_and_cell_centres(layout: str) -> None:
    rng = np.random.default_rng(7)
    res = float(rng.uniform(0.1, 2.0))
    grid = geometry.Grid(res * int(rng.integers(20, 400)), res, layout)
    xy = rng.uniform(-grid.half, grid.half, size=(1000, 2)) * (1 - 1e-9)
    np.testing.assert_allclose(grid.to_xy(grid.to_cells(xy)), xy, atol=1e-9)
    rows, cols = grid.cell_of(xy)
    centres = grid.cell_centres()[rows, cols]
    assert np.all(np.abs(centres - xy) <= grid.m_per_cell / 2 + 1e-9)


def test_bev_frame_round_trips_through_global() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = geometry.quat_normalize(rng.normal(size=4) * [1, 0.05, 0.05, 1])
        pose = geometry.make_transform(q, rng.uniform(-300, 300, 3) + [0, 0, 60])
        points = rng.uniform(-200, 200, size=(20, 3))
        bev = geometry.global_to_bev_points(pose, points)
        np.testing.assert_allclose(geometry.bev_points_to_global(pose, bev), points, atol=1e-9)
        # gravity-aligned: heights are kept, the origin is on the ground below the UAV
        np.testing.assert_allclose(bev[:, 2], points[:, 2], atol=1e-9)
        below = geometry.global_to_bev_points(pose, pose[None, :2, 3])
        np.testing.assert_allclose(below, [[0.0, 0.0]], atol=1e-9)
