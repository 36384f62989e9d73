"""One flight's scene: the per-process town cache and preparing the next flight on a thread."""

from __future__ import annotations

import os
import sys
import threading

import numpy as np
import pytest

from coperception_uavs.core import config, threads
from generator.scene import flight

OVERRIDES = (
    "town.extent_m=200",
    "town.texture_m_per_px=0.5",
    "dataset.samples_per_flight=2",
    "dataset.towns=[suburb,downtown]",
    "dataset.max_flights=3",
)


@pytest.fixture(scope="module")
def cfg() -> config.GenerationConfig:
    return config.resolve("tiny", overrides=OVERRIDES)


def _same(a: flight.FlightScene, b: flight.FlightScene) -> None:
    assert a.spec == b.spec and a.times_s == b.times_s and a.town.style == b.town.style
    assert a.traffic.vehicles == b.traffic.vehicles
    np.testing.assert_array_equal(a.traffic.xy, b.traffic.xy)
    np.testing.assert_array_equal(a.traffic.yaw, b.traffic.yaw)
    for t in a.times_s:
        for x, y in zip(a.swarm.poses(t), b.swarm.poses(t), strict=True):
            np.testing.assert_array_equal(x, y)


def test_towns_are_shared_by_the_flights_of_a_style(cfg: config.GenerationConfig) -> None:
    flight.forget_towns()
    suburb = flight.town_for(cfg, 5, "suburb")
    assert flight.town_for(cfg, 5, "suburb") is suburb
    assert flight.town_for(cfg, 6, "suburb") is not suburb  # another seed, another town


def test_prefetching_prepares_the_next_flight_on_a_thread(
    cfg: config.GenerationConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = config.flight_plan(cfg)
    assert [s.town for s in plan] == ["suburb", "suburb", "downtown"]
    plain = [flight.prepare_flight(cfg, 3, spec) for spec in plan]
    names: dict[int, str] = {}
    nice: dict[int, int] = {}
    prepare = flight._prepare

    def recording(cfg_, seed, spec):
        names[spec.index] = threading.current_thread().name
        nice[spec.index] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        return prepare(cfg_, seed, spec)

    monkeypatch.setattr(flight, "_prepare", recording)
    with flight.prefetching(cfg, 3, plan):
        fetched = [flight.prepare_flight(cfg, 3, spec) for spec in plan]
    for a, b in zip(plain, fetched, strict=True):
        _same(a, b)
    assert names[0] == threading.current_thread().name
    assert names[1].startswith("cpuav-prefetch") and names[2].startswith("cpuav-prefetch")
    if sys.platform.startswith("linux"):  # the helper yields the cores to the renderer
        assert nice[1] == nice[2] == threads.HELPER_NICE != nice[0]


def test_prefetching_serves_only_its_run(
    cfg: config.GenerationConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = config.flight_plan(cfg)
    calls: list[int] = []
    prepare = flight._prepare
    monkeypatch.setattr(
        flight, "_prepare", lambda c, s, spec: calls.append(s) or prepare(c, s, spec)
    )
    with flight.prefetching(cfg, 3, plan):
        other = flight.prepare_flight(cfg, 4, plan[0])  # another seed: prepared here, now
        with pytest.raises(RuntimeError, match="nest"), flight.prefetching(cfg, 3, plan):
            pass
    assert calls == [4] and other.spec == plan[0]
    assert flight._PREFETCH is None
