"""UAV swarm flights over the town: their poses over time and their planning (pure numpy + rng).

Formation shapes live in :mod:`generator.scene.formations`, the closed B-spline routes and motion
along them in :mod:`generator.scene.routes`, the clearance rule in :mod:`generator.scene.clearance`.

- Discipline: one route carries a rigid formation; its yaw follows the route tangent, every UAV keeps
  its offset in the formation frame, so pairwise distances never change.
- Dynamic: every UAV flies its own route at its own, slowly varying speed, in a sector of the town
  that may overlap its neighbours'. Routes are redrawn with shrinking overlap until a dense time check
  proves the minimum separation; the last try uses disjoint sectors, which proves it by construction.

Clearance: no solid of the town within ``clearance_m`` (horizontally) of a UAV reaches above
``altitude - clearance_m``. Routes are checked against the town's obstacle raster at samples at most
1 m of flight apart (so the check holds between them); a discipline flight takes the first clear
one of 64 random reference loops, and when none is clear (or a dynamic UAV's loop is not) the loop
moves into the largest square that is clear by construction.

Attitude jitter (roll/pitch, a few low-frequency sinusoids) changes orientations, never positions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.config import FlightSpec, SwarmConfig
from coperception_uavs.core.errors import ConfigError
from generator.scene.clearance import MIN_ROOM_M, Clearance, ObstacleMap
from generator.scene.formations import FORMATION_SHAPES, largest_swarm, reach_m
from generator.scene.routes import Motion, Route, planar_states

# --------------------------------------------------------------------------- the flight


@dataclass(frozen=True, eq=False)
class SwarmFlight:
    """Poses of the swarm over one flight, for any t in [0, duration_s] (and a little beyond).

    Discipline: ``motions`` holds the formation's reference route and ``offsets`` <float: N, 2> the
    formation; dynamic: one motion per UAV and zero offsets.
    """

    formation: str  # "discipline" | "dynamic"
    shape: str  # a FORMATION_SHAPES key, "none" for dynamic flights
    altitude_m: float
    num_uavs: int
    duration_s: float
    motions: tuple[Motion, ...]
    offsets: np.ndarray  # <float: N, 2>
    jitter: Jitter

    def _planar(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return planar_states(self.formation, self.motions, self.offsets, times)

    def positions_at(self, times: np.ndarray) -> np.ndarray:
        """UAV positions <float: T, N, 3> at many times <float: T> at once (dense checks, plots)."""
        xy, _, _ = self._planar(np.asarray(times, dtype=float).reshape(-1))
        return np.concatenate([xy, np.full((*xy.shape[:2], 1), self.altitude_m)], axis=-1)

    def poses(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """UAV body→global poses: positions <float: N, 3>, quaternions <float: N, 4> [w, x, y, z]."""
        xy, yaw, _ = (x[0] for x in self._planar(np.array([float(t)])))
        positions = np.concatenate([xy, np.full((self.num_uavs, 1), self.altitude_m)], axis=1)
        roll, pitch = self.jitter.roll_pitch(t).T
        zeros = np.zeros(self.num_uavs)
        q_yaw = np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], axis=1)
        q_pitch = np.stack([np.cos(pitch / 2), zeros, np.sin(pitch / 2), zeros], axis=1)
        q_roll = np.stack([np.cos(roll / 2), np.sin(roll / 2), zeros, zeros], axis=1)
        q = geometry.quat_multiply(geometry.quat_multiply(q_yaw, q_pitch), q_roll)
        return positions, geometry.quat_normalize(q)

    def velocities(self, t: float) -> np.ndarray:
        """UAV velocities <float: N, 3> in the global frame (m/s; z = 0, altitude is constant)."""
        velocity = self._planar(np.array([float(t)]))[2][0]
        return np.concatenate([velocity, np.zeros((self.num_uavs, 1))], axis=1)


@dataclass(frozen=True, eq=False)
class Jitter:
    """Roll and pitch (radians) of each UAV: sums of sinusoids. Arrays <float: N, 2, H>."""

    amplitude: np.ndarray
    rad_s: np.ndarray
    phase: np.ndarray

    def roll_pitch(self, t: float) -> np.ndarray:
        """<float: N, 2> roll and pitch at time ``t``."""
        return (self.amplitude * np.sin(self.rad_s * t + self.phase)).sum(axis=-1)


# --------------------------------------------------------------------------- planning

_CONTROL_POINTS = 8
_MIN_CELL_M = 5.0  # smallest free width of a dynamic UAV's sector beyond the separation gap
_DYNAMIC_TRIES = 8
_CANDIDATES = 64  # random reference loops a discipline flight tries before its clear square
_SECTOR_OVERLAP = 0.5  # first try: sectors grow by this fraction of their size on every side
_SEPARATION_SLACK_M = 0.5  # margin of the dense check that makes it a proof between samples
_JITTER_HARMONICS = 3
_JITTER_HZ = (0.05, 0.3)


def plan_flight(
    spec: FlightSpec,
    town: ObstacleMap,
    cfg: SwarmConfig,
    duration_s: float,
    rng: np.random.Generator,
) -> SwarmFlight:
    """The swarm's flight over ``town`` (uses ``town.extent_m``) for ``duration_s`` seconds.

    The UAVs stay inside ``[-extent/2, extent/2]²`` with a margin of about the altitude where the
    town allows it, so the cameras mostly see the town, and keep clear of the town's solids: no
    solid within ``cfg.clearance_m`` horizontally reaches above ``altitude - cfg.clearance_m``
    (a town with no ``solids`` has no obstacles). Raises ``ConfigError`` if the swarm cannot fit.
    """
    if spec.formation not in schema.FORMATIONS:
        raise ValueError(
            f"unknown formation {spec.formation!r}; allowed: {', '.join(schema.FORMATIONS)}"
        )
    half = float(town.extent_m) / 2.0
    clearance = Clearance(town, float(spec.altitude_m), cfg.clearance_m)
    if spec.formation == "discipline":
        if spec.shape not in FORMATION_SHAPES:
            raise ValueError(
                f"unknown shape {spec.shape!r}; allowed: {', '.join(FORMATION_SHAPES)}"
            )
        offsets = FORMATION_SHAPES[spec.shape](cfg.num_uavs, cfg.spacing_m)
        radius = reach_m(offsets)
        if half < radius + MIN_ROOM_M:
            raise _formation_error(spec.shape, cfg, radius, half)
        box = _roaming_box(half, radius + MIN_ROOM_M, radius, spec.altitude_m)
        motions = (_reference_motion(rng, cfg.speed_mps, box, offsets, clearance, duration_s),)
        shape = spec.shape
    else:
        grid = _sector_grid(cfg.num_uavs)
        needed = max(grid) * (cfg.min_separation_m + _MIN_CELL_M) / 2.0
        if half < needed:
            raise ConfigError(
                "swarm.min_separation_m",
                f"the swarm needs a town of at least {2 * needed:.0f} m, got {2 * half:.0f} m",
            )
        box = _roaming_box(half, needed, 0.0, spec.altitude_m)
        motions = _dynamic_motions(rng, cfg, box, grid, duration_s, clearance)
        offsets = np.zeros((cfg.num_uavs, 2))
        shape = "none"
    return SwarmFlight(
        formation=spec.formation,
        shape=shape,
        altitude_m=float(spec.altitude_m),
        num_uavs=cfg.num_uavs,
        duration_s=float(duration_s),
        motions=motions,
        offsets=offsets,
        jitter=_jitter(rng, cfg.num_uavs, cfg.attitude_jitter_deg),
    )


def _formation_error(shape: str, cfg: SwarmConfig, radius: float, half: float) -> ConfigError:
    """The town cannot hold this formation: say how many UAVs it can hold at that spacing."""
    fits = largest_swarm(shape, cfg.spacing_m, half - MIN_ROOM_M, cfg.num_uavs)
    return ConfigError(
        "swarm.num_uavs",
        f"a {shape} of {cfg.num_uavs} UAVs {cfg.spacing_m:g} m apart reaches {radius:.0f} m from "
        f"its centre and needs a town of at least {2 * (radius + MIN_ROOM_M):.0f} m, got "
        f"{2 * half:.0f} m: the town holds at most {fits} at that spacing "
        "(lower swarm.num_uavs or swarm.spacing_m, or raise town.extent_m)",
    )


def _roaming_box(half: float, needed: float, radius: float, margin: float) -> float:
    """Half-size of the square the routes' control points may use, inside the town's ``half``
    (at least ``needed``)."""
    return half - radius - min(margin, half - needed)


def _loop(rng: np.random.Generator, lo: np.ndarray | float, hi: np.ndarray | float) -> Route:
    """A random closed route, a gently perturbed tilted ellipse, inside the box [lo, hi] (per axis)."""
    lo, hi = np.broadcast_to(lo, 2).astype(float), np.broadcast_to(hi, 2).astype(float)
    centre = (lo + hi) / 2 + rng.uniform(-0.1, 0.1, 2) * (hi - lo) / 2
    step = 2 * np.pi / _CONTROL_POINTS
    angle = step * (np.arange(_CONTROL_POINTS) + rng.uniform(-0.15, 0.15, _CONTROL_POINTS))
    angle = angle[::-1] if rng.random() < 0.5 else angle
    radius = rng.uniform(0.85, 1.0, (_CONTROL_POINTS, 1)) * rng.uniform(0.7, 1.0, 2)
    psi = rng.uniform(0, 2 * np.pi)
    tilt = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    ring = (np.stack([np.cos(angle), np.sin(angle)], axis=1) * radius) @ tilt.T
    # Scale the ring about its centre to touch the box at most: no clipping, so no corners.
    room = np.where(ring > 0, hi - centre, centre - lo)
    scale = np.min(room / np.maximum(np.abs(ring), 1e-12))
    return Route.through(centre + scale * ring)


def _reference_motion(
    rng: np.random.Generator,
    speed_mps: float,
    box: float,
    offsets: np.ndarray,
    clearance: Clearance,
    duration_s: float,
) -> Motion:
    """The formation's reference motion: the first of ``_CANDIDATES`` random loops (the first over
    the whole roaming box ``[-box, box]²``, the others over random sub-boxes of it) that keeps every
    UAV clear, else a loop in the largest square that is clear by construction."""
    for k in range(_CANDIDATES):
        lo, hi = (np.full(2, -box), np.full(2, box)) if k == 0 else _sub_box(rng, box)
        motion = Motion(_loop(rng, lo, hi), 0.0, speed_mps)
        if clearance.keeps("discipline", (motion,), offsets, duration_s):
            return motion
    square = clearance.square(np.full(2, -box), np.full(2, box), reach_m(offsets))
    if square is None:
        raise ConfigError(
            "swarm.clearance_m",
            f"no route keeps the formation {clearance.clearance_m:g} m clear of the solids at "
            f"{clearance.ceiling + clearance.clearance_m:g} m: lower the clearance or fly higher",
        )
    return Motion(_loop(rng, *square), 0.0, speed_mps)


def _sub_box(rng: np.random.Generator, box: float) -> tuple[np.ndarray, np.ndarray]:
    """A random square inside [-box, box]² with a half-size of 25-100 % of ``box`` (>= MIN_ROOM_M)."""
    half = max(box * rng.uniform(0.25, 1.0), min(box, MIN_ROOM_M))
    centre = rng.uniform(-(box - half), box - half, 2)
    return centre - half, centre + half


def _sector_grid(num_uavs: int) -> tuple[int, int]:
    """(columns, rows) of the smallest near-square grid with at least ``num_uavs`` sectors."""
    cols = math.ceil(math.sqrt(num_uavs))
    return cols, math.ceil(num_uavs / cols)


def _dynamic_motions(
    rng: np.random.Generator,
    cfg: SwarmConfig,
    box: float,
    grid: tuple[int, int],
    duration_s: float,
    clearance: Clearance,
) -> tuple[Motion, ...]:
    """Independent routes, redrawn with shrinking sector overlap until the separation and the
    clearance hold."""
    cols, rows = grid
    cell = np.array([2 * box / cols, 2 * box / rows])
    for attempt in range(_DYNAMIC_TRIES - 1):
        grow = _SECTOR_OVERLAP * (1 - attempt / (_DYNAMIC_TRIES - 1)) * cell
        motions = _sector_motions(rng, cfg.num_uavs, cfg.speed_mps, box, grid, grow)
        if _separated(motions, cfg.min_separation_m, duration_s) and all(
            clearance.keeps("dynamic", (m,), np.zeros((1, 2)), duration_s) for m in motions
        ):
            return motions
    # Sectors shrunk by half the separation are disjoint with that gap: separated by construction;
    # a loop that is not clear moves into its sector's largest clear square.
    gap = -cfg.min_separation_m / 2
    motions = _sector_motions(
        rng, cfg.num_uavs, cfg.speed_mps, box, grid, gap, clearance, duration_s
    )
    if len(motions) < cfg.num_uavs:
        raise ConfigError(
            "swarm.clearance_m",
            f"only {len(motions)} of {cfg.num_uavs} UAVs find a sector clear of the solids at "
            f"{clearance.ceiling + clearance.clearance_m:g} m: lower the clearance or fly higher",
        )
    return motions


def _sector_motions(
    rng: np.random.Generator,
    num_uavs: int,
    speed_mps: float,
    box: float,
    grid: tuple[int, int],
    grow: np.ndarray | float,
    clearance: Clearance | None = None,
    duration_s: float = 0.0,
) -> tuple[Motion, ...]:
    """Motions on loops inside random grid sectors of [-box, box]² grown by ``grow``, one per UAV.

    With ``clearance``, a loop that is not clear over ``duration_s`` is redrawn in its sector's
    largest clear square, and a sector without one is skipped (fewer motions if too many are).
    """
    cols, rows = grid
    cell = np.array([2 * box / cols, 2 * box / rows])
    motions: list[Motion] = []
    for sector in rng.permutation(cols * rows):
        if len(motions) == num_uavs:
            break
        corner = -box + cell * np.array([sector % cols, sector // cols])
        lo = np.maximum(corner - grow, -box)
        hi = np.minimum(corner + cell + grow, box)
        motion = _dynamic_motion(rng, _loop(rng, lo, hi), speed_mps)
        if clearance is not None and not clearance.keeps(
            "dynamic", (motion,), np.zeros((1, 2)), duration_s
        ):
            square = clearance.square(lo, hi, 0.0)
            if square is None:
                continue
            motion = _dynamic_motion(rng, _loop(rng, *square), speed_mps)
        motions.append(motion)
    return tuple(motions)


def _dynamic_motion(rng: np.random.Generator, route: Route, speed_mps: float) -> Motion:
    """Start somewhere on ``route``; mean speed ±25 % of ``speed_mps``, surging ±20 % with a 20-60 s period."""
    speed = speed_mps * rng.uniform(0.75, 1.25)
    rad_s = 2 * np.pi / rng.uniform(20.0, 60.0)
    return Motion(
        route,
        rng.uniform(0, route.length),
        speed,
        0.2 * speed / rad_s,
        rad_s,
        rng.uniform(0, 2 * np.pi),
    )


def _separated(motions: tuple[Motion, ...], min_separation_m: float, duration_s: float) -> bool:
    """Whether all pairs keep ``min_separation_m`` over [0, duration_s + 1 s].

    Samples are close enough that no pair can close by more than the slack between two of them.
    """
    max_speed = max(m.speed_mps + m.surge_m * m.surge_rad_s for m in motions)
    dt = _SEPARATION_SLACK_M / max_speed
    t = np.arange(0.0, duration_s + 1.0 + dt, dt)
    xy = np.stack([m.state(t)[0] for m in motions], axis=1)  # [T, N, 2]
    gaps = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
    gaps[:, np.arange(len(motions)), np.arange(len(motions))] = np.inf
    return bool(gaps.min() >= min_separation_m + _SEPARATION_SLACK_M)


def _jitter(rng: np.random.Generator, num_uavs: int, amplitude_deg: float) -> Jitter:
    """Smooth roll/pitch wobble whose peak never exceeds ``amplitude_deg``."""
    shape = (num_uavs, 2, _JITTER_HARMONICS)
    weights = rng.uniform(0.5, 1.0, shape)
    amplitude = np.radians(amplitude_deg) * weights / weights.sum(axis=-1, keepdims=True)
    rad_s = 2 * np.pi * rng.uniform(*_JITTER_HZ, shape)
    return Jitter(amplitude, rad_s, rng.uniform(0, 2 * np.pi, shape))
