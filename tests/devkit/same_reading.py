"""Assertions that two readings of one dataset (through :class:`devkit.dataset.CoUAVs`) agree."""

from __future__ import annotations

import numpy as np


def assert_agents_equal(expected, actual) -> None:
    """Two readings of one sample's swarm agree: poses, cameras, intrinsics, pictures."""
    assert [a.uav for a in actual] == [a.uav for a in expected]
    for a, b in zip(expected, actual, strict=True):
        np.testing.assert_allclose(b.ego_to_global, a.ego_to_global, atol=1e-6)
        assert list(b.cameras) == list(a.cameras)
        for direction, view in a.cameras.items():
            other = b.cameras[direction]
            np.testing.assert_allclose(other.cam_to_global, view.cam_to_global, atol=1e-6)
            np.testing.assert_allclose(other.cam_to_ego, view.cam_to_ego, atol=1e-6)
            np.testing.assert_array_equal(other.intrinsic, view.intrinsic)
            assert other.image_path.read_bytes() == view.image_path.read_bytes()


def assert_boxes_equal(expected, actual) -> None:
    """Two readings of one sample's boxes agree: tokens, poses, sizes, names, visibility."""
    assert [b.token for b in actual] == [b.token for b in expected]
    for a, b in zip(expected, actual, strict=True):
        np.testing.assert_allclose(b.center, a.center, atol=1e-6)
        np.testing.assert_allclose(b.wlh, a.wlh)
        np.testing.assert_allclose(b.rotation_matrix, a.rotation_matrix, atol=1e-6)
        assert (b.name, b.visibility_token, b.instance_token) == (
            a.name,
            a.visibility_token,
            a.instance_token,
        )
