"""One flight's scene: its town, traffic, swarm and rig, each from its own child of the seed.

Shared by the capture (``generator.run.capture``), the preview and the parent's feasibility check
before flights are dispatched to workers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coperception_uavs import config
from coperception_uavs.config import FlightSpec, GenerationConfig, TownConfig
from generator.scene.rig import Camera, build_rig
from generator.scene.swarm import SwarmFlight, plan_flight
from generator.scene.town import Town, build_town
from generator.scene.traffic import Traffic, simulate_traffic


@dataclass(frozen=True)
class FlightScene:
    """The pure description of one flight: town, traffic, swarm and rig."""

    spec: FlightSpec
    town: Town
    traffic: Traffic
    swarm: SwarmFlight
    rig: tuple[Camera, ...]
    times_s: tuple[float, ...]


_TOWNS: dict[tuple[int, str, TownConfig], Town] = {}


def town_for(cfg: GenerationConfig, seed: int, style: str) -> Town:
    """The town of ``style`` for this seed (cached per process: towns are shared by flights)."""
    key = (seed, style, cfg.town)
    if key not in _TOWNS:
        _TOWNS.clear()  # one town at a time keeps worker memory flat
        rng = np.random.default_rng(config.town_seed_sequence(seed, style))
        _TOWNS[key] = build_town(style, cfg.town, rng)
    return _TOWNS[key]


def forget_towns() -> None:
    """Drop the cached town (a process that dispatched its flights elsewhere needs none)."""
    _TOWNS.clear()


def sample_times(cfg: GenerationConfig) -> tuple[tuple[float, ...], float]:
    """Sample times of a flight (s) and the duration its traffic and swarm are planned for."""
    times = tuple(i * cfg.dataset.sample_interval_s for i in range(cfg.dataset.samples_per_flight))
    return times, max(times[-1], cfg.dataset.sample_interval_s)


def _seeds(seed: int, spec: FlightSpec) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """(traffic, swarm) seed sequences of a flight."""
    traffic_seed, swarm_seed = config.flight_seed_sequence(seed, spec.index).spawn(2)
    return traffic_seed, swarm_seed


def plan_swarm(cfg: GenerationConfig, seed: int, spec: FlightSpec) -> SwarmFlight:
    """The flight's swarm alone (no traffic): what :func:`prepare_flight` plans for it.

    Raises ``ConfigError`` when the swarm does not fit the town (room, clearance): the cheap
    feasibility check a run makes in its own process before it dispatches flights.
    """
    _, duration = sample_times(cfg)
    _, swarm_seed = _seeds(seed, spec)
    town = town_for(cfg, seed, spec.town)
    return plan_flight(spec, town, cfg.swarm, duration, np.random.default_rng(swarm_seed))


def prepare_flight(cfg: GenerationConfig, seed: int, spec: FlightSpec) -> FlightScene:
    """Town, traffic and swarm of a flight, each from its own child of the flight's seed."""
    town = town_for(cfg, seed, spec.town)
    traffic_seed, swarm_seed = _seeds(seed, spec)
    times, duration = sample_times(cfg)
    traffic = simulate_traffic(town, cfg.traffic, duration, np.random.default_rng(traffic_seed))
    swarm = plan_flight(spec, town, cfg.swarm, duration, np.random.default_rng(swarm_seed))
    return FlightScene(spec, town, traffic, swarm, build_rig(cfg.rig), times)
