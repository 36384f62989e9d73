"""World building and rendering, checked against pure geometry and the town description.

Two worlds: a hand-made scene (known poses, vehicles in view, a UAV below another) and the first
flight of a shrunk tiny preset built by the real town/traffic/swarm generators.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from coperception_uavs.core import config, geometry, schema
from generator.render.renderer import GeomBudgetError, SceneRenderer
from generator.render.world import World, build_world
from generator.run.preview import write_preview
from generator.scene import formations, styles, swarm, town, traffic
from generator.scene.rig import Camera, build_rig
from generator.scene.town import Solid, Town
from generator.scene.traffic import Vehicle, VehicleStates

SEM = schema.SEM


@dataclass
class RenderedScene:
    """A world in a fixed state, its renderer, and the poses it was put in."""

    world: World
    renderer: SceneRenderer
    states: VehicleStates
    uav_positions: np.ndarray  # <float: N, 3>
    uav_quaternions: np.ndarray  # <float: N, 4>


def hand_town(extent_m: float = 100.0, m_per_px: float = 0.1) -> Town:
    """A small town that is asymmetric under every flip: an east-west road north of the centre
    (y in [3, 13], dashed centre line at y = 8), sidewalks, a parking lot in the south-east."""
    n = round(extent_m / m_per_px)
    centres = -extent_m / 2 + (np.arange(n) + 0.5) * m_per_px
    x, y = np.meshgrid(centres, centres[::-1])  # row 0 = north edge
    classes = np.full((n, n), SEM["terrain"], dtype=np.uint8)
    classes[(y > 1) & (y < 15)] = SEM["sidewalk"]
    classes[(y > 3) & (y < 13)] = SEM["roadway"]
    classes[(np.abs(y - 8) < 0.15) & (np.mod(x, 6) < 3)] = SEM["lane_marking"]
    classes[(x > 15) & (x < 35) & (y > -30) & (y < -15)] = SEM["parking"]
    palette = np.array([c.color for c in schema.SEMANTIC_CLASSES], dtype=np.uint8)
    solids = (
        Solid(
            SEM["building"],
            "box",
            (-30.0, -25.0, 10.0),
            (8.0, 6.0, 10.0),
            0.3,
            (0.6, 0.55, 0.5, 1.0),
        ),
        Solid(
            SEM["vegetation"],
            "ellipsoid",
            (25.0, 30.0, 5.0),
            (3.0, 3.0, 3.0),
            0.0,
            (0.2, 0.5, 0.2, 1.0),
        ),
        Solid(
            SEM["prop"], "cylinder", (-5.0, 16.0, 3.0), (0.2, 0.2, 3.0), 0.0, (0.5, 0.5, 0.5, 1.0)
        ),
    )
    return Town(
        style="downtown",
        extent_m=extent_m,
        m_per_px=m_per_px,
        ground_classes=classes,
        ground_rgb=palette[classes],
        solids=solids,
        nodes=np.zeros((0, 2)),
        lanes=(),
        successors=(),
        parking=(),
    )


def hand_traffic() -> tuple[tuple[Vehicle, ...], VehicleStates]:
    """Six vehicles of every type on the road and one van in the lot, well apart."""
    types = ["car", "van", "truck", "bus", "car", "car", "van"]
    xy = np.array(
        [[-14, 5.5], [-4, 5.5], [8, 5.5], [-10, 10.5], [4, 10.5], [14, 10.5], [25, -22.0]]
    )
    yaw = np.array([0.0, 0.05, 0.0, np.pi, np.pi - 0.1, np.pi, 1.2])
    rng = np.random.default_rng(0)
    vehicles = tuple(
        Vehicle(
            instance=i + 1,
            type=t,
            category=schema.VEHICLE_TYPES[t].category,
            size=schema.VEHICLE_TYPES[t].size,
            rgba=(*rng.uniform(0.1, 0.9, 3), 1.0),
            parked=i == 6,
        )
        for i, t in enumerate(types)
    )
    attribute = ("vehicle.moving",) * 6 + ("vehicle.parked",)
    return vehicles, VehicleStates(xy.astype(float), yaw, np.zeros((7, 3)), attribute)


#: UAV 0 level above the road; UAV 1 tilted and yawed, looking at the road; UAV 2 below UAV 0.
HAND_UAV_POSITIONS = np.array([[0.0, 8.0, 40.0], [-20.0, -10.0, 30.0], [5.0, 8.0, 25.0]])
HAND_UAV_QUATERNIONS = np.stack(
    [
        geometry.yaw_quat(0.0),
        geometry.matrix_to_quat(geometry.rpy_to_matrix(np.radians(3.0), np.radians(-2.0), 0.7)),
        geometry.yaw_quat(np.pi / 2),
    ]
)


@pytest.fixture(scope="session")
def hand_scene() -> Iterator[RenderedScene]:
    vehicles, states = hand_traffic()
    world = build_world(
        hand_town(), vehicles, 3, build_rig(config.RigConfig()), config.RenderConfig()
    )
    world.set_state(states, HAND_UAV_POSITIONS, HAND_UAV_QUATERNIONS)
    with SceneRenderer(world) as renderer:
        yield RenderedScene(world, renderer, states, HAND_UAV_POSITIONS, HAND_UAV_QUATERNIONS)


def small_config(**overrides: str) -> config.GenerationConfig:
    """The tiny preset over a 200 m town, one sample per flight."""
    sets = {"town.extent_m": "200", "dataset.samples_per_flight": "2", **overrides}
    return config.resolve("tiny", overrides=[f"{k}={v}" for k, v in sets.items()])


@pytest.fixture(scope="session")
def real_scene() -> Iterator[RenderedScene]:
    """Sample 0 of the first flight of the (shrunk) tiny preset, built by the real generators
    with its default look (facades, roofs, vehicle bodies, light and fog)."""
    from generator.scene.flight import prepare_flight

    cfg = small_config()
    scene = prepare_flight(cfg, 7, config.flight_plan(cfg)[0])
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render, scene.look
    )
    states = scene.traffic.state(0.0)
    positions, quaternions = scene.swarm.poses(0.0)
    world.set_state(states, positions, quaternions)
    with SceneRenderer(world) as renderer:
        yield RenderedScene(world, renderer, states, positions, quaternions)


# --------------------------------------------------------------------------- pure-geometry helpers
def project(
    scene: RenderedScene, uav: int, cam: Camera, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels <float: n, 2> and camera z <n> of global points, from the rig and the UAV pose only."""
    body_to_global = geometry.make_transform(scene.uav_quaternions[uav], scene.uav_positions[uav])
    global_to_cam = geometry.invert_transform(body_to_global @ cam.cam_to_body)
    points_cam = geometry.transform_points(global_to_cam, points)
    return geometry.project_points(cam.intrinsic, points_cam), points_cam[:, 2]


def project_one(
    scene: RenderedScene, uav: int, cam: Camera, point: np.ndarray
) -> tuple[np.ndarray, float]:
    """Pixel <float: 2> and camera z of one global point."""
    uv, z = project(scene, uav, cam, np.asarray(point, dtype=float)[None])
    return uv[0], float(z[0])


def ground_points(
    scene: RenderedScene, uav: int, cam: Camera, rows: np.ndarray, cols: np.ndarray
) -> np.ndarray:
    """Where the rays through pixel centres (rows, cols) meet z = 0: <float: n, 2>."""
    body_to_global = geometry.make_transform(scene.uav_quaternions[uav], scene.uav_positions[uav])
    cam_to_global = body_to_global @ cam.cam_to_body
    pixels = np.stack([cols + 0.5, rows + 0.5, np.ones(len(rows))], axis=1)
    rays = pixels @ np.linalg.inv(cam.intrinsic).T @ cam_to_global[:3, :3].T
    origin = cam_to_global[:3, 3]
    return origin[:2] + rays[:, :2] * (-origin[2] / rays[:, 2])[:, None]


def raster_lookup(town_: Town, raster: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``raster`` (town raster convention: row 0 north, column 0 west) at global points."""
    half = town_.extent_m / 2
    c = np.clip(((xy[:, 0] + half) / town_.m_per_px).astype(int), 0, raster.shape[1] - 1)
    r = np.clip(((half - xy[:, 1]) / town_.m_per_px).astype(int), 0, raster.shape[0] - 1)
    return raster[r, c]


def unoccluded_vehicles(scene: RenderedScene, channel: str, instance: np.ndarray) -> list[int]:
    """Instances fully in the image whose visible pixels equal their silhouette (>= 30 pixels)."""
    silhouette = scene.renderer.silhouettes(channel)
    border = np.zeros(instance.shape, dtype=bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    ids = []
    for i in np.unique(silhouette[silhouette > 0]):
        mask = silhouette == i
        if mask.sum() >= 30 and not (mask & border).any() and np.array_equal(mask, instance == i):
            ids.append(int(i))
    return ids


SCENES = ["hand_scene", "real_scene"]


# --------------------------------------------------------------------------- renderer vs geometry
@pytest.mark.parametrize("scene_name", SCENES)
def test_box_centres_project_onto_their_vehicles(
    scene_name: str, request: pytest.FixtureRequest
) -> None:
    scene: RenderedScene = request.getfixturevalue(scene_name)
    world, checked = scene.world, 0
    centres = scene.states.centers(world.vehicles)
    by_instance = {v.instance: j for j, v in enumerate(world.vehicles)}
    cam = world.rig[schema.DIRECTIONS.index("BOTTOM")]
    for k in range(world.num_uavs):
        frame = scene.renderer.render(schema.channel_name("BOTTOM", k), passes=("segmentation",))
        for i in unoccluded_vehicles(scene, schema.channel_name("BOTTOM", k), frame.instance):
            (u, v), _ = project_one(scene, k, cam, centres[by_instance[i]])
            assert frame.instance[int(v), int(u)] == i, f"UAV {k}: centre of vehicle {i} misses it"
            checked += 1
    assert checked >= (5 if scene_name == "hand_scene" else 1)


def test_box_corner_hull_contains_vehicle_pixels(hand_scene: RenderedScene) -> None:
    world, cam = hand_scene.world, hand_scene.world.rig[schema.DIRECTIONS.index("FRONT")]
    channel = schema.channel_name("FRONT", 1)
    instance = hand_scene.renderer.render(channel, passes=("segmentation",)).instance
    centres, quats = hand_scene.states.centers(world.vehicles), hand_scene.states.quaternions()
    ids = unoccluded_vehicles(hand_scene, channel, instance)
    assert len(ids) >= 3
    for i in ids:
        j = i - 1  # hand-made instances are 1-based in order
        corners = geometry.box_corners(centres[j], world.vehicles[j].size, quats[j])
        uv, _ = project(hand_scene, 1, cam, corners)
        hull = np.zeros(instance.shape, dtype=np.uint8)
        cv2.fillConvexPoly(hull, cv2.convexHull(np.floor(uv).astype(np.int32)), 1)
        hull = cv2.dilate(hull, np.ones((3, 3), np.uint8)).astype(bool)
        pixels = instance == i
        assert (pixels & hull).sum() >= 0.99 * pixels.sum(), f"vehicle {i} spills out of its box"
        assert pixels.sum() >= 0.3 * hull.sum(), f"vehicle {i} fills too little of its box"


# --------------------------------------------------------------------------- ground texture and semantics
@pytest.mark.parametrize("scene_name", SCENES)
def test_ground_texture_and_semantics_match_the_town(
    scene_name: str, request: pytest.FixtureRequest
) -> None:
    """Rendered ground colours follow town.ground_rgb at back-projected points, not a flipped copy."""
    scene: RenderedScene = request.getfixturevalue(scene_name)
    cam = scene.world.rig[schema.DIRECTIONS.index("BOTTOM")]
    # the BOTTOM view that shows the most ground (a UAV may hover over a roof)
    views = [
        scene.renderer.geom_ids(schema.channel_name("BOTTOM", k))
        for k in range(scene.world.num_uavs)
    ]
    uav = int(np.argmax([(g == scene.world.ground_geom).mean() for g in views]))
    frame = scene.renderer.render(
        schema.channel_name("BOTTOM", uav), passes=("rgb", "segmentation")
    )
    rows, cols = np.nonzero(views[uav] == scene.world.ground_geom)
    assert rows.size > 0.3 * views[uav].size
    xy = ground_points(scene, uav, cam, rows, cols)
    town_ = scene.world.town
    expected_classes = raster_lookup(town_, town_.ground_classes, xy)
    # Only float rounding at class borders may differ (depth is float32).
    assert (frame.semantic[rows, cols] != expected_classes).mean() < 1e-3
    luminance = frame.rgb[rows, cols].astype(float).mean(axis=1)
    expected = raster_lookup(town_, town_.ground_rgb.astype(float).mean(axis=2), xy)
    flipped = raster_lookup(town_, town_.ground_rgb[::-1].astype(float).mean(axis=2), xy)
    mirrored = raster_lookup(town_, town_.ground_rgb[:, ::-1].astype(float).mean(axis=2), xy)
    r_true = np.corrcoef(luminance, expected)[0, 1]
    assert r_true > 0.9
    assert r_true > np.corrcoef(luminance, flipped)[0, 1] + 0.1
    assert r_true > np.corrcoef(luminance, mirrored)[0, 1] + 0.1


def test_road_pixel_is_roadway(hand_scene: RenderedScene) -> None:
    cam = hand_scene.world.rig[schema.DIRECTIONS.index("FRONT")]
    frame = hand_scene.renderer.render(schema.channel_name("FRONT", 1), passes=("segmentation",))
    points = np.array(
        [[0.0, 4.0, 0.0], [0.0, 0.0, 0.0], [10.0, 14.0, 0.0]]
    )  # road, terrain, sidewalk
    uv, z = project(hand_scene, 1, cam, points)
    assert (z > 0).all()
    labels = frame.semantic[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    assert labels.tolist() == [SEM["roadway"], SEM["terrain"], SEM["sidewalk"]]


# --------------------------------------------------------------------------- depth
def test_depth_is_altitude_above_ground_and_vehicle_roofs(hand_scene: RenderedScene) -> None:
    world, cam = hand_scene.world, hand_scene.world.rig[schema.DIRECTIONS.index("BOTTOM")]
    frame = hand_scene.renderer.render(
        schema.channel_name("BOTTOM", 0), passes=("segmentation", "depth")
    )
    lens_height = hand_scene.uav_positions[0, 2] + cam.translation[2]  # UAV 0 flies level
    ground = (frame.semantic == SEM["terrain"]) | (frame.semantic == SEM["roadway"])
    np.testing.assert_allclose(frame.depth[ground], lens_height, atol=0.02)
    centres = hand_scene.states.centers(world.vehicles)
    for j, vehicle in enumerate(world.vehicles):
        (u, v), _ = project_one(hand_scene, 0, cam, centres[j])
        if (
            0 <= u < cam.width
            and 0 <= v < cam.height
            and frame.instance[int(v), int(u)] == vehicle.instance
        ):
            assert frame.depth[int(v), int(u)] == pytest.approx(
                lens_height - vehicle.size[2], abs=0.03
            )
    sky = hand_scene.renderer.render(
        schema.channel_name("FRONT", 1), passes=("segmentation", "depth")
    )
    assert (sky.depth[sky.semantic == 0] == 0).all()


# --------------------------------------------------------------------------- hidden UAVs
def test_uavs_never_appear_in_any_camera(hand_scene: RenderedScene) -> None:
    world = hand_scene.world
    cam = world.rig[schema.DIRECTIONS.index("BOTTOM")]
    (u, v), z = project_one(hand_scene, 0, cam, hand_scene.uav_positions[2])
    assert z > 0 and 0 <= u < cam.width and 0 <= v < cam.height  # UAV 2 is in UAV 0's view
    for channel in world.camera_names:
        geom = hand_scene.renderer.geom_ids(channel)
        assert not np.isin(geom, world.uav_geoms).any(), channel


# --------------------------------------------------------------------------- determinism
def fresh_frame(
    seed: int, channel: str = "CAM_FRONT_id_0"
) -> tuple[Town, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Build the first flight of the small config from scratch with the real generators; render one view."""
    cfg = small_config()
    spec = config.flight_plan(cfg)[0]
    town_ = town.build_town(
        spec.town, cfg.town, np.random.default_rng(config.town_seed_sequence(seed, spec.town))
    )
    traffic_ss, swarm_ss = config.flight_seed_sequence(seed, spec.index).spawn(2)
    flow = traffic.simulate_traffic(town_, cfg.traffic, 1.0, np.random.default_rng(traffic_ss))
    flight = swarm.plan_flight(spec, town_, cfg.swarm, 1.0, np.random.default_rng(swarm_ss))
    world = build_world(town_, flow.vehicles, cfg.swarm.num_uavs, build_rig(cfg.rig), cfg.render)
    world.set_state(flow.state(0.0), *flight.poses(0.0))
    with SceneRenderer(world) as renderer:
        frame = renderer.render(channel)
    return town_, frame.rgb, frame.semantic, frame.instance, frame.depth


def test_same_seed_same_bytes_different_seed_different_images() -> None:
    first, second, other = fresh_frame(3), fresh_frame(3), fresh_frame(4)
    for a, b in zip(first[1:], second[1:], strict=True):
        assert a.tobytes() == b.tobytes()
    assert not np.array_equal(first[0].ground_classes, other[0].ground_classes)
    assert not np.array_equal(first[1], other[1])


# --------------------------------------------------------------------------- registries
def test_every_town_style_builds_and_renders() -> None:
    assert set(styles.TOWN_STYLES) == set(schema.TOWN_STYLES)
    cfg = config.TownConfig(extent_m=100.0, texture_m_per_px=0.2)
    rig = build_rig(config.RigConfig(width=200, height=112))
    no_traffic = traffic.VehicleStates(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), ())
    for style in styles.TOWN_STYLES:
        town_ = town.build_town(style, cfg, np.random.default_rng(1))
        world = build_world(town_, (), 1, rig, config.RenderConfig())
        world.set_state(no_traffic, np.array([[0.0, 0.0, 40.0]]), np.array([[1.0, 0, 0, 0]]))
        with SceneRenderer(world) as renderer:
            frame = renderer.render(schema.channel_name("FRONT", 0))
        assert len(np.unique(frame.semantic)) >= 3, style
        assert frame.rgb.std() > 5, style


def test_every_formation_shape_plans_and_renders(real_scene: RenderedScene) -> None:
    assert set(formations.FORMATION_SHAPES) == set(schema.FORMATION_SHAPES)
    world, cfg = real_scene.world, small_config()
    for shape in [*formations.FORMATION_SHAPES, "none"]:
        formation = "dynamic" if shape == "none" else "discipline"
        spec = config.FlightSpec(0, world.town.style, 40.0, formation, shape)
        flight = swarm.plan_flight(spec, world.town, cfg.swarm, 2.0, np.random.default_rng(5))
        world.set_state(real_scene.states, *flight.poses(1.0))
        frame = real_scene.renderer.render(
            schema.channel_name("BOTTOM", world.num_uavs - 1), passes=("segmentation",)
        )
        assert (frame.semantic > 0).mean() > 0.9, shape
    world.set_state(real_scene.states, real_scene.uav_positions, real_scene.uav_quaternions)


#: Presets whose town takes tens of seconds to generate run only with the slow tests.
PRESET_PARAMS = [
    pytest.param(name, marks=pytest.mark.slow) if name == "paper" else name
    for name in config.PRESETS
]


@pytest.mark.parametrize("name", PRESET_PARAMS)
def test_every_preset_first_flight_builds(name: str) -> None:
    from generator.scene.flight import prepare_flight

    cfg = config.preset(name)
    if cfg.town.extent_m / cfg.town.texture_m_per_px > 4000:  # keep the test cheap: coarser ground
        cfg = config.resolve(name, overrides=[f"town.texture_m_per_px={cfg.town.extent_m / 4000}"])
    scene = prepare_flight(cfg, 0, config.flight_plan(cfg)[0])
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render
    )
    world.set_state(scene.traffic.state(0.0), *scene.swarm.poses(0.0))
    assert len(world.camera_names) == 5 * cfg.swarm.num_uavs
    assert world.model.ncam == len(world.camera_names)


# --------------------------------------------------------------------------- guards and preview
def test_geom_budget_guard_raises(hand_scene: RenderedScene) -> None:
    with (
        SceneRenderer(hand_scene.world, max_geom=4) as renderer,
        pytest.raises(GeomBudgetError, match="max_geom"),
    ):
        renderer.render(schema.channel_name("BOTTOM", 0))


def test_unknown_pass_is_refused(hand_scene: RenderedScene) -> None:
    with pytest.raises(ValueError, match="unknown render passes"):
        hand_scene.renderer.render(schema.channel_name("BOTTOM", 0), passes=("normals",))


def test_write_preview_writes_three_wide_pngs(tmp_path: Path) -> None:
    paths = write_preview(small_config(), 0, tmp_path)
    assert sorted(p.name for p in paths) == [
        "rgb_mosaic.png",
        "semantic_mosaic.png",
        "town_map.png",
    ]
    for path in paths:
        image = cv2.imread(str(path))
        assert image is not None and image.shape[1] >= 800, path
    assert not list(tmp_path.glob("*.partial"))


def test_frustum_culling_changes_no_label_and_no_depth(real_scene: RenderedScene) -> None:
    """Culling only drops geoms that cannot reach a pixel: labels, depth and silhouettes are
    those of the full scene, and far fewer geoms are drawn."""
    renderer = real_scene.renderer
    for channel in real_scene.world.camera_names[:10]:
        renderer._culler.enabled = True
        culled = renderer.render(channel)
        drawn = renderer._scene.ngeom
        culled_sil = renderer.silhouettes(channel)
        renderer._culler.enabled = False
        renderer._culler.restore()
        full = renderer.render(channel)
        assert renderer._scene.ngeom > drawn
        np.testing.assert_array_equal(culled.semantic, full.semantic)
        np.testing.assert_array_equal(culled.instance, full.instance)
        np.testing.assert_array_equal(culled.depth, full.depth)
        np.testing.assert_array_equal(culled_sil, renderer.silhouettes(channel))
        assert np.abs(culled.rgb.astype(int) - full.rgb).mean() < 0.5
    renderer._culler.enabled = True
