"""The look of a flight as pure description: presets, paint, bodies, facades, roofs, road wear."""

from __future__ import annotations

import numpy as np
import pytest

from coperception_uavs.core import config, schema
from coperception_uavs.core.config import AppearanceConfig, TownConfig
from coperception_uavs.core.errors import ConfigError
from generator.scene import appearance, town, vehicles
from generator.scene.styles import TOWN_STYLES

SMALL_TOWN = TownConfig(extent_m=160.0, texture_m_per_px=0.2)


@pytest.fixture(scope="module")
def towns() -> dict[str, town.Town]:
    return {s: town.build_town(s, SMALL_TOWN, np.random.default_rng(5)) for s in TOWN_STYLES}


# --------------------------------------------------------------------------- light and weather
@pytest.mark.parametrize("name", sorted(appearance.PRESETS))
def test_each_preset_samples_inside_its_ranges(name: str) -> None:
    preset = appearance.PRESETS[name]
    rng = np.random.default_rng(0)
    for _ in range(50):
        drawn, light = appearance.sample_lighting(AppearanceConfig(preset=name), rng)
        d = np.asarray(light.sun_direction)
        elevation = np.degrees(np.arcsin(-d[2]))
        assert drawn == name
        assert np.linalg.norm(d) == pytest.approx(1.0)
        assert preset.elevation_deg[0] - 1e-9 <= elevation <= preset.elevation_deg[1] + 1e-9
        assert preset.fog_start_m[0] <= light.fog_start_m <= preset.fog_start_m[1]
        assert preset.fog_end_m[0] <= light.fog_end_m <= preset.fog_end_m[1]
        for rgb in (light.sun_rgb, light.ambient_rgb, light.sky_top_rgb, light.fog_rgb):
            assert all(0.0 <= c <= 1.0 for c in rgb)


def test_random_draws_every_weather_preset_and_the_sun_ranges_override() -> None:
    rng = np.random.default_rng(1)
    drawn = {appearance.sample_lighting(AppearanceConfig(), rng)[0] for _ in range(200)}
    assert drawn == set(appearance.WEATHER)
    cfg = AppearanceConfig(preset="dusk", sun_elevation_deg=(60.0, 61.0))
    _, light = appearance.sample_lighting(cfg, rng)
    assert 60.0 - 1e-9 <= np.degrees(np.arcsin(-light.sun_direction[2])) <= 61.0 + 1e-9


def test_plain_is_the_fixed_daylight_of_earlier_versions() -> None:
    cfg = AppearanceConfig(preset="plain")
    a = appearance.sample_lighting(cfg, np.random.default_rng(0))
    b = appearance.sample_lighting(cfg, np.random.default_rng(99))
    assert a == b
    earlier = np.array([-0.35, -0.25, -1.0])
    np.testing.assert_allclose(a[1].sun_direction, earlier / np.linalg.norm(earlier), atol=1e-3)
    assert a[1].fog_end_m == 0.0


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"preset": "foggy"}, "appearance.preset"),
        ({"road_wear": -1.0}, "appearance.road_wear"),
        ({"sun_elevation_deg": (30.0,)}, "appearance.sun_elevation_deg"),
        ({"sun_azimuth_deg": (90.0, 10.0)}, "appearance.sun_azimuth_deg"),
    ],
)
def test_bad_appearance_values_name_their_key(overrides: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        config.resolve(
            "tiny",
            overrides=[
                f"appearance.{k}={list(v) if isinstance(v, tuple) else v}"
                for k, v in overrides.items()
            ],
        )
    assert err.value.key == key


# --------------------------------------------------------------------------- vehicles
def test_paint_shares_are_mostly_white_black_grey_and_silver() -> None:
    fleet = tuple(
        vehicles.Vehicle(i + 1, "car", "vehicle.car", (1.8, 4.5, 1.5), (0.5, 0.5, 0.5, 1.0), False)
        for i in range(5000)
    )
    paints = np.array([body for body, _ in appearance.draw_paints(fleet, np.random.default_rng(2))])
    palette = np.array([rgb for rgb, _ in appearance.PAINTS["car"]])
    nearest = np.argmin(((paints[:, None, :] - palette[None]) ** 2).sum(-1), axis=1)
    shares = np.bincount(nearest, minlength=len(palette)) / len(fleet)
    expected = np.array([share for _, share in appearance.PAINTS["car"]])
    np.testing.assert_allclose(shares, expected / expected.sum(), atol=0.025)  # 4 sigma
    assert shares[:4].sum() > 0.7  # white, black, grey, silver


@pytest.mark.parametrize("vehicle_type", sorted(vehicles.BODY_TYPES))
def test_every_body_fits_its_box_and_fills_it(vehicle_type: str) -> None:
    """Parts stay inside the [-0.5, 0.5]³ box (the 3D box encloses the vehicle) and together
    reach each of its six faces (the box is tight)."""
    for body, (_, parts) in vehicles.BODY_TYPES[vehicle_type].items():
        lo = np.array([np.subtract(p.center, np.divide(p.size, 2)) for p in parts])
        hi = np.array([np.add(p.center, np.divide(p.size, 2)) for p in parts])
        assert (lo >= -0.5 - 1e-9).all() and (hi <= 0.5 + 1e-9).all(), body
        np.testing.assert_allclose(lo.min(axis=0), -0.5, atol=1e-9, err_msg=body)
        np.testing.assert_allclose(hi.max(axis=0), 0.5, atol=1e-9, err_msg=body)
        assert {p.finish for p in parts} >= {"paint", "glass", "tyre"}, body


def test_body_draws_follow_the_shares() -> None:
    fleet = tuple(
        vehicles.Vehicle(i + 1, "car", "vehicle.car", (1.8, 4.5, 1.5), (0.5, 0.5, 0.5, 1.0), False)
        for i in range(6000)
    )
    bodies = vehicles.draw_bodies(fleet, np.random.default_rng(3))
    for name, (share, _) in vehicles.BODY_TYPES["car"].items():
        assert bodies.count(name) / len(fleet) == pytest.approx(share, abs=0.02)


# --------------------------------------------------------------------------- buildings
def _box_bounds(center, half, yaw) -> tuple[np.ndarray, np.ndarray]:
    """Corners of a yawed box <8, 3>."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    local = signs * np.asarray(half)
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return local @ rot.T + np.asarray(center), rot


@pytest.mark.parametrize("style", TOWN_STYLES)
def test_building_parts_stay_inside_their_building_and_reach_its_top(towns, style) -> None:
    town_ = towns[style]
    look = appearance.town_look(town_, AppearanceConfig(), np.random.default_rng(4))
    assert len(look.parts) == len(town_.solids)
    furnished = 0
    for solid, parts in zip(town_.solids, look.parts, strict=True):
        if solid.semantic != schema.SEM["building"]:
            assert parts is None
            continue
        corners, rot = _box_bounds(solid.center, solid.half_size, solid.yaw)
        for part in parts:
            pc, _ = _box_bounds(part.center, part.half_size, part.yaw)
            local = (pc - np.asarray(solid.center)) @ rot  # in the building's frame
            assert (np.abs(local) <= np.asarray(solid.half_size) + 1e-6).all()
        tops = [p.center[2] + p.half_size[2] for p in parts]
        assert max(tops) == pytest.approx(solid.top)
        assert min(p.center[2] - p.half_size[2] for p in parts) == pytest.approx(0.0)
        assert parts[0].facade in TOWN_STYLES[style].facades + TOWN_STYLES[style].tower_facades
        furnished += len(parts) > 2
    assert furnished > 0 or style == "suburb"


def test_switching_facades_off_moves_no_roof(towns) -> None:
    town_ = towns["downtown"]
    on = appearance.town_look(town_, AppearanceConfig(), np.random.default_rng(6))
    off = appearance.town_look(town_, AppearanceConfig(facades=False), np.random.default_rng(6))
    for a, b in zip(on.parts, off.parts, strict=True):
        if a is None:
            assert b is None
            continue
        assert [p.facade for p in b] == [None] * len(b)
        for pa, pb in zip(a, b, strict=True):
            np.testing.assert_array_equal(pa.center, pb.center)
            np.testing.assert_array_equal(pa.half_size, pb.half_size)
    bare = appearance.town_look(
        town_, AppearanceConfig(roof_furniture=False), np.random.default_rng(6)
    )
    assert all(p is None or len(p) == 1 for p in bare.parts)


def test_facade_tiles_have_dark_windows_on_light_walls() -> None:
    for name, facade in appearance.FACADES.items():
        tile = appearance.facade_tile(facade).astype(int).sum(axis=2)
        wall, window = tile[1, 1], tile[tile.shape[0] // 2, tile.shape[1] // 2]
        if facade.window_h < 0.3:  # high strip windows: look at the strip
            row = int((1.0 - facade.sill - facade.window_h / 2) * tile.shape[0])
            window = tile[row, tile.shape[1] // 2]
            wall = tile[tile.shape[0] // 2, tile.shape[1] // 2]
        assert window < wall - 200, name


# --------------------------------------------------------------------------- road wear
def test_road_wear_paints_roads_only_and_changes_no_other_draw() -> None:
    plain = town.build_town("downtown", SMALL_TOWN, np.random.default_rng(8))
    worn = town.build_town("downtown", SMALL_TOWN, np.random.default_rng(8), road_wear=1.0)
    np.testing.assert_array_equal(plain.ground_classes, worn.ground_classes)
    assert len(plain.solids) == len(worn.solids)
    for a, b in zip(plain.solids, worn.solids, strict=True):
        np.testing.assert_array_equal(a.center, b.center)
        assert a.rgba == b.rgba
    changed = (plain.ground_rgb != worn.ground_rgb).any(axis=2)
    worn_classes = np.isin(
        plain.ground_classes, [schema.SEM[n] for n in ("roadway", "parking", "lane_marking")]
    )
    assert changed.any()
    assert not (changed & ~worn_classes).any()
    markings = plain.ground_classes == schema.SEM["lane_marking"]
    assert worn.ground_rgb[markings].mean() < plain.ground_rgb[markings].mean()


@pytest.mark.parametrize("vehicle_type", sorted(vehicles.BODY_TYPES))
def test_every_box_centre_lies_inside_a_part(vehicle_type: str) -> None:
    """So the ray from any camera to a vehicle's 3D-box centre meets the vehicle first when
    nothing else stands in front: an unoccluded vehicle's projected centre is one of its pixels."""
    for body, (_, parts) in vehicles.BODY_TYPES[vehicle_type].items():
        inside = [all(abs(c) < s / 2 for c, s in zip(p.center, p.size, strict=True)) for p in parts]
        assert any(inside), body


def test_presets_share_bodies_and_paint() -> None:
    fleet = tuple(
        vehicles.Vehicle(
            i + 1,
            t,
            schema.VEHICLE_TYPES[t].category,
            schema.VEHICLE_TYPES[t].size,
            (0.5, 0.5, 0.5, 1.0),
            False,
        )
        for i, t in enumerate(["car", "van", "truck", "bus"] * 5)
    )
    looks = [
        appearance.flight_look(
            AppearanceConfig(preset=name),
            appearance.TownLook(()),
            fleet,
            np.random.default_rng(1),
            np.random.default_rng(2),
        )
        for name in ("random", "clear", "dusk")
    ]
    assert len({look.lighting for look in looks}) == 3
    assert len({look.paints for look in looks}) == 1
    assert len({look.bodies for look in looks}) == 1
