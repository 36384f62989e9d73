"""Traffic that moves, in every town style at the defaults (simulation only, no rendering):
moving vehicles are at least half of all, at most 35 % of the driving ones are stopped at any
time (queues at red lights included), and no two footprints overlap (an independent
separating-axis test)."""

from __future__ import annotations

import numpy as np
import pytest

from coperception_uavs.core import config, schema
from coperception_uavs.core.config import GenerationConfig, TownConfig
from generator.scene.flight import sample_times
from generator.scene.town import Town, build_town
from generator.scene.traffic import Traffic, simulate_traffic

MIN_MOVING = 0.5  # of all vehicles
#: of the driving ones: queues at red lights are real (docs/benchmark.md, "Traffic")
MAX_STOPPED = 0.35


def _town(style: str, seed: int) -> Town:
    """A town of the default size (a coarse ground: it is drawn last, the layout is the same)."""
    rng = np.random.default_rng(config.town_seed_sequence(seed, style))
    return build_town(style, TownConfig(texture_m_per_px=0.5), rng)


def _shares(traffic: Traffic, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per time <T>: moving share of all vehicles, stopped share of the driving ones — counted
    from speeds, independently of the attributes the traffic assigns."""
    parked = np.array([v.parked for v in traffic.vehicles])
    moving, stopped = [], []
    for t in times:
        fast = traffic.state(float(t)).speed >= 0.3
        moving.append(np.mean(fast & ~parked))
        stopped.append(np.mean(~fast[~parked]))
    return np.array(moving), np.array(stopped)


def _corners(xy: np.ndarray, yaw: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Footprint corners <n, 4, 2> of boxes ``size`` <n, 3> (w, l, h)."""
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float)[None] * size[:, None, 1::-1] / 2
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x, y = local[..., 0], local[..., 1]
    rotated = np.stack([c * x - s * y, s * x + c * y], -1)
    return rotated + xy[:, None]


def _overlapping_pairs(traffic: Traffic, t: float) -> list[tuple[int, int]]:
    """Pairs of vehicles whose footprints overlap at ``t`` (edge normals of both polygons)."""
    state = traffic.state(t)
    size = np.array([v.size for v in traffic.vehicles])
    corners = _corners(state.xy, state.yaw, size)
    reach = np.hypot(size[:, 0], size[:, 1]) / 2
    dist = np.linalg.norm(state.xy[:, None] - state.xy[None], axis=-1)
    out = []
    for i, j in zip(*np.nonzero(np.triu(dist < reach[:, None] + reach[None], k=1)), strict=True):
        separated = False
        for poly in (corners[i], corners[j]):
            edges = np.roll(poly, -1, axis=0) - poly
            for normal in np.column_stack([-edges[:, 1], edges[:, 0]]):
                a, b = corners[i] @ normal, corners[j] @ normal
                separated |= a.max() < b.min() or b.max() < a.min()
        if not separated:
            out.append((int(i), int(j)))
    return out


def _check(style: str, cfg: GenerationConfig, step_s: float, seeds: tuple[int, ...]) -> None:
    _, duration = sample_times(cfg)
    times = np.arange(0.0, duration + 1e-9, step_s)
    for seed in seeds:
        traffic = simulate_traffic(
            _town(style, seed), cfg.traffic, duration, np.random.default_rng(seed)
        )
        moving, stopped = _shares(traffic, times)
        assert moving.min() >= MIN_MOVING, f"{style} seed {seed}: moving {moving.min():.0%}"
        assert stopped.max() <= MAX_STOPPED, f"{style} seed {seed}: stopped {stopped.max():.0%}"
        for t in times[::4]:
            assert not _overlapping_pairs(traffic, float(t)), f"{style} seed {seed} t={t}"


@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_traffic_moves_over_a_default_flight(style: str) -> None:
    _check(style, config.from_dict({}), 0.1, (1,))


@pytest.mark.slow
@pytest.mark.parametrize("style", schema.TOWN_STYLES)
def test_traffic_moves_over_a_paper_length_flight(style: str) -> None:
    """The default town and traffic over a flight as long as `paper`'s (144 s)."""
    _check(style, config.preset("paper"), 1.0, (1, 2, 3))
