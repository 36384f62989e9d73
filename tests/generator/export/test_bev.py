"""Tests of generator/export/bev.py: grid convention, yaw-only pose, exact footprints, ground
sampling."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.config import AnnotationConfig, TownConfig, TrafficConfig
from generator.export import bev
from generator.scene.town import build_town
from generator.scene.traffic import simulate_traffic

SEM, BEV = schema.SEM, schema.BEV
CFG = AnnotationConfig()


@dataclass(frozen=True)
class _Solid:
    """Stand-in with the fields of ``town.Solid``."""

    semantic: int
    shape: str
    center: tuple[float, float, float]
    half_size: tuple[float, float, float]
    yaw: float = 0.0
    rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)


def _town(solids: list[_Solid], extent_m: float = 200.0, m_per_px: float = 0.1) -> SimpleNamespace:
    """Terrain everywhere, with a 10 m wide east–west road (y in [-5, 5]) marked on its centre line."""
    p = int(round(extent_m / m_per_px))
    ground = np.full((p, p), SEM["terrain"], dtype=np.uint8)
    y = extent_m / 2 - (np.arange(p) + 0.5) * m_per_px  # row centres
    ground[np.abs(y) <= 5.0] = SEM["roadway"]
    ground[np.abs(y) <= 0.1] = SEM["lane_marking"]
    return SimpleNamespace(
        extent_m=extent_m, m_per_px=m_per_px, ground_classes=ground, solids=solids
    )


_NO_VEHICLES = ([], SimpleNamespace(xy=np.zeros((0, 2)), yaw=np.zeros(0)))


def _pose(x: float, y: float, yaw_deg: float, z: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    return np.array([x, y, z]), geometry.yaw_quat(np.radians(yaw_deg))


def _render(
    town: SimpleNamespace, pose: tuple[np.ndarray, np.ndarray], vehicles=_NO_VEHICLES, cfg=CFG
) -> np.ndarray:
    return bev.render_bev(bev.TownBevIndex(town), *vehicles, *pose, cfg)


def _cell(x: float, y: float, cfg: AnnotationConfig = CFG) -> tuple[int, int]:
    rows, cols = bev.bev_grid(cfg).cell_of(np.array([[x, y]]))
    return int(rows[0]), int(cols[0])


# --------------------------------------------------------------------------- grid and pose
def test_grid_size_and_cell_centres_follow_the_config() -> None:
    assert bev.bev_grid(CFG).cell_centres().shape == (384, 384, 2)
    cfg = AnnotationConfig(bev_range_m=32.0, bev_m_per_cell=0.5)
    grid = bev.bev_grid(cfg).cell_centres()
    assert grid.shape == (64, 64, 2)
    np.testing.assert_allclose(grid[0, 0], [15.75, 15.75])  # forward-left corner
    np.testing.assert_allclose(grid[63, 0], [-15.75, 15.75])  # back-left
    np.testing.assert_allclose(grid[0, 63], [15.75, -15.75])  # forward-right
    rows, cols = bev.bev_grid(cfg).cell_of(grid.reshape(-1, 2))
    np.testing.assert_array_equal(rows.reshape(64, 64), np.arange(64)[:, None].repeat(64, 1))
    np.testing.assert_array_equal(cols.reshape(64, 64), np.arange(64)[None, :].repeat(64, 0))


def test_bev_pose_keeps_yaw_only_on_the_ground() -> None:
    q = geometry.matrix_to_quat(geometry.rpy_to_matrix(0.05, -0.04, 1.2))
    translation, rotation = bev.bev_pose(np.array([3.0, -4.0, 60.0]), q)
    np.testing.assert_allclose(translation, [3.0, -4.0, 0.0])
    np.testing.assert_allclose(rotation, geometry.yaw_quat(1.2), atol=1e-12)


def test_roll_and_pitch_do_not_change_the_map() -> None:
    town = _town([_Solid(SEM["building"], "box", (20.0, 10.0, 10.0), (5.0, 3.0, 10.0), 0.3)])
    tilted = geometry.matrix_to_quat(geometry.rpy_to_matrix(0.1, -0.08, np.radians(30)))
    level = _render(town, _pose(1.0, 2.0, 30.0))
    np.testing.assert_array_equal(_render(town, (np.array([1.0, 2.0, 40.0]), tilted)), level)


# --------------------------------------------------------------------------- solids
@pytest.mark.parametrize(
    ("yaw_deg", "body_xy"), [(0, (20.0, 0.0)), (90, (0.0, -20.0)), (180, (-20.0, 0.0))]
)
def test_building_lands_where_the_uav_yaw_puts_it(
    yaw_deg: float, body_xy: tuple[float, float]
) -> None:
    town = _town([_Solid(SEM["building"], "box", (20.0, 0.0, 10.0), (2.0, 2.0, 10.0))])
    out = _render(town, _pose(0.0, 0.0, yaw_deg))
    r, c = _cell(*body_xy)
    rows, cols = np.nonzero(out == BEV["building"])
    assert out[r, c] == BEV["building"]
    assert rows.size == 16 * 16  # 4 m × 4 m at 0.25 m
    assert (rows.mean(), cols.mean()) == (r - 0.5, c - 0.5)  # centred on the cell corner at body_xy


def test_the_highest_solid_wins_and_crowns_are_vegetation() -> None:
    building = _Solid(SEM["building"], "box", (10.0, 10.0, 5.0), (4.0, 4.0, 5.0))  # top 10 m
    crown = _Solid(SEM["vegetation"], "ellipsoid", (14.0, 10.0, 9.0), (3.0, 3.0, 3.0))  # top 12 m
    trunk = _Solid(SEM["prop"], "cylinder", (14.0, 10.0, 3.0), (0.3, 0.3, 3.0))  # top 6 m: hidden
    for solids in ([building, crown, trunk], [crown, trunk, building]):
        out = _render(_town(solids), _pose(0.0, 0.0, 0.0))
        assert out[_cell(14.0, 10.0)] == BEV["vegetation"]
        assert out[_cell(12.0, 10.0)] == BEV["vegetation"]  # overlap: the crown is higher
        assert out[_cell(7.0, 10.0)] == BEV["building"]
        disc = np.count_nonzero(out == BEV["vegetation"])
        assert abs(disc - np.pi * 9 / 0.25**2) < 30


def test_yawed_box_footprint_is_exact_at_cell_centres() -> None:
    solid = _Solid(SEM["building"], "box", (5.3, -7.1, 4.0), (6.0, 2.5, 4.0), 0.7)
    out = _render(_town([solid]), _pose(0.0, 0.0, 25.0))
    grid = bev.bev_grid(CFG).cell_centres()
    center_body = geometry.rot_z(-np.radians(25.0))[:2, :2] @ solid.center[:2]
    corners = geometry.bev_box_polygon(center_body, 12.0, 5.0, 0.7 - np.radians(25.0))
    # Point-in-convex-polygon (counter-clockwise corners) at every cell centre.
    edges = np.roll(corners, -1, axis=0) - corners
    rel = grid[:, :, None, :] - corners
    inside = np.all(edges[:, 0] * rel[..., 1] - edges[:, 1] * rel[..., 0] >= 0, axis=-1)
    np.testing.assert_array_equal(out == BEV["building"], inside)


# --------------------------------------------------------------------------- vehicles
def _vehicles(xy: list[tuple[float, float]], yaw: list[float], size=(1.8, 4.5, 1.5)):
    vehicles = [SimpleNamespace(instance=i + 1, size=size) for i in range(len(xy))]
    return vehicles, SimpleNamespace(xy=np.array(xy, dtype=float), yaw=np.array(yaw, dtype=float))


def test_vehicle_ahead_is_above_centre_and_left_is_left() -> None:
    town = _town([])
    half = bev.bev_grid(CFG).size // 2
    ahead = _render(town, _pose(0.0, 0.0, 90.0), _vehicles([(0.0, 20.0)], [0.0]))  # UAV heads north
    rows, cols = np.nonzero(ahead == BEV["vehicle"])
    assert rows.max() < half and abs(cols.mean() - (half - 0.5)) < 1
    left = _render(town, _pose(0.0, 0.0, 90.0), _vehicles([(-20.0, 0.0)], [0.0]))  # west = left
    rows, cols = np.nonzero(left == BEV["vehicle"])
    assert cols.max() < half and abs(rows.mean() - (half - 0.5)) < 1


def test_vehicle_footprint_area_and_it_is_painted_last() -> None:
    building = _Solid(SEM["building"], "box", (0.0, 30.0, 10.0), (10.0, 10.0, 10.0))
    vehicles = _vehicles([(0.0, 30.0), (-30.0, 0.0)], [0.4, 2.0])
    out = _render(_town([building]), _pose(0.0, 0.0, 10.0), vehicles)
    area = 4.5 * 1.8 / 0.25**2
    assert abs(np.count_nonzero(out == BEV["vehicle"]) - 2 * area) < 2 * 8
    yaw = np.radians(10.0)
    assert out[_cell(30.0 * np.sin(yaw), 30.0 * np.cos(yaw))] == BEV["vehicle"]  # on the roof
    assert np.count_nonzero(out == BEV["building"]) > 1400


# --------------------------------------------------------------------------- ground
def test_ground_classes_are_sampled_at_cell_centres() -> None:
    town = _town([])
    out = _render(town, _pose(10.0, 2.0, 90.0))  # heading north: the east–west road runs across
    grid = bev.bev_grid(CFG).cell_centres()
    global_y = 2.0 + grid[..., 0]  # forward = north
    expected = np.where(np.abs(global_y) <= 5.0, BEV["roadway"], BEV["terrain"])
    # Nearest-pixel sampling at 0.1 m can move the road edge by one town pixel.
    edge = np.abs(np.abs(global_y) - 5.0) < 0.1
    np.testing.assert_array_equal(out[~edge], expected[~edge])
    assert not np.any(out == 3)  # lane markings are roadway in the BEV classes (3 = sidewalk)


def test_cells_outside_the_town_are_others() -> None:
    town = _town([], extent_m=200.0)
    out = _render(town, _pose(90.0, 0.0, 0.0))  # 10 m from the east edge, heading east
    r_edge = _cell(10.0, 0.0)[0]
    assert np.all(out[: r_edge - 1] == BEV["others"])
    assert np.all(out[r_edge + 1 :] != BEV["others"])


def test_an_empty_town_index() -> None:
    index = bev.TownBevIndex(_town([], extent_m=400.0))
    assert len(index.solids) == 0
    out = bev.render_bev(index, *_NO_VEHICLES, *_pose(0.0, 60.0, 0.0), CFG)
    assert out.dtype == np.uint8 and out.shape == (384, 384) and np.all(out == BEV["terrain"])


# --------------------------------------------------------------------------- with the real town
@functools.cache
def _real_town(style: str):
    return build_town(style, TownConfig(extent_m=200.0), np.random.default_rng(7))


@pytest.fixture(scope="module")
def real_town():
    return _real_town("downtown")


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_real_town_map_equals_the_towns_own_semantic_raster(style: str) -> None:
    # Heading north over the town centre with cells of the town's pixel size, BEV cell (r, c) is
    # the raster pixel (r + k, c + k), k = (extent / 2 - range / 2) / res.
    town = _real_town(style)
    res = town.m_per_px
    cfg = AnnotationConfig(bev_range_m=96.0, bev_m_per_cell=res)
    out = _render(town, _pose(0.0, 0.0, 90.0), cfg=cfg)
    k = int(round((town.extent_m - 96.0) / 2 / res))
    n = bev.bev_grid(cfg).size
    expected = bev.SEMANTIC_TO_BEV_LUT[town.semantic_raster()[k : k + n, k : k + n]]
    assert np.mean(out != expected) < 1e-4  # only cell centres exactly on a footprint edge differ
    assert len(np.unique(expected)) >= 4


def test_real_town_map_shows_roadway_under_a_uav_over_a_lane(real_town) -> None:
    lane = max(real_town.lanes, key=lambda ln: ln.length)
    mid = (lane.start + lane.end) / 2
    out = _render(real_town, _pose(mid[0], mid[1], np.degrees(lane.heading)))
    centre = bev.bev_grid(CFG).size // 2
    patch = out[centre - 4 : centre + 4, centre - 2 : centre + 2]  # 2 m along, 1 m across the lane
    assert np.mean(patch == BEV["roadway"]) > 0.9


def test_real_traffic_vehicles_land_where_their_states_say(real_town) -> None:
    traffic = simulate_traffic(real_town, TrafficConfig(), 2.0, np.random.default_rng(3))
    states = traffic.state(1.0)
    assert len(traffic.vehicles) > 0
    uav_xy, yaw = states.xy[0] + [5.0, -3.0], 0.6
    out = _render(real_town, _pose(*uav_xy, np.degrees(yaw)), (traffic.vehicles, states))
    c, s = np.cos(yaw), np.sin(yaw)
    d = states.xy - uav_xy
    body = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    rows, cols = bev.bev_grid(CFG).cell_of(body)
    on_map = (rows >= 0) & (rows < out.shape[0]) & (cols >= 0) & (cols < out.shape[1])
    assert on_map[0]
    np.testing.assert_array_equal(out[rows[on_map], cols[on_map]], BEV["vehicle"])


def test_the_index_is_built_once_per_town() -> None:
    town, other = _real_town("suburb"), _real_town("downtown")
    index = bev.TownBevIndex.of(town)
    assert bev.TownBevIndex.of(town) is index
    assert bev.TownBevIndex.of(other) is not index
    np.testing.assert_array_equal(index.ground, bev.TownBevIndex(town).ground)
