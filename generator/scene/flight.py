"""One flight's scene: its town, traffic, swarm and rig, each from its own child of the seed.

Shared by the capture (``generator.run.capture``), the preview and the parent's feasibility check
before flights are dispatched to workers. Within :func:`prefetching`, preparing one flight starts
preparing the next on a background thread, so that it is ready when the current one has rendered.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import config
from coperception_uavs.core.config import FlightSpec, GenerationConfig
from coperception_uavs.core.threads import lower_priority
from generator.scene import appearance
from generator.scene.appearance import FlightLook, TownLook
from generator.scene.network import RoadNetwork
from generator.scene.rig import Camera, build_rig
from generator.scene.swarm import SwarmFlight, plan_flight
from generator.scene.town import Town, build_town
from generator.scene.traffic import Traffic, simulate_traffic


@dataclass(frozen=True)
class FlightScene:
    """The pure description of one flight: town, traffic, swarm, rig and look."""

    spec: FlightSpec
    town: Town
    traffic: Traffic
    swarm: SwarmFlight
    rig: tuple[Camera, ...]
    times_s: tuple[float, ...]
    look: FlightLook


_TOWNS: dict[tuple[object, ...], Town] = {}
_LOOKS: dict[tuple[object, ...], TownLook] = {}
_TOWNS_LOCK = threading.Lock()  # the prefetching thread builds towns too


def town_for(cfg: GenerationConfig, seed: int, style: str) -> Town:
    """The town of ``style`` for this seed (cached per process: towns are shared by flights)."""
    return _town_and_look(cfg, seed, style)[0]


def _town_and_look(cfg: GenerationConfig, seed: int, style: str) -> tuple[Town, TownLook]:
    """The town and its buildings' look, one of each cached. Child 0 of the town's seed paints
    its road wear (in build_town), child 1 draws the look; the town's own draws use neither."""
    app = cfg.appearance  # its preset and sun ranges change neither the town nor its buildings
    town_key = (seed, style, cfg.town, app.road_wear)
    look_key = (*town_key, app.facades, app.roof_furniture)
    with _TOWNS_LOCK:
        if town_key not in _TOWNS:
            _TOWNS.clear()  # one town at a time keeps worker memory flat
            _LOOKS.clear()
            rng = np.random.default_rng(config.town_seed_sequence(seed, style))
            _TOWNS[town_key] = build_town(style, cfg.town, rng, app.road_wear)
        town = _TOWNS[town_key]
        if look_key not in _LOOKS:
            _LOOKS.clear()
            look_seed = config.town_seed_sequence(seed, style).spawn(2)[1]
            _LOOKS[look_key] = appearance.town_look(town, app, np.random.default_rng(look_seed))
        return town, _LOOKS[look_key]


def forget_towns() -> None:
    """Drop the cached town and road network (a process that dispatched its flights elsewhere
    needs neither)."""
    with _TOWNS_LOCK:
        _TOWNS.clear()
        _LOOKS.clear()
        RoadNetwork.forget()


def sample_times(cfg: GenerationConfig) -> tuple[tuple[float, ...], float]:
    """Sample times of a flight (s) and the duration its traffic and swarm are planned for."""
    times = tuple(i * cfg.dataset.sample_interval_s for i in range(cfg.dataset.samples_per_flight))
    return times, max(times[-1], cfg.dataset.sample_interval_s)


def _seeds(seed: int, spec: FlightSpec) -> list[np.random.SeedSequence]:
    """(traffic, swarm, vehicle bodies, light and paint) seed sequences of a flight."""
    return config.flight_seed_sequence(seed, spec.index).spawn(4)


def plan_swarm(cfg: GenerationConfig, seed: int, spec: FlightSpec) -> SwarmFlight:
    """The flight's swarm alone (no traffic): what :func:`prepare_flight` plans for it.

    Raises ``ConfigError`` when the swarm does not fit the town (room, clearance): the cheap
    feasibility check a run makes in its own process before it dispatches flights.
    """
    _, duration = sample_times(cfg)
    _, swarm_seed, *_ = _seeds(seed, spec)
    town = town_for(cfg, seed, spec.town)
    return plan_flight(spec, town, cfg.swarm, duration, np.random.default_rng(swarm_seed))


def prepare_flight(cfg: GenerationConfig, seed: int, spec: FlightSpec) -> FlightScene:
    """Town, traffic and swarm of a flight, each from its own child of the flight's seed.

    Within :func:`prefetching`, the scene may come from the background thread, and the next
    flight's preparation starts before this returns.
    """
    prefetch = _PREFETCH
    if prefetch is None or not prefetch.serves(cfg, seed):
        return _prepare(cfg, seed, spec)
    return prefetch.take(spec)


def _prepare(cfg: GenerationConfig, seed: int, spec: FlightSpec) -> FlightScene:
    town, town_look = _town_and_look(cfg, seed, spec.town)
    traffic_seed, swarm_seed, bodies_seed, look_seed = _seeds(seed, spec)
    times, duration = sample_times(cfg)
    traffic = simulate_traffic(town, cfg.traffic, duration, np.random.default_rng(traffic_seed))
    swarm = plan_flight(spec, town, cfg.swarm, duration, np.random.default_rng(swarm_seed))
    look = appearance.flight_look(
        cfg.appearance,
        town_look,
        tuple(traffic.vehicles),
        np.random.default_rng(bodies_seed),
        np.random.default_rng(look_seed),
    )
    return FlightScene(spec, town, traffic, swarm, build_rig(cfg.rig), times, look)


class _Prefetch:
    """Prepares, on one background thread of the lowest priority, the flight that follows each
    one taken."""

    def __init__(self, cfg: GenerationConfig, seed: int, flights: Sequence[FlightSpec]) -> None:
        self._cfg, self._seed = cfg, seed
        self._after = {a.index: b for a, b in zip(flights[:-1], flights[1:], strict=True)}
        self._pool = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="cpuav-prefetch", initializer=lower_priority
        )
        self._ready: dict[int, Future[FlightScene]] = {}

    def serves(self, cfg: GenerationConfig, seed: int) -> bool:
        return seed == self._seed and cfg == self._cfg

    def take(self, spec: FlightSpec) -> FlightScene:
        """The scene of ``spec`` (prefetched, or prepared now), once the next one is under way."""
        pending = self._ready.pop(spec.index, None)
        scene = pending.result() if pending is not None else _prepare(self._cfg, self._seed, spec)
        nxt = self._after.get(spec.index)
        if nxt is not None and nxt.index not in self._ready:
            self._ready[nxt.index] = self._pool.submit(_prepare, self._cfg, self._seed, nxt)
        return scene

    def close(self) -> None:
        for pending in self._ready.values():
            pending.cancel()
        self._pool.shutdown(wait=True)
        self._ready.clear()


_PREFETCH: _Prefetch | None = None


@contextmanager
def prefetching(cfg: GenerationConfig, seed: int, flights: Sequence[FlightSpec]) -> Iterator[None]:
    """While the block runs, :func:`prepare_flight` of one of ``flights`` (in this order) starts
    preparing the next on a background thread: for a process that renders its flights one after
    another and has a core to spare while it renders. Scenes are the same either way."""
    global _PREFETCH
    if _PREFETCH is not None:
        raise RuntimeError("prefetching() does not nest")
    _PREFETCH = _Prefetch(cfg, seed, flights)
    try:
        yield
    finally:
        prefetch, _PREFETCH = _PREFETCH, None
        prefetch.close()
