"""Traffic: spawning, car following without overlaps, parked vehicles, interpolation, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from coperception_uavs.core import schema
from coperception_uavs.core.config import TownConfig, TrafficConfig
from generator.scene.town import Town, build_town
from generator.scene.traffic import Traffic, simulate_traffic

DURATION_S = 30.0


@pytest.fixture(scope="module")
def town() -> Town:
    return build_town(
        "downtown", TownConfig(extent_m=400.0, texture_m_per_px=0.2), np.random.default_rng(11)
    )


@pytest.fixture(scope="module")
def traffic(town: Town) -> Traffic:
    return simulate_traffic(town, TrafficConfig(), DURATION_S, np.random.default_rng(5))


def _corners(xy: np.ndarray, yaw: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Footprint corners <n, 4, 2>."""
    local = (
        np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)[None]
        * np.stack([length, width], -1)[:, None]
        / 2
    )
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return (
        np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1]], -1)
        + xy[:, None]
    )


def _polygons_overlap(p: np.ndarray, q: np.ndarray) -> bool:
    """Separating-axis test of two convex polygons <4, 2> using their edge normals."""
    for poly in (p, q):
        edges = np.roll(poly, -1, axis=0) - poly
        for nx, ny in np.column_stack([-edges[:, 1], edges[:, 0]]):
            a, b = p @ (nx, ny), q @ (nx, ny)
            if a.max() < b.min() or b.max() < a.min():
                return False
    return True


def _sizes(traffic: Traffic) -> tuple[np.ndarray, np.ndarray]:
    size = np.array([v.size for v in traffic.vehicles])
    return size[:, 1], size[:, 0]


def test_vehicles_are_well_formed(town: Town, traffic: Traffic) -> None:
    vehicles = traffic.vehicles
    assert [v.instance for v in vehicles] == list(range(1, len(vehicles) + 1))
    lane_km = sum(lane.length for lane in town.lanes) / 1000.0
    driving = [v for v in vehicles if not v.parked]
    assert len(driving) >= 0.8 * TrafficConfig().vehicles_per_km_lane * lane_km
    assert any(v.parked for v in vehicles)
    for v in vehicles:
        vt = schema.VEHICLE_TYPES[v.type]
        assert v.category == vt.category
        assert np.all(np.abs(np.array(v.size) / vt.size - 1) <= vt.size_jitter + 1e-9)
        assert len(v.rgba) == 4 and all(0 <= c <= 1 for c in v.rgba)


def test_no_two_vehicles_overlap(traffic: Traffic) -> None:
    length, width = _sizes(traffic)
    for t in np.linspace(0.0, DURATION_S, 40) + np.linspace(0.0, 0.09, 40):
        state = traffic.state(min(t, DURATION_S))
        corners = _corners(state.xy, state.yaw, length, width)
        reach = np.hypot(length, width) / 2
        dist = np.linalg.norm(state.xy[:, None] - state.xy[None], axis=-1)
        for i, j in zip(
            *np.nonzero(np.triu(dist < reach[:, None] + reach[None], k=1)), strict=True
        ):
            assert not _polygons_overlap(corners[i], corners[j]), (
                f"vehicles {i} and {j} overlap at t={t:.2f}"
            )


def test_driving_vehicles_stay_on_the_carriageway(town: Town, traffic: Traffic) -> None:
    driving = np.array([not v.parked for v in traffic.vehicles])
    allowed = [schema.SEM[n] for n in ("roadway", "lane_marking", "parking")]
    e, res = town.extent_m, town.m_per_px
    for t in np.linspace(0.0, DURATION_S, 12):
        xy = traffic.state(t).xy[driving]
        rows, cols = ((e / 2 - xy[:, 1]) / res).astype(int), ((xy[:, 0] + e / 2) / res).astype(int)
        assert np.all(np.isin(town.ground_classes[rows, cols], allowed))


def test_parked_vehicles_do_not_move(traffic: Traffic) -> None:
    parked = np.array([v.parked for v in traffic.vehicles])
    a, b = traffic.state(0.0), traffic.state(DURATION_S * 0.77)
    np.testing.assert_array_equal(a.xy[parked], b.xy[parked])
    np.testing.assert_array_equal(a.yaw[parked], b.yaw[parked])
    assert np.all(b.speed[parked] == 0)
    assert all(att == "vehicle.parked" for att, p in zip(b.attribute, parked, strict=True) if p)


def test_velocity_is_the_derivative_of_position(traffic: Traffic) -> None:
    rng = np.random.default_rng(0)
    h = 1e-4
    for t in rng.uniform(h, DURATION_S - h, 10):
        fd = (traffic.state(t + h).xy - traffic.state(t - h).xy) / (2 * h)
        state = traffic.state(t)
        np.testing.assert_allclose(state.velocity[:, :2], fd, atol=1e-5)
        assert np.all(state.velocity[:, 2] == 0)


def test_attributes_follow_speed_and_traffic_flows(traffic: Traffic) -> None:
    parked = np.array([v.parked for v in traffic.vehicles])
    for t in (0.0, DURATION_S / 2, DURATION_S):
        state = traffic.state(t)
        for att, sp, p in zip(state.attribute, state.speed, parked, strict=True):
            assert att == (
                "vehicle.parked" if p else "vehicle.stopped" if sp < 0.3 else "vehicle.moving"
            )
        moving = np.mean(
            [a == "vehicle.moving" for a, p in zip(state.attribute, parked, strict=True) if not p]
        )
        assert moving > 0.4
        assert np.all(state.speed[~parked] <= TrafficConfig().speed_mps[1] + 0.5)


def test_state_helpers(traffic: Traffic) -> None:
    state = traffic.state(DURATION_S)
    centers = state.centers(traffic.vehicles)
    np.testing.assert_allclose(centers[:, 2], [v.size[2] / 2 for v in traffic.vehicles])
    np.testing.assert_allclose(centers[:, :2], state.xy)
    q = state.quaternions()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    np.testing.assert_allclose(2 * np.arctan2(q[:, 3], q[:, 0]), state.yaw, atol=1e-9)
    with pytest.raises(ValueError):
        traffic.state(DURATION_S + 1.0)


def test_same_seed_same_traffic(town: Town) -> None:
    a, b = (
        simulate_traffic(town, TrafficConfig(), 5.0, np.random.default_rng(9)) for _ in range(2)
    )
    assert a.vehicles == b.vehicles
    np.testing.assert_array_equal(a.xy, b.xy)
    c = simulate_traffic(town, TrafficConfig(), 5.0, np.random.default_rng(10))
    assert a.xy.shape != c.xy.shape or not np.array_equal(a.xy, c.xy)


def test_empty_and_parked_only_traffic(town: Town) -> None:
    cfg = TrafficConfig(vehicles_per_km_lane=0.0)
    traffic = simulate_traffic(town, cfg, 2.0, np.random.default_rng(1))
    assert all(v.parked for v in traffic.vehicles)
    assert traffic.state(1.0).xy.shape == (len(traffic.vehicles), 2)
