"""Swarm flights: formation registry, rigid discipline flights, separated dynamic flights."""

from __future__ import annotations

import functools
import pickle
from types import SimpleNamespace

import numpy as np
import pytest

from coperception_uavs import geometry, schema
from coperception_uavs.config import FlightSpec, SwarmConfig
from coperception_uavs.errors import ConfigError
from generator.swarm import FORMATION_SHAPES, SwarmFlight, plan_flight

EXTENT_M = 400.0
ALTITUDE_M = 40.0
DURATION_S = 60.0
TOWN = SimpleNamespace(extent_m=EXTENT_M, nodes=np.zeros((1, 2)))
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
@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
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


def test_swarm_too_big_for_town():
    big = SwarmConfig(num_uavs=16, spacing_m=60.0)
    with pytest.raises(ConfigError, match="swarm.spacing_m"):
        _flight("discipline", "line_abreast", cfg=big)
