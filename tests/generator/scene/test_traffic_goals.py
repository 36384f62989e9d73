"""Traffic at the defaults on a small but representative flight: boxes in view per image and
shares of the annotated ones (the goals of docs/benchmark.md, "Traffic"; the held-out check is
benchmarks/traffic_shares.py), the frustum rule against nuscenes-devkit's ``box_in_image``,
turning vehicles on the road network, and parked vehicles on their spots only."""

from __future__ import annotations

import numpy as np
import pytest
from nuscenes.utils.data_classes import Box
from nuscenes.utils.geometry_utils import BoxVisibility, box_in_image
from pyquaternion import Quaternion
from scipy.spatial import cKDTree

from coperception_uavs.core import config, geometry, schema
from coperception_uavs.core.config import GenerationConfig
from generator.scene.coverage import boxes_in_view, camera_poses, in_view
from generator.scene.flight import FlightScene, prepare_flight
from generator.scene.network import RoadNetwork
from generator.scene.traffic import Traffic

SEED = 4242


def _cfg() -> GenerationConfig:
    """`paper` flights over the default 480 m towns, 6 samples 4 s apart."""
    return config.resolve(
        "paper",
        overrides=(
            "town.extent_m=480",
            "town.texture_m_per_px=0.5",
            "dataset.samples_per_flight=6",
        ),
    )


@pytest.fixture(scope="module", params=schema.TOWN_STYLES)
def scenes(request: pytest.FixtureRequest) -> list[FlightScene]:
    """The style's first discipline flight at each altitude (40, 60, 80 m)."""
    cfg = _cfg()
    specs = {s.altitude_m: s for s in reversed(config.flight_plan(cfg)) if s.town == request.param}
    return [prepare_flight(cfg, SEED, specs[a]) for a in cfg.dataset.altitudes_m]


@pytest.fixture(scope="module")
def scene(scenes: list[FlightScene]) -> FlightScene:
    return scenes[1]


def test_boxes_in_view_and_moving_share(scenes: list[FlightScene]) -> None:
    in_view_counts, moving, annotated = [], 0, 0
    for flight, t in ((f, t) for f in scenes for t in f.times_s):
        positions, quaternions = flight.swarm.poses(t)
        per_image, seen = boxes_in_view(
            flight.town, flight.traffic, t, positions, quaternions, flight.rig, 150.0
        )
        in_view_counts += per_image.tolist()
        attribute = np.array(flight.traffic.state(t).attribute)[seen]
        moving, annotated = (
            moving + np.sum(attribute == "vehicle.moving"),
            annotated + len(attribute),
        )
    assert np.mean(in_view_counts) >= 12, f"{np.mean(in_view_counts):.1f} boxes in view"
    assert moving >= 0.5 * annotated, f"moving {moving} of {annotated}"


def test_frustum_rule_is_devkits(scene: FlightScene) -> None:
    """Random boxes around the swarm: :func:`in_view` against devkit's ``box_in_image``."""
    rng = np.random.default_rng(0)
    positions, quaternions = scene.swarm.poses(scene.times_s[1])
    rot, pos = camera_poses(positions, quaternions, scene.rig)
    n = 300
    centres = np.column_stack(
        [positions[0, :2] + rng.uniform(-150, 150, (n, 2)), rng.uniform(0.5, 2, n)]
    )
    sizes, yaws = rng.uniform([1.5, 3.5, 1.4], [2.6, 12.0, 3.5], (n, 3)), rng.uniform(-3, 3, n)
    corners = geometry.box_corners(centres, sizes, geometry.yaw_quat(yaws))
    for c, cam in enumerate(scene.rig):
        ours = in_view(corners, rot[c :: len(scene.rig)], pos[c :: len(scene.rig)], cam)
        for i in range(0, len(rot) // len(scene.rig)):
            k = i * len(scene.rig) + c
            theirs = []
            for centre, size, yaw in zip(centres, sizes, yaws, strict=True):
                box = Box(centre, size, Quaternion(axis=[0, 0, 1], angle=yaw))
                box.translate(-pos[k]), box.rotate(Quaternion(matrix=rot[k].T))
                theirs.append(
                    box_in_image(
                        box, cam.intrinsic, (cam.width, cam.height), vis_level=BoxVisibility.ANY
                    )
                )
            np.testing.assert_array_equal(ours[i], theirs)


def _network_points(network: RoadNetwork) -> tuple[np.ndarray, np.ndarray]:
    """Points every ~0.25 m along every lane and connector <n, 2>, and their headings <n>."""
    paths, pts, yaw = network.paths, [], []
    for p in range(len(paths.length)):
        k = max(2, int(paths.length[p] / 0.25))
        u = np.linspace(0.0, 1.0, k) * (len(paths.points[p]) - 1)
        i = np.minimum(u.astype(int), len(paths.points[p]) - 2)
        w = (u - i)[:, None]
        pts.append(paths.points[p, i] * (1 - w) + paths.points[p, i + 1] * w)
        yaw.append(np.interp(u, np.arange(len(paths.yaw[p])), np.unwrap(paths.yaw[p])))
    return np.concatenate(pts), np.concatenate(yaw)


def test_turning_vehicles_follow_the_road_network(scene: FlightScene) -> None:
    traffic: Traffic = scene.traffic
    driving = np.flatnonzero([not v.parked for v in traffic.vehicles])
    points, headings = _network_points(RoadNetwork.of(scene.town))
    tree = cKDTree(points)
    xy, yaw = traffic.xy[::5, driving], traffic.yaw[::5, driving]
    # Paths cross inside intersections: some path point within 0.3 m must share the heading.
    dist, idx = tree.query(xy.reshape(-1, 2), k=400, distance_upper_bound=0.3)
    found = np.isfinite(dist)
    error = np.abs(geometry.wrap_angle(yaw.reshape(-1, 1) - headings[np.where(found, idx, 0)]))
    on_path = np.any(found & (error < 0.25), axis=1)  # U-turns: 0.35 rad per point
    assert on_path.all(), f"{np.sum(~on_path)} poses off every lane and turn of the network"
    turned = geometry.wrap_angle(yaw[-1] - yaw[0])
    assert np.sum(turned > 1.2) > 0 and np.sum(turned < -1.2) > 0, "no left and right turns"


def _footprint_samples(xy: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Points <n, 35, 2> spread over each footprint (to 0.98 of its half sizes)."""
    u, v = np.meshgrid(np.linspace(-0.98, 0.98, 7), np.linspace(-0.98, 0.98, 5))
    local = np.stack([u.ravel(), v.ravel()], -1)[None] * half[:, None]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return xy[:, None] + np.stack(
        [c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]], -1
    )


def test_parked_vehicles_stand_on_parking_only(scene: FlightScene) -> None:
    """Parked footprints cover only parking ground (no lane, sidewalk or building; the
    semantic raster paints the solids over the ground) and never overlap each other."""
    traffic, town = scene.traffic, scene.town
    parked = np.flatnonzero([v.parked for v in traffic.vehicles])
    assert len(parked) > 10
    size = np.array([traffic.vehicles[i].size for i in parked])
    half = np.column_stack([size[:, 1], size[:, 0]]) / 2
    xy, yaw = traffic.xy[0, parked], traffic.yaw[0, parked]
    samples = _footprint_samples(xy, yaw, half)
    raster = town.semantic_raster()
    rows, cols = town.grid.cell_of(samples.reshape(-1, 2))
    assert np.all(raster[rows, cols] == schema.SEM["parking"])
    owner = np.repeat(np.arange(len(parked)), samples.shape[1])
    near = cKDTree(xy).query_ball_point(samples.reshape(-1, 2), r=8.0)
    for point, (o, others) in enumerate(zip(owner, near, strict=True)):
        for j in others:
            if j == o:
                continue
            rel = samples.reshape(-1, 2)[point] - xy[j]
            c, s = np.cos(yaw[j]), np.sin(yaw[j])
            along, across = c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]
            assert abs(along) > half[j, 0] or abs(across) > half[j, 1], "parked overlap"
