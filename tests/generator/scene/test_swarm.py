"""Swarm flights: formation registry, rigid discipline flights, separated dynamic flights, and
clearance of the town's solids (checked against their geometry, not the planner's raster)."""

from __future__ import annotations

import functools
import pickle
import re
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.config import FlightSpec, RigConfig, SwarmConfig, TownConfig
from coperception_uavs.core.errors import ConfigError
from generator.scene.formations import FORMATION_SHAPES
from generator.scene.rig import build_rig
from generator.scene.swarm import SwarmFlight, plan_flight
from generator.scene.town import Solid, Town, build_town

EXTENT_M = 400.0
ALTITUDE_M = 40.0
DURATION_S = 60.0
TOWN = SimpleNamespace(extent_m=EXTENT_M, solids=())  # an ObstacleMap with no obstacles
CFG = SwarmConfig()
TIMES = np.linspace(0.0, DURATION_S, 121)


def _plan(
    formation: str, shape: str = "none", seed: int = 0, cfg: SwarmConfig = CFG
) -> SwarmFlight:
    spec = FlightSpec(0, "downtown", ALTITUDE_M, formation, shape)
    return plan_flight(spec, TOWN, cfg, DURATION_S, np.random.default_rng(seed))


_flight = functools.cache(_plan)  # flights are immutable: tests share them


def _positions(flight: SwarmFlight, times: np.ndarray = TIMES) -> np.ndarray:
    return np.stack([flight.poses(t)[0] for t in times])  # [T, N, 3]


@pytest.mark.parametrize(("formation", "shape"), [("discipline", "wedge"), ("dynamic", "none")])
def test_positions_at_matches_poses(formation, shape):
    flight = _flight(formation, shape)
    np.testing.assert_allclose(flight.positions_at(TIMES[::10]), _positions(flight, TIMES[::10]))


def _pair_distances(positions: np.ndarray) -> np.ndarray:
    n = positions.shape[1]
    i, j = np.triu_indices(n, 1)
    return np.linalg.norm(positions[:, i] - positions[:, j], axis=-1)  # [T, pairs]


FLIGHTS = [("discipline", shape) for shape in schema.FORMATION_SHAPES] + [("dynamic", "none")]


def test_registry_matches_schema():
    assert tuple(FORMATION_SHAPES) == schema.FORMATION_SHAPES


@pytest.mark.parametrize("shape", schema.FORMATION_SHAPES)
@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 10, 16])
def test_formation_shapes(shape, n):
    spacing = 40.0
    offsets = FORMATION_SHAPES[shape](n, spacing)
    assert offsets.shape == (n, 2)
    np.testing.assert_allclose(offsets.mean(axis=0), 0.0, atol=1e-9)
    if n == 1:
        return
    d = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    # Distinct positions, and every UAV's nearest neighbour exactly one spacing away.
    np.testing.assert_allclose(d.min(axis=1), spacing, rtol=1e-9)


@pytest.mark.parametrize("shape", schema.FORMATION_SHAPES)
def test_discipline_is_rigid(shape):
    flight = _flight("discipline", shape)
    assert (flight.formation, flight.shape, flight.num_uavs) == ("discipline", shape, 5)
    d = _pair_distances(flight.positions_at(np.arange(0.0, DURATION_S, 0.1)))
    assert (d.max(axis=0) - d.min(axis=0)).max() < 0.01
    offsets = FORMATION_SHAPES[shape](CFG.num_uavs, CFG.spacing_m)
    d0 = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)[np.triu_indices(5, 1)]
    np.testing.assert_allclose(d[0], d0, atol=1e-6)


def test_dynamic_moves_and_keeps_separation():
    for seed in range(3):
        flight = _flight("dynamic", seed=seed)
        assert flight.shape == "none"
        dense = np.arange(0.0, DURATION_S, 0.05)
        d = _pair_distances(flight.positions_at(dense))
        assert d.min() >= CFG.min_separation_m
        assert (d.max(axis=0) - d.min(axis=0)).min() > 5.0  # every pair's distance changes


@pytest.mark.parametrize(("formation", "shape"), FLIGHTS)
def test_altitude_and_inside_town(formation, shape):
    p = _flight(formation, shape).positions_at(np.arange(0.0, DURATION_S, 0.1))
    np.testing.assert_allclose(p[..., 2], ALTITUDE_M)
    # Inside the town with a margin of about the altitude, so the cameras mostly see the town.
    assert np.abs(p[..., :2]).max() <= EXTENT_M / 2 - ALTITUDE_M + 1e-6


@pytest.mark.parametrize(("formation", "shape"), FLIGHTS)
def test_velocities_match_finite_differences(formation, shape):
    flight = _flight(formation, shape)
    h = 1e-3
    for t in np.linspace(0.1, DURATION_S - 0.1, 25):
        numeric = (flight.poses(t + h)[0] - flight.poses(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(flight.velocities(t), numeric, atol=2e-3)


@pytest.mark.parametrize(("formation", "shape"), FLIGHTS)
def test_speed_and_smooth_yaw(formation, shape):
    flight = _flight(formation, shape)
    speed = np.linalg.norm(np.stack([flight.velocities(t) for t in TIMES]).mean(axis=1), axis=-1)
    if formation == "discipline":  # the formation's centre flies at the configured speed
        np.testing.assert_allclose(speed, CFG.speed_mps, rtol=1e-3)
    yaws = np.array([[geometry.quat_yaw(q) for q in flight.poses(t)[1]] for t in TIMES])
    step = geometry.wrap_angle(np.diff(yaws, axis=0))  # 0.5 s apart
    assert np.abs(step).max() < np.radians(30)  # no jumps in heading
    assert np.abs(np.diff(step, axis=0)).max() < np.radians(10)  # nor in the turn rate


@pytest.mark.parametrize(("formation", "shape"), FLIGHTS)
def test_yaw_follows_motion(formation, shape):
    """Body x ≈ direction of motion (the formation's centre for discipline flights)."""
    flight = _flight(formation, shape)
    tolerance = np.cos(np.radians(2 * CFG.attitude_jitter_deg + 0.5))
    for t in TIMES:
        _, q = flight.poses(t)
        forward = geometry.quat_to_matrix(q)[:, :, 0]  # [N, 3] body x in the global frame
        v = flight.velocities(t)
        if formation == "discipline":
            v = np.broadcast_to(v.mean(axis=0), v.shape)
        cos = np.sum(forward * v, axis=1) / np.linalg.norm(v, axis=1)
        assert cos.min() > tolerance


def test_attitude_jitter_bounded_and_off():
    flight = _flight("dynamic")
    tilts = []
    for t in TIMES:
        up = geometry.quat_to_matrix(flight.poses(t)[1])[:, :, 2]
        tilts.append(np.degrees(np.arccos(np.clip(up[:, 2], -1, 1))))
    tilts = np.array(tilts)
    assert 0.05 < tilts.max() <= np.sqrt(2) * CFG.attitude_jitter_deg + 1e-6
    calm = _flight("dynamic", cfg=SwarmConfig(attitude_jitter_deg=0.0))
    up = geometry.quat_to_matrix(calm.poses(3.0)[1])[:, :, 2]
    np.testing.assert_allclose(up, np.tile([0.0, 0.0, 1.0], (5, 1)), atol=1e-12)


@pytest.mark.parametrize(("formation", "shape"), FLIGHTS)
def test_deterministic_and_picklable(formation, shape):
    a, b = _plan(formation, shape, seed=7), _plan(formation, shape, seed=7)
    other = _plan(formation, shape, seed=8)
    copy = pickle.loads(pickle.dumps(a))
    for t in (0.0, 13.3, DURATION_S):
        for flight in (b, copy):
            for x, y in zip(a.poses(t), flight.poses(t), strict=True):
                np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(a.velocities(t), flight.velocities(t))
    assert not np.allclose(a.poses(5.0)[0], other.poses(5.0)[0])


@pytest.mark.parametrize("num_uavs", [1, 2, 16])
def test_swarm_sizes(num_uavs):
    cfg = SwarmConfig(num_uavs=num_uavs, spacing_m=20.0, min_separation_m=10.0)
    for formation, shape in [("discipline", "circle"), ("dynamic", "none")]:
        flight = _flight(formation, shape, cfg=cfg)
        positions, quaternions = flight.poses(1.0)
        assert positions.shape == (num_uavs, 3) and quaternions.shape == (num_uavs, 4)
        assert flight.velocities(1.0).shape == (num_uavs, 3)
        if num_uavs > 1:
            assert (
                _pair_distances(flight.positions_at(np.arange(0, DURATION_S, 0.05))).min() >= 10.0
            )


def _reach(offsets: np.ndarray) -> float:
    return float(np.hypot(offsets[:, 0], offsets[:, 1]).max())


@pytest.mark.parametrize("shape", schema.FORMATION_SHAPES)
def test_swarm_too_big_for_town(shape):
    """One error naming swarm.num_uavs and the most UAVs the town holds: that many fly, one more
    does not."""
    big = SwarmConfig(num_uavs=16, spacing_m=110.0)
    with pytest.raises(ConfigError, match="swarm.num_uavs") as caught:
        _flight("discipline", shape, cfg=big)
    fits = int(re.search(r"holds at most (\d+) at that spacing", str(caught.value)).group(1))
    assert 1 < fits < 16
    assert _flight("discipline", shape, cfg=replace(big, num_uavs=fits)).num_uavs == fits
    with pytest.raises(ConfigError, match="swarm.num_uavs"):
        _flight("discipline", shape, cfg=replace(big, num_uavs=fits + 1))


@pytest.mark.parametrize("shape", ["line_abreast", "column", "wedge"])
def test_long_shapes_repeat_in_ranks(shape):
    """Beyond five UAVs a line, a column or a wedge adds ranks instead of length: 16 of them
    reach less than twice as far as 5, and no farther than 16 in a cross."""
    offsets = {n: FORMATION_SHAPES[shape](n, 40.0) for n in (5, 10, 16)}
    np.testing.assert_allclose(offsets[10][:5] - offsets[10][:5].mean(axis=0), offsets[5])
    assert _reach(offsets[16]) < 2 * _reach(offsets[5])
    assert _reach(offsets[16]) < _reach(FORMATION_SHAPES["cross"](16, 40.0))


# --------------------------------------------------------------------------- clearance of the town's solids
CLEAR_TOWN_CFG = TownConfig(extent_m=EXTENT_M, texture_m_per_px=0.5)


@functools.cache
def _real_town(style: str) -> Town:
    return build_town(style, CLEAR_TOWN_CFG, np.random.default_rng(21))


def _footprint_distance(solid: Solid, xy: np.ndarray) -> np.ndarray:
    """Horizontal distance <n> from points <n, 2> to a solid's footprint: a yawed rectangle for
    boxes, a disc of the largest semi-axis otherwise (0 inside)."""
    d = xy - solid.center[:2]
    if solid.shape != "box":
        return np.maximum(np.hypot(d[:, 0], d[:, 1]) - solid.half_size[:2].max(), 0.0)
    c, s = np.cos(solid.yaw), np.sin(solid.yaw)
    lx = np.abs(c * d[:, 0] + s * d[:, 1]) - solid.half_size[0]
    ly = np.abs(-s * d[:, 0] + c * d[:, 1]) - solid.half_size[1]
    return np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))


def _assert_clear(town: Town, flight: SwarmFlight, cfg: SwarmConfig = CFG) -> None:
    """No solid within clearance_m of a UAV reaches altitude - clearance_m, at dense timestamps."""
    xy = flight.positions_at(np.arange(0.0, DURATION_S, 0.05))[..., :2].reshape(-1, 2)
    ceiling = flight.altitude_m - cfg.clearance_m
    for solid in town.solids:
        if solid.top >= ceiling:
            gap = _footprint_distance(solid, xy).min()
            assert gap > cfg.clearance_m, f"a {solid.top:.0f} m solid {gap:.1f} m from a UAV"


CLEARANCE_CASES = [
    (style, altitude, formation, shape)
    for style in schema.TOWN_STYLES
    for altitude in (40.0, 60.0, 80.0)
    for formation, shape in [("dynamic", "none"), ("discipline", "line_abreast")]
] + [
    (style, 40.0, "discipline", shape)
    for style in schema.TOWN_STYLES
    for shape in schema.FORMATION_SHAPES
    if shape != "line_abreast"
]


@pytest.mark.parametrize(("style", "altitude", "formation", "shape"), CLEARANCE_CASES)
def test_uavs_keep_clear_of_solids(style, altitude, formation, shape):
    town = _real_town(style)
    spec = FlightSpec(0, style, altitude, formation, shape)
    flight = plan_flight(spec, town, CFG, DURATION_S, np.random.default_rng(3))
    _assert_clear(town, flight)
    if formation == "discipline":  # still a rigid formation at the configured speed
        d = _pair_distances(flight.positions_at(TIMES))
        assert (d.max(axis=0) - d.min(axis=0)).max() < 0.01


def _walled_town(clear: tuple[float, float, float, float] | None) -> Town:
    """A 400 m town of 80 m slabs, except for the open rectangle ``clear`` (x0, x1, y0, y1)."""
    h = EXTENT_M / 2
    x0, x1, y0, y1 = clear or (0.0, 0.0, 0.0, 0.0)
    rects = [(-h, x0, -h, h), (x1, h, -h, h), (x0, x1, -h, y0), (x0, x1, y1, h)]
    solids = tuple(
        Solid(
            schema.SEM["building"],
            "box",
            np.array([(a + b) / 2, (c + d) / 2, 40.0]),
            np.array([(b - a) / 2, (d - c) / 2, 40.0]),
            0.0,
            (0.5, 0.5, 0.5, 1.0),
        )
        for a, b, c, d in rects
        if b > a and d > c
    )
    size = 100
    ground = np.zeros((size, size), dtype=np.uint8)
    empty = np.zeros((0, 2))
    return Town(
        "downtown",
        EXTENT_M,
        EXTENT_M / size,
        ground,
        np.zeros((size, size, 3), np.uint8),
        solids,
        empty,
        (),
        (),
        (),
    )


@pytest.mark.parametrize(
    ("formation", "shape", "clear"),
    [
        ("discipline", "circle", (-20.0, 100.0, -90.0, 30.0)),  # room for a circle, no random loop
        ("dynamic", "none", (-100.0, 100.0, -60.0, 60.0)),  # room in the middle of both sectors
    ],
)
def test_without_a_clear_candidate_the_route_keeps_to_a_clear_square(formation, shape, clear):
    town = _walled_town(clear)
    cfg = SwarmConfig(num_uavs=5 if formation == "discipline" else 2)
    spec = FlightSpec(0, "downtown", ALTITUDE_M, formation, shape)
    flight = plan_flight(spec, town, cfg, DURATION_S, np.random.default_rng(0))
    _assert_clear(town, flight, cfg)
    assert np.linalg.norm(flight.velocities(1.0), axis=1).min() > 1.0  # flying, not hovering


@pytest.mark.parametrize(
    ("formation", "shape"), [("discipline", "line_abreast"), ("dynamic", "none")]
)
def test_no_room_to_keep_clear_raises(formation, shape):
    town = _walled_town(None)
    with pytest.raises(ConfigError, match="swarm.clearance_m"):
        plan_flight(
            FlightSpec(0, "downtown", ALTITUDE_M, formation, shape),
            town,
            CFG,
            DURATION_S,
            np.random.default_rng(0),
        )


# --------------------------------------------------------------------------- every shape at every size
SIZES = (3, 5, 10, 16)
DEFAULT_TOWN_CFG = TownConfig(texture_m_per_px=0.5)  # the default 480 m town


@functools.cache
def _default_town(style: str) -> Town:
    return build_town(style, DEFAULT_TOWN_CFG, np.random.default_rng(5))


def _nadir_footprint(altitude_m: float) -> tuple[float, float]:
    """Half-extents (body x, body y) of the BOTTOM camera's view of the ground ``altitude_m``
    below, from its image corners cast through the rig's intrinsics and mount."""
    bottom = next(c for c in build_rig(RigConfig()) if c.direction == "BOTTOM")
    corners = np.array(
        [[0, 0], [bottom.width, 0], [0, bottom.height], [bottom.width, bottom.height]]
    )
    rays = np.linalg.solve(bottom.intrinsic, np.c_[corners, np.ones(4)].T).T @ bottom.rotation.T
    ground = rays * (altitude_m / -rays[:, 2:3])
    return float(np.abs(ground[:, 0]).max()), float(np.abs(ground[:, 1]).max())


def _footprints_connected(offsets: np.ndarray, half: tuple[float, float]) -> bool:
    """Whether the UAVs' nadir rectangles (all with the formation's heading) overlap into one
    group: a graph search over the pairs whose rectangles intersect."""
    d = np.abs(offsets[:, None] - offsets[None])
    overlaps = (d[..., 0] < 2 * half[0]) & (d[..., 1] < 2 * half[1])
    reached, frontier = {0}, [0]
    while frontier:
        new = {int(j) for j in np.flatnonzero(overlaps[frontier].any(axis=0))} - reached
        reached |= new
        frontier = sorted(new)
    return len(reached) == len(offsets)


@pytest.mark.parametrize("num_uavs", SIZES)
@pytest.mark.parametrize("shape", schema.FORMATION_SHAPES)
def test_every_shape_holds_every_size(shape, num_uavs):
    """At the default spacing, over the default town at 40 m: neighbours exactly one spacing
    apart and no pair closer, nadir footprints overlapping into one group, clear of the
    solids and inside the town, for the whole flight."""
    cfg = SwarmConfig(num_uavs=num_uavs)
    town = _default_town("downtown")
    spec = FlightSpec(0, "downtown", ALTITUDE_M, "discipline", shape)
    flight = plan_flight(spec, town, cfg, DURATION_S, np.random.default_rng(2))
    positions = flight.positions_at(np.arange(0.0, DURATION_S, 0.25))
    gaps = np.linalg.norm(positions[:, :, None] - positions[:, None], axis=-1)
    gaps[:, np.arange(num_uavs), np.arange(num_uavs)] = np.inf
    np.testing.assert_allclose(gaps.min(axis=2), cfg.spacing_m, atol=0.01)
    assert _footprints_connected(flight.offsets, _nadir_footprint(ALTITUDE_M))
    _assert_clear(town, flight, cfg)
    assert np.abs(positions[..., :2]).max() <= DEFAULT_TOWN_CFG.extent_m / 2


@pytest.mark.parametrize("num_uavs", SIZES)
def test_dynamic_flights_keep_separation_at_every_size(num_uavs):
    cfg = SwarmConfig(num_uavs=num_uavs)
    town = _default_town("downtown")
    spec = FlightSpec(0, "downtown", ALTITUDE_M, "dynamic", "none")
    flight = plan_flight(spec, town, cfg, DURATION_S, np.random.default_rng(2))
    dense = flight.positions_at(np.arange(0.0, DURATION_S, 0.05))
    assert _pair_distances(dense).min() >= cfg.min_separation_m
    _assert_clear(town, flight, cfg)


@pytest.mark.slow
@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_sixteen_uavs_fly_every_shape_over_every_default_town(style):
    """N = 16 at the default spacing and altitudes, every shape and the dynamic flight: planned
    over the default town of each style, clear of its solids."""
    cfg = SwarmConfig(num_uavs=16)
    town = _default_town(style)
    for altitude in (40.0, 60.0, 80.0):
        for formation, shape in FLIGHTS:
            spec = FlightSpec(0, style, altitude, formation, shape)
            flight = plan_flight(spec, town, cfg, DURATION_S, np.random.default_rng(4))
            _assert_clear(town, flight, cfg)
