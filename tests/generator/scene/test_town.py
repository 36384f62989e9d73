"""Procedural towns: registry, rasters, road graph, solids, towers, obstacle heights, parking and
determinism."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from coperception_uavs.core import schema
from coperception_uavs.core.config import TownConfig
from generator.scene.blocks import TOWER_FREE_RADIUS
from generator.scene.styles import TOWN_STYLES
from generator.scene.town import Town, build_town

GROUND = {schema.SEM[n] for n in ("terrain", "roadway", "lane_marking", "sidewalk", "parking")}
DRIVABLE = {schema.SEM[n] for n in ("roadway", "lane_marking")}
SOLID_SEM = {schema.SEM[n] for n in ("building", "vegetation", "barrier", "prop")}
CFG = TownConfig(extent_m=300.0, texture_m_per_px=0.2)


@pytest.fixture(scope="module")
def towns() -> dict[str, Town]:
    return {style: build_town(style, CFG, np.random.default_rng(7)) for style in TOWN_STYLES}


def _pixel(town: Town, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of points <n, 2> in the ground raster (contract convention)."""
    e, res = town.extent_m, town.m_per_px
    cols = np.clip(
        ((np.asarray(xy)[:, 0] + e / 2) / res).astype(int), 0, town.ground_classes.shape[1] - 1
    )
    rows = np.clip(
        ((e / 2 - np.asarray(xy)[:, 1]) / res).astype(int), 0, town.ground_classes.shape[0] - 1
    )
    return rows, cols


def test_registry_matches_schema() -> None:
    assert tuple(TOWN_STYLES) == schema.TOWN_STYLES


def test_unknown_style_raises() -> None:
    with pytest.raises(ValueError, match="unknown town style"):
        build_town("atlantis", CFG, np.random.default_rng(0))


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_rasters_and_solids_are_well_formed(towns: dict[str, Town], style: str) -> None:
    town = towns[style]
    size = round(CFG.extent_m / CFG.texture_m_per_px)
    assert town.style == style and town.extent_m == CFG.extent_m
    assert town.ground_classes.shape == (size, size) and town.ground_classes.dtype == np.uint8
    assert town.ground_rgb.shape == (size, size, 3) and town.ground_rgb.dtype == np.uint8
    assert set(np.unique(town.ground_classes)) <= GROUND
    assert {schema.SEM["roadway"], schema.SEM["sidewalk"], schema.SEM["lane_marking"]} <= set(
        np.unique(town.ground_classes)
    )
    assert any(s.semantic == schema.SEM["building"] for s in town.solids)
    for solid in town.solids:
        assert solid.semantic in SOLID_SEM
        assert solid.shape in ("box", "cylinder", "ellipsoid")
        assert np.all(solid.half_size > 0) and solid.center[2] - solid.half_size[2] >= -1e-9
        assert np.all(np.abs(solid.center[:2]) <= CFG.extent_m / 2)
        assert len(solid.rgba) == 4 and all(0 <= c <= 1 for c in solid.rgba)
    assert set(np.unique(town.semantic_raster())) <= GROUND | SOLID_SEM


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_solids_stay_off_roads(towns: dict[str, Town], style: str) -> None:
    town = towns[style]
    top, ground = town.semantic_raster(), town.ground_classes
    on_solid = np.isin(top, list(SOLID_SEM))
    assert not np.any(on_solid & (ground == schema.SEM["roadway"]))
    building = top == schema.SEM["building"]
    assert not np.any(
        building & np.isin(ground, [schema.SEM["lane_marking"], schema.SEM["parking"]])
    )
    if not TOWN_STYLES[style].paved_blocks:
        assert not np.any(building & (ground == schema.SEM["sidewalk"]))


@pytest.mark.parametrize(
    ("style", "lo", "hi"), [("downtown", 15, 80), ("suburb", 4, 10), ("industrial", 8, 30)]
)
def test_building_heights(towns: dict[str, Town], style: str, lo: float, hi: float) -> None:
    tops = [s.top for s in towns[style].solids if s.semantic == schema.SEM["building"]]
    assert lo <= min(tops) and max(tops) <= hi


def test_downtown_towers_are_a_minority_in_outer_tower_blocks() -> None:
    cfg = TownConfig(extent_m=480.0, texture_m_per_px=1.0)
    buildings = [
        s
        for seed in range(3)
        for s in build_town("downtown", cfg, np.random.default_rng(seed)).solids
        if s.semantic == schema.SEM["building"]
    ]
    towers = [s for s in buildings if s.top > TOWN_STYLES["downtown"].height_m[1]]
    assert 0 < len(towers) < 0.2 * len(buildings)
    assert np.median([s.top for s in buildings]) < 30.0  # mostly mid-rise
    half = cfg.extent_m / 2
    for s in towers:  # outside the central flight zone, which stays mid-rise
        near = np.maximum(np.abs(s.center[:2]) - s.half_size[:2], 0.0)
        assert np.hypot(*near) >= TOWER_FREE_RADIUS * half - 1e-6


def _exact_max_top(town: Town, xy: np.ndarray, radius: float) -> np.ndarray:
    """<n> highest top of the solids whose footprint (rectangle / disc) is within ``radius``."""
    out = np.zeros(len(xy))
    for s in town.solids:
        d = xy - s.center[:2]
        if s.shape == "box":
            c, sn = np.cos(s.yaw), np.sin(s.yaw)
            lx = np.abs(c * d[:, 0] + sn * d[:, 1]) - s.half_size[0]
            ly = np.abs(-sn * d[:, 0] + c * d[:, 1]) - s.half_size[1]
            dist = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))
        else:
            dist = np.hypot(d[:, 0], d[:, 1]) - s.half_size[:2].max()
        out = np.where(dist <= radius, np.maximum(out, s.top), out)
    return out


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_obstacle_heights_bound_the_solids(towns: dict[str, Town], style: str) -> None:
    town = towns[style]
    heights = town.obstacle_heights()
    assert heights.shape == (150, 150) and heights.dtype == np.float32
    assert town.obstacle_heights() is heights and not heights.flags.writeable  # cached
    tops = max(s.top for s in town.solids)
    assert heights.max() == pytest.approx(tops)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-CFG.extent_m / 2 - 20, CFG.extent_m / 2 + 20, (3000, 2))
    for radius in (0.0, 8.5):
        bound = town.max_obstacle_height(xy, radius)
        assert bound.shape == (3000,)
        assert np.all(bound >= _exact_max_top(town, xy, radius) - 1e-4)  # never below the truth
        # Inside the town, never above what lies two cell diagonals (2 m cells) farther.
        inside = np.all(np.abs(xy) < CFG.extent_m / 2, axis=1)
        farther = _exact_max_top(town, xy[inside], radius + 2 * np.sqrt(2) * 2.0)
        assert np.all(bound[inside] <= farther + 1e-4)


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_lane_graph(towns: dict[str, Town], style: str) -> None:
    town = towns[style]
    assert len(town.successors) == len(town.lanes) > 0
    edge = np.any(np.abs(town.nodes) >= town.extent_m / 2 - 1e-6, axis=1)
    for lane in town.lanes:
        assert town.lanes[lane.id] is lane and lane.length > 10.0
        assert town.successors[lane.id], f"lane {lane.id} has no successor"
        for nxt in town.successors[lane.id]:
            succ = town.lanes[nxt]
            assert succ.start_node == lane.end_node
            if edge[lane.end_node]:  # dead end: U-turn onto the same road
                assert lane.direction @ succ.direction < -0.99
            else:
                assert lane.direction @ succ.direction > -0.5
        # The centre line runs on the carriageway, right-hand traffic: the road centre is on the left.
        pts = lane.start + np.linspace(0, 1, 25)[:, None] * (lane.end - lane.start)
        assert set(town.ground_classes[_pixel(town, pts)]) <= DRIVABLE


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_parking_spots(towns: dict[str, Town], style: str) -> None:
    town = towns[style]
    assert town.parking
    top = town.semantic_raster()
    for spot in town.parking:
        assert spot.kind in ("curb", "lot")
        c, s = np.cos(spot.yaw), np.sin(spot.yaw)
        u, v = np.meshgrid(
            np.linspace(-0.45, 0.45, 7) * spot.length, np.linspace(-0.4, 0.4, 5) * spot.width
        )
        pts = np.column_stack(
            [spot.x + c * u.ravel() - s * v.ravel(), spot.y + s * u.ravel() + c * v.ravel()]
        )
        rows, cols = _pixel(town, pts)
        assert set(town.ground_classes[rows, cols]) <= {
            schema.SEM["parking"],
            schema.SEM["lane_marking"],
        }
        assert not np.isin(top[rows, cols], list(SOLID_SEM)).any()
        assert (
            town.ground_classes[_pixel(town, np.array([[spot.x, spot.y]]))][0]
            == schema.SEM["parking"]
        )


def test_industrial_has_lots_and_suburb_has_trees(towns: dict[str, Town]) -> None:
    lots = sum(p.kind == "lot" for p in towns["industrial"].parking)
    assert lots > 50
    trees = sum(s.shape == "ellipsoid" for s in towns["suburb"].solids)
    assert trees > 2 * sum(s.shape == "ellipsoid" for s in towns["downtown"].solids)


def test_same_seed_same_town_and_different_seed_differs() -> None:
    a, b = (build_town("suburb", CFG, np.random.default_rng(3)) for _ in range(2))
    c = build_town("suburb", CFG, np.random.default_rng(4))
    np.testing.assert_array_equal(a.ground_classes, b.ground_classes)
    np.testing.assert_array_equal(a.ground_rgb, b.ground_rgb)
    assert len(a.solids) == len(b.solids)
    assert all(
        np.array_equal(s.center, t.center) and s.rgba == t.rgba
        for s, t in zip(a.solids, b.solids, strict=True)
    )
    assert a.parking == b.parking
    assert not np.array_equal(a.ground_classes, c.ground_classes)


def test_coarse_semantic_raster_matches_full_resolution(towns: dict[str, Town]) -> None:
    town = towns["downtown"]
    fine, coarse = town.semantic_raster(), town.semantic_raster(1.0)
    assert coarse.shape == (300, 300) and coarse.dtype == np.uint8
    step = round(1.0 / town.m_per_px)
    sampled = fine[step // 2 :: step, step // 2 :: step]
    assert np.mean(sampled == coarse) > 0.97


def test_town_pickles(towns: dict[str, Town]) -> None:
    town = pickle.loads(pickle.dumps(towns["industrial"]))
    np.testing.assert_array_equal(town.ground_classes, towns["industrial"].ground_classes)
    assert len(town.lanes) == len(towns["industrial"].lanes)
