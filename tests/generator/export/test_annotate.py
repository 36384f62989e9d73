"""Tests of generator/export/annotate.py: devkit 2D boxes, tight boxes, visibility, annotation
choice."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from nuscenes.scripts.export_2d_annotations_as_json import post_process_coords
from nuscenes.utils.data_classes import Box
from nuscenes.utils.geometry_utils import view_points
from pyquaternion import Quaternion

from coperception_uavs.core import geometry
from coperception_uavs.core.config import AnnotationConfig
from generator.export import annotate
from generator.export.annotate import CameraBox

W, H = 800, 450
K = geometry.intrinsic_matrix(W, H, 90.0)


def _random_camera(rng: np.random.Generator) -> np.ndarray:
    """A camera-to-global transform with a random position and orientation."""
    q = geometry.quat_normalize(rng.normal(size=4))
    return geometry.make_transform(q, rng.uniform(-20, 20, size=3))


def _devkit_box_2d(
    center: np.ndarray, size: np.ndarray, q: np.ndarray, cam_to_global: np.ndarray
) -> tuple[float, float, float, float] | None | str:
    """The devkit's own get_2d_boxes steps; "degenerate" where the devkit itself fails."""
    box = Box(center, size, Quaternion(q))
    box.translate(-cam_to_global[:3, 3])
    box.rotate(Quaternion(matrix=cam_to_global[:3, :3]).inverse)
    corners = box.corners()
    corners = corners[:, np.argwhere(corners[2, :] > 0).flatten()]
    coords = view_points(corners, K, True).T[:, :2].tolist()
    try:
        return post_process_coords(coords, imsize=(W, H))
    except (AttributeError, ValueError):  # the intersection is a point or a line
        return "degenerate"


def test_projected_box_equals_devkit_post_process_coords() -> None:
    rng = np.random.default_rng(0)
    kinds = {"inside": 0, "clipped": 0, "behind": 0, "none": 0}
    for _ in range(600):
        cam = _random_camera(rng)
        # Boxes around the camera's view: in front, around the image borders and straddling z = 0.
        near = rng.random() < 0.3
        local = (
            rng.uniform([-8, -5, -3], [8, 5, 4])
            if near
            else rng.uniform([-25, -20, 0], [25, 20, 30])
        )
        center = geometry.transform_points(cam, local[None])[0]
        size = rng.uniform(0.5, 12.0, size=3)
        q = geometry.quat_normalize(rng.normal(size=4))
        expected = _devkit_box_2d(center, size, q, cam)
        corners = geometry.box_corners(center, size, q)
        got = annotate.project_box_2d(corners, cam, K, W, H)
        if expected == "degenerate" or expected is None:
            assert got is None
            kinds["none"] += 1
            continue
        assert got is not None
        np.testing.assert_allclose(got, expected, atol=1e-6)
        z = geometry.transform_points(geometry.invert_transform(cam), corners)[:, 2]
        uv = geometry.project_points(
            K, geometry.transform_points(geometry.invert_transform(cam), corners)
        )
        if (z <= 0).any():
            kinds["behind"] += 1
        elif ((uv < 0) | (uv > [W, H])).any():
            kinds["clipped"] += 1
        else:
            kinds["inside"] += 1
    assert all(n >= 20 for n in kinds.values()), kinds


def test_projected_box_of_a_box_straight_ahead() -> None:
    cam = np.eye(4)  # camera at the origin looking along global +z
    corners = geometry.box_corners([0.0, 0.0, 10.0], [2.0, 2.0, 2.0], np.eye(3))
    x1, y1, x2, y2 = annotate.project_box_2d(corners, cam, K, W, H)
    # The near face (z = 9) spans ±1 m: 400 ± 400/9 by 225 ± 400/9.
    np.testing.assert_allclose(
        [x1, y1, x2, y2], [400 - 400 / 9, 225 - 400 / 9, 400 + 400 / 9, 225 + 400 / 9]
    )


def test_projected_box_behind_or_beside_the_camera_is_none() -> None:
    cam = np.eye(4)
    behind = geometry.box_corners([0.0, 0.0, -10.0], [2.0, 2.0, 2.0], np.eye(3))
    beside = geometry.box_corners([50.0, 0.0, 5.0], [2.0, 2.0, 2.0], np.eye(3))
    assert annotate.project_box_2d(behind, cam, K, W, H) is None
    assert annotate.project_box_2d(beside, cam, K, W, H) is None


# --------------------------------------------------------------------------- instance maps
def _map_with_blocks() -> np.ndarray:
    m = np.zeros((H, W), dtype=np.uint16)
    m[10:20, 30:45] = 3
    m[100:101, 700:800] = 7  # touches the right border
    m[440:450, 0:2] = 2  # bottom-left corner
    m[15, 50] = 3  # a stray pixel of 3 widens its box
    return m


def test_tight_box_of_synthetic_masks() -> None:
    m = _map_with_blocks()
    assert annotate.tight_box(m, 3) == (30, 10, 51, 20)
    assert annotate.tight_box(m, 7) == (700, 100, 800, 101)
    assert annotate.tight_box(m, 2) == (0, 440, 2, 450)
    assert annotate.tight_box(m, 5) is None


def test_instance_stats_matches_per_instance_tight_box() -> None:
    rng = np.random.default_rng(1)
    m = np.zeros((H, W), dtype=np.uint16)
    for _ in range(40):
        r, c = rng.integers(0, H), rng.integers(0, W)
        m[r : r + rng.integers(1, 40), c : c + rng.integers(1, 80)] = rng.integers(1, 65535)
    stats = annotate.instance_stats(m)
    expected_ids = np.unique(m[m != 0])
    np.testing.assert_array_equal(stats.ids, expected_ids)
    for i, instance in enumerate(stats.ids):
        assert tuple(stats.boxes[i]) == annotate.tight_box(m, int(instance))
        assert stats.pixels[i] == np.count_nonzero(m == instance)
    ids, pixels = annotate.instance_pixel_counts(m)
    np.testing.assert_array_equal(ids, stats.ids)
    np.testing.assert_array_equal(pixels, stats.pixels)


def test_instance_stats_of_an_empty_map() -> None:
    stats = annotate.instance_stats(np.zeros((H, W), dtype=np.uint16))
    assert stats.ids.size == 0 and stats.pixels.size == 0 and stats.boxes.shape == (0, 4)


# --------------------------------------------------------------------------- per camera
def _camera_looking_down(height: float = 40.0) -> np.ndarray:
    """Camera above the origin looking straight down (image x = global +x, image y = global −y)."""
    rotation = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    return geometry.make_transform(rotation, [0.0, 0.0, height])


def _corners(instances: list[int]) -> dict[int, np.ndarray]:
    return {
        i: geometry.box_corners([2.0 * i, 0.0, 0.75], [1.8, 4.5, 1.5], np.eye(3)) for i in instances
    }


def test_visible_fraction_with_occlusion() -> None:
    silhouette = np.zeros((H, W), dtype=np.uint16)
    silhouette[100:110, 100:110] = 1  # 100 pixels
    silhouette[200:210, 300:304] = 2  # 40 pixels
    visible = silhouette.copy()
    visible[100:104, 100:110] = 0  # a roof hides 40 % of vehicle 1
    visible[300, 300] = 4  # vehicle 4: visible, but no silhouette (renderer mismatch)
    boxes = annotate.annotate_camera(
        visible, silhouette, _camera_looking_down(), K, W, H, _corners([1, 2, 4])
    )
    assert [b.instance for b in boxes] == [1, 2, 4]
    one, two, four = boxes
    assert (one.visible_pixels, one.silhouette_pixels, one.visible_fraction) == (60, 100, 0.6)
    assert one.tight == (100, 104, 110, 110)
    assert (two.visible_fraction, four.visible_fraction) == (1.0, 0.0)
    assert one.projected is not None


def test_visible_fraction_is_clipped() -> None:
    assert annotate.visible_fraction(12, 10) == 1.0
    assert annotate.visible_fraction(5, 0) == 0.0
    assert annotate.visible_fraction(1, 4) == 0.25


def test_annotate_camera_without_vehicles_needs_no_silhouette() -> None:
    empty = np.zeros((H, W), dtype=np.uint16)
    assert annotate.annotate_camera(empty, None, _camera_looking_down(), K, W, H, {}) == []


def test_annotate_camera_rejects_inconsistent_inputs() -> None:
    m = np.zeros((H, W), dtype=np.uint16)
    m[5, 5] = 9
    cam = _camera_looking_down()
    with pytest.raises(ValueError, match="silhouette"):
        annotate.annotate_camera(m, None, cam, K, W, H, _corners([9]))
    with pytest.raises(ValueError, match="without a 3D box"):
        annotate.annotate_camera(m, m, cam, K, W, H, _corners([1]))
    with pytest.raises(ValueError, match="camera is"):
        annotate.annotate_camera(m[:, :400], m[:, :400], cam, K, W, H, _corners([9]))


# --------------------------------------------------------------------------- per sample
def _vehicles(instances: list[int]) -> list[SimpleNamespace]:
    return [SimpleNamespace(instance=i, size=(1.8, 4.5, 1.5)) for i in instances]


def _box(instance: int, visible: int, fraction: float) -> CameraBox:
    return CameraBox(instance, (0.0, 0.0, 1.0, 1.0), (0, 0, 1, 1), visible, 100, fraction)


def test_annotate_sample_range_and_min_pixel_rules() -> None:
    cfg = AnnotationConfig(range_m=100.0, min_visible_pixels=5)
    boxes = {
        "CAM_FRONT_id_0": [_box(1, 4, 0.3), _box(2, 50, 0.5), _box(3, 50, 0.9)],
        "CAM_BACK_id_1": [_box(1, 5, 0.4), _box(4, 4, 0.8)],
    }
    instances = [1, 2, 3, 4, 5]
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [250.0, 0.0], [0.0, 5.0], [0.0, 0.0]])
    uav_xy = np.array([[0.0, 0.0], [200.0, 100.0]])
    result = annotate.annotate_sample(boxes, xy, uav_xy, _vehicles(instances), cfg)
    # 1: 5 pixels in one camera; 2: near; 3: 111.8 m from the second UAV; 4: only 4 pixels; 5: unseen.
    assert result.instances == (1, 2) and result.visibility == ("2", "2")
    one, two = result.vehicles
    assert (one.best_fraction, one.visibility_token, one.visible_pixels) == (0.4, "2", 9)
    assert one.channels == ("CAM_FRONT_id_0", "CAM_BACK_id_1")
    assert (two.visibility_token, two.distance_m) == ("2", 10.0)
    assert [b.instance for b in result.camera_boxes["CAM_FRONT_id_0"]] == [1, 2]
    assert [b.instance for b in result.camera_boxes["CAM_BACK_id_1"]] == [1]


def test_annotate_sample_range_is_inclusive() -> None:
    cfg = AnnotationConfig(range_m=100.0)
    boxes = {"CAM_BOTTOM_id_0": [_box(1, 10, 1.0), _box(2, 10, 1.0)]}
    xy = np.array([[100.0, 0.0], [100.0, 0.001]])
    result = annotate.annotate_sample(boxes, xy, np.zeros((1, 2)), _vehicles([1, 2]), cfg)
    assert result.instances == (1,)


@pytest.mark.parametrize(
    ("fraction", "token"),
    [(0.0, "1"), (0.399, "1"), (0.4, "2"), (0.6, "3"), (0.8, "4"), (1.0, "4")],
)
def test_visibility_bins_at_the_edges(fraction: float, token: str) -> None:
    boxes = {"CAM_BOTTOM_id_0": [_box(1, 10, fraction)], "CAM_LEFT_id_0": [_box(1, 10, 0.0)]}
    result = annotate.annotate_sample(
        boxes, np.zeros((1, 2)), np.zeros((1, 2)), _vehicles([1]), AnnotationConfig()
    )
    assert result.vehicles[0].visibility_token == token


def test_annotate_sample_rejects_unknown_instances() -> None:
    with pytest.raises(ValueError, match="not a vehicle"):
        annotate.annotate_sample(
            {"CAM_BOTTOM_id_0": [_box(8, 10, 1.0)]},
            np.zeros((1, 2)),
            np.zeros((1, 2)),
            _vehicles([1]),
            AnnotationConfig(),
        )


def test_annotate_sample_with_nothing_seen() -> None:
    result = annotate.annotate_sample(
        {"CAM_BOTTOM_id_0": []}, np.zeros((0, 2)), np.zeros((2, 2)), [], AnnotationConfig()
    )
    assert result.vehicles == () and result.camera_boxes == {"CAM_BOTTOM_id_0": ()}


# --------------------------------------------------------------------------- 3D boxes
def test_vehicle_box_corners_stand_on_the_ground_along_the_heading() -> None:
    vehicles = [
        SimpleNamespace(instance=5, size=(2.0, 4.0, 1.6)),
        SimpleNamespace(instance=9, size=(2.5, 8.0, 3.4)),
    ]
    states = SimpleNamespace(
        xy=np.array([[10.0, 20.0], [0.0, 0.0]]), yaw=np.array([np.pi / 2, 0.0])
    )
    corners = annotate.vehicle_box_corners(states, vehicles)
    assert sorted(corners) == [5, 9]
    c5 = corners[5]
    np.testing.assert_allclose(c5.mean(axis=0), [10.0, 20.0, 0.8])
    np.testing.assert_allclose([c5[:, 2].min(), c5[:, 2].max()], [0.0, 1.6])
    # Heading +90°: the 4 m length runs along global y, the 2 m width along x.
    np.testing.assert_allclose(np.ptp(c5[:, :2], axis=0), [2.0, 4.0], atol=1e-12)
    # Devkit order: the first four corners are the front face (+x of the box).
    assert (c5[:4, 1] > 20.0).all()


def test_batched_projection_equals_one_by_one() -> None:
    rng = np.random.default_rng(3)
    cam = _random_camera(rng)
    corners = np.stack(
        [
            geometry.box_corners(
                geometry.transform_points(cam, rng.uniform([-20, -15, -3], [20, 15, 30])[None])[0],
                rng.uniform(0.5, 8.0, size=3),
                geometry.quat_normalize(rng.normal(size=4)),
            )
            for _ in range(50)
        ]
    )
    batched = annotate.project_boxes_2d(corners, cam, K, W, H)
    assert batched == [annotate.project_box_2d(c, cam, K, W, H) for c in corners]
    assert any(b is None for b in batched) and any(b is not None for b in batched)


def test_vehicle_box_corners_agree_with_real_traffic_states() -> None:
    town_module = pytest.importorskip("generator.scene.town")
    traffic_module = pytest.importorskip("generator.scene.traffic")
    from coperception_uavs.core.config import TownConfig, TrafficConfig

    town = town_module.build_town("suburb", TownConfig(extent_m=200.0), np.random.default_rng(1))
    traffic = traffic_module.simulate_traffic(town, TrafficConfig(), 1.0, np.random.default_rng(2))
    states = traffic.state(0.5)
    corners = annotate.vehicle_box_corners(states, traffic.vehicles)
    centers, quats = states.centers(traffic.vehicles), states.quaternions()
    assert [v.instance for v in traffic.vehicles] == list(corners)
    for i, vehicle in enumerate(traffic.vehicles):
        expected = Box(centers[i], vehicle.size, Quaternion(quats[i])).corners().T
        np.testing.assert_allclose(corners[vehicle.instance], expected, atol=1e-9)
