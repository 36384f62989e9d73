"""The per-UAV camera rig: channel order, intrinsics, extrinsics."""

from __future__ import annotations

import numpy as np
import pytest

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.config import RigConfig
from generator.scene.rig import build_rig


def test_five_cameras_in_direction_order():
    rig = build_rig(RigConfig())
    assert tuple(c.direction for c in rig) == schema.DIRECTIONS
    assert [schema.channel_name(c.direction, 2) for c in rig][:2] == [
        "CAM_BOTTOM_id_2",
        "CAM_FRONT_id_2",
    ]


def test_default_intrinsics():
    for cam in build_rig(RigConfig()):
        assert (cam.width, cam.height) == (800, 450)
        np.testing.assert_allclose(
            cam.intrinsic, [[400, 0, 400], [0, 400, 225], [0, 0, 1]], atol=1e-9
        )
        assert cam.fovy_deg == pytest.approx(np.degrees(2 * np.arctan(225 / 400)))


@pytest.mark.parametrize(("width", "height", "focal"), [(400, 225, 200.0), (1600, 900, 800.0)])
def test_intrinsics_scale_with_resolution(width, height, focal):
    cam = build_rig(RigConfig(width=width, height=height))[0]
    np.testing.assert_allclose(
        cam.intrinsic, [[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]]
    )


def test_rotations_are_proper():
    for cam in build_rig(RigConfig()):
        np.testing.assert_allclose(cam.rotation.T @ cam.rotation, np.eye(3), atol=1e-12)
        assert np.linalg.det(cam.rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(
            geometry.quat_to_matrix(cam.quaternion), cam.rotation, atol=1e-12
        )
        np.testing.assert_allclose(cam.cam_to_body[:3, :3], cam.rotation)
        np.testing.assert_allclose(cam.cam_to_body[:3, 3], cam.translation)


def test_optical_axes_follow_the_mounts():
    for cam in build_rig(RigConfig()):
        yaw, pitch = np.radians(schema.RIG_MOUNTS[cam.direction])
        expected = [np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)]
        np.testing.assert_allclose(cam.rotation[:, 2], expected, atol=1e-12)
        assert cam.rotation[2, 0] == pytest.approx(0.0, abs=1e-12)  # image x horizontal: no roll
        # Lenses sit just below the body, pushed out along their viewing direction.
        assert np.linalg.norm(cam.translation) < 0.5 and cam.translation[2] < 0
        np.testing.assert_allclose(np.cross(cam.translation[:2], expected[:2]), 0.0, atol=1e-9)


def test_rig_is_the_same_for_every_call():
    a, b = build_rig(RigConfig()), build_rig(RigConfig())
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.rotation, y.rotation)
        np.testing.assert_array_equal(x.translation, y.translation)
