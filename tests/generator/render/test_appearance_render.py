"""The look realised: presets change pixels but no label or depth, every new geom carries its true
class, vehicle geoms stay in their 3D boxes, the same seed gives the same bytes, nothing is cut."""

from __future__ import annotations

from pathlib import Path

import cv2
import mujoco
import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import ConvexHull

from coperception_uavs.core import config, schema
from generator.export import annotate
from generator.render.renderer import SceneRenderer
from generator.render.world import STATIC_GROUP, VEHICLE_GROUP, World, build_world
from generator.run import preview
from generator.scene import flight
from generator.scene.flight import FlightScene

SEM = schema.SEM
SEED = 7
CHANNELS = ("CAM_FRONT_id_0", "CAM_BOTTOM_id_1", "CAM_LEFT_id_2", "CAM_BACK_id_3")


def small_config(**overrides: str) -> config.GenerationConfig:
    """The tiny preset over a 200 m town, one sample per flight."""
    sets = {"town.extent_m": "200", "dataset.samples_per_flight": "1", **overrides}
    return config.resolve("tiny", overrides=[f"{k}={v}" for k, v in sets.items()])


def world_of(cfg: config.GenerationConfig, seed: int = SEED) -> tuple[FlightScene, World]:
    scene = flight.prepare_flight(cfg, seed, config.flight_plan(cfg)[0])
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render, scene.look
    )
    world.set_state(scene.traffic.state(0.0), *scene.swarm.poses(0.0))
    return scene, world


def frames(world: World, channels=CHANNELS) -> list:
    with SceneRenderer(world) as renderer:
        return [renderer.render(c) for c in channels]


@pytest.fixture(scope="module")
def default_world() -> tuple[FlightScene, World]:
    return world_of(small_config())


@pytest.mark.parametrize(
    "first, second",
    [
        ("clear", "dusk"),
        pytest.param("overcast", "hazy", marks=pytest.mark.slow),
        pytest.param("plain", "clear", marks=pytest.mark.slow),
    ],
)
def test_presets_change_rgb_but_no_label_and_no_depth(first: str, second: str) -> None:
    a_scene, a = world_of(small_config(**{"appearance.preset": first}))
    b_scene, b = world_of(small_config(**{"appearance.preset": second}))
    assert a_scene.look.lighting != b_scene.look.lighting
    for fa, fb in zip(frames(a), frames(b), strict=True):
        np.testing.assert_array_equal(fa.semantic, fb.semantic)
        np.testing.assert_array_equal(fa.instance, fb.instance)
        np.testing.assert_array_equal(fa.depth, fb.depth)
        assert np.abs(fa.rgb.astype(int) - fb.rgb).mean() > 1.5


def test_facades_change_building_pixels_only() -> None:
    _, textured = world_of(small_config())
    _, flat = world_of(small_config(**{"appearance.facades": "false"}))
    changed_on_buildings = 0
    for ft, ff in zip(frames(textured), frames(flat), strict=True):
        np.testing.assert_array_equal(ft.semantic, ff.semantic)
        np.testing.assert_array_equal(ft.depth, ff.depth)
        changed = (ft.rgb != ff.rgb).any(axis=2)
        building = ft.semantic == SEM["building"]
        # MSAA blends edge pixels with their neighbours: allow a 2-pixel rim around buildings.
        rim = ndimage.binary_dilation(building, iterations=2)
        assert not (changed & ~rim).any()
        changed_on_buildings += int((changed & building).sum())
    assert changed_on_buildings > 1000


def test_every_geom_carries_its_true_class(default_world) -> None:
    """Building parts are buildings, tree parts vegetation, vehicle parts their vehicle's class and
    instance; no static geom is in a vehicle class or instance."""
    scene, world = default_world
    model = world.model
    vehicles = {v.instance: v for v in scene.traffic.vehicles}
    parted = 0
    for g in range(model.ngeom):
        name = model.geom(g).name
        semantic, instance = int(world.geom_semantic[g]), int(world.geom_instance[g])
        if name.startswith("solid_"):
            solid = scene.town.solids[int(name.split("_")[1])]
            parted += name.count("_") == 2
            assert semantic == solid.semantic and instance == 0, name
            assert semantic not in schema.VEHICLE_SEMANTIC_IDS, name
            assert model.geom_group[g] == STATIC_GROUP, name
        elif name.startswith("vehicle_"):
            vehicle = vehicles[int(name.split("_")[1])]
            assert semantic == SEM[vehicle.category] and instance == vehicle.instance, name
            assert model.geom_group[g] == VEHICLE_GROUP, name
        else:
            assert name == "ground" or name.startswith("uav_"), name
            assert semantic not in schema.VEHICLE_SEMANTIC_IDS and instance == 0, name
    assert parted > 0  # the look split buildings into walls, parapets and plant rooms


def test_vehicle_geoms_lie_inside_their_3d_boxes(default_world) -> None:
    """Every corner of every vehicle geom, placed by MuJoCo, is inside the vehicle's annotated
    box; together the geoms reach the box's top."""
    scene, world = default_world
    model, data = world.model, world.data
    states = scene.traffic.state(0.0)
    corners = annotate.vehicle_box_corners(states, scene.traffic.vehicles)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for vehicle in scene.traffic.vehicles:
        box = corners[vehicle.instance]  # <8, 3> global
        centre = box.mean(axis=0)
        ids = [
            g
            for g in range(model.ngeom)
            if model.geom(g).name.startswith(f"vehicle_{vehicle.instance}_")
        ]
        assert len(ids) >= 5
        top = -np.inf
        for g in ids:
            geom_corners = (signs * model.geom_size[g]) @ data.geom_xmat[g].reshape(3, 3).T
            geom_corners += data.geom_xpos[g]
            top = max(top, geom_corners[:, 2].max())
            _assert_inside(geom_corners, box, centre)
        assert top == pytest.approx(box[:, 2].max(), abs=1e-6)


def _assert_inside(points: np.ndarray, box: np.ndarray, centre: np.ndarray) -> None:
    """Points <n, 3> inside the convex box of corners <8, 3>: on the inner side of its faces
    (``ConvexHull.equations``: normal · x + offset <= 0 inside)."""
    hull = ConvexHull(box)
    distance = points @ hull.equations[:, :3].T + hull.equations[:, 3]
    assert (distance <= 1e-6).all(), distance.max()
    assert (centre @ hull.equations[:, :3].T + hull.equations[:, 3] < 0).all()


@pytest.mark.slow  # the fast suite has tests/generator/run's byte-identical regeneration
def test_same_seed_same_bytes_with_a_random_look() -> None:
    def render(seed: int) -> list[bytes]:
        flight.forget_towns()
        _, world = world_of(small_config(), seed)
        return [f.rgb.tobytes() for f in frames(world, CHANNELS[:2])]

    first, second = render(SEED), render(SEED)
    assert first == second
    assert render(SEED + 1) != first


def test_no_geom_is_cut_even_with_culling_off(default_world) -> None:
    """With every geom in the scene (culling off), the scene holds them all: none truncated."""
    _, world = default_world
    visible = np.isin(world.model.geom_group, [STATIC_GROUP, VEHICLE_GROUP])
    with SceneRenderer(world) as renderer:
        renderer._culler.enabled = False
        renderer.render(CHANNELS[0], passes=("segmentation",))
        assert renderer._scene.ngeom == int(visible.sum())
        assert renderer._scene.ngeom < renderer._scene.maxgeom


@pytest.mark.slow
def test_no_geom_is_cut_in_the_paper_downtown_flight() -> None:
    """The paper preset's downtown flight (its densest town), coarse ground to stay cheap."""
    cfg = config.resolve("paper", overrides=["town.texture_m_per_px=0.2"])
    spec = next(s for s in config.flight_plan(cfg) if s.town == "downtown")
    scene = flight.prepare_flight(cfg, 0, spec)
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render, scene.look
    )
    world.set_state(scene.traffic.state(0.0), *scene.swarm.poses(0.0))
    visible = np.isin(world.model.geom_group, [STATIC_GROUP, VEHICLE_GROUP])
    with SceneRenderer(world) as renderer:
        renderer._culler.enabled = False
        renderer.render("CAM_FRONT_id_0", passes=("segmentation",))
        assert renderer._scene.ngeom == int(visible.sum())


def test_fog_is_drawn_in_rgb_only(default_world) -> None:
    _, world = default_world
    assert world.fog  # every weather preset has fog
    with SceneRenderer(world) as renderer:
        renderer.render(CHANNELS[0])
        assert not renderer._scene.flags[mujoco.mjtRndFlag.mjRND_FOG]  # the last pass: labels


def test_other_renderers_made_or_freed_change_no_live_renderers_rgb(default_world) -> None:
    """Renderers share one GL context, whose fog range each new ``MjrContext`` sets, and
    renderers of one world share its model, whose alphas culling edits: a live renderer's images
    stay those of a lone one while others, of another look or of the same world, come and go."""
    _, world = default_world
    _, hazy = world_of(small_config(**{"appearance.preset": "hazy"}))
    assert world.model.vis.map.fogend != hazy.model.vis.map.fogend
    lone = [f.rgb for f in frames(world)]
    first = SceneRenderer(world)
    try:
        with SceneRenderer(hazy) as other:  # made after the live one, then freed
            other.render(CHANNELS[0])
            for channel, rgb in zip(CHANNELS, lone, strict=True):
                np.testing.assert_array_equal(first.render(channel).rgb, rgb)
        for channel, rgb in zip(CHANNELS, lone, strict=True):
            np.testing.assert_array_equal(first.render(channel).rgb, rgb)
        second = SceneRenderer(world)
    finally:
        first.close()  # the first of two freed: the second draws as a lone one
    with second:
        for channel, rgb in zip(CHANNELS, lone, strict=True):
            np.testing.assert_array_equal(second.render(channel).rgb, rgb)


_HEADER_ROWS = 28  # the label strip above each column of the appearance mosaic


def test_preview_of_several_appearance_presets_adds_their_mosaic(tmp_path: Path) -> None:
    presets = ("clear", "dusk", "hazy")
    paths = preview.write_preview(small_config(), 0, tmp_path, presets=presets)
    assert "appearance_mosaic.png" in [p.name for p in paths]
    mosaic = cv2.imread(str(tmp_path / "appearance_mosaic.png"))
    columns = np.split(mosaic, len(presets), axis=1)  # one column per preset, in order
    assert len({c.tobytes() for c in columns}) == len(presets)
    # the dusk column is the darkest (a low sun and dim ambient light)
    assert int(np.argmin([c[_HEADER_ROWS:].mean() for c in columns])) == presets.index("dusk")


@pytest.mark.parametrize(
    "args, message",
    [
        (["preview", "--preset", "tiny", "--appearance", "clear,fog"], "unknown appearance preset"),
        (["generate", "--preset", "tiny", "--set", "appearance.preset=fog"], "appearance.preset"),
    ],
)
def test_cli_refuses_unknown_presets_in_one_line(tmp_path: Path, args, message) -> None:
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "coperception_uavs", *args, "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
