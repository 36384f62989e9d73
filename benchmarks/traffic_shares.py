"""Traffic on the held-out check, per town style, without rendering: vehicles per town, boxes
in view per image, moving / stopped / parked shares, footprint overlaps, vehicles off the road
network, and the simulation's time per flight.

    python benchmarks/traffic_shares.py [--preset paper] [--seed 4242] [--set k=v ...]
    python benchmarks/traffic_shares.py --crosscheck DATAROOT

The first form takes, per (town, altitude) cell of the preset's flight plan, its first
discipline and its first dynamic flight, and measures at every sample time (boxes in view,
shares of the annotated boxes) and every second (stopped share of the driving vehicles, overlap
pairs at BEV IoU > 0.05, driving vehicles whose centre is off the carriageway, and those with
a corner over a curb), and the simulation's time per flight (run again, road network cached). Boxes in view per image are estimated by
frustum projection with the rig's intrinsics (``generator.scene.coverage``, devkit's
``BoxVisibility.ANY`` rule; annotated = in view and in line of sight of some camera within
``annotation.range_m``). Towns are built with a coarse ground texture (drawn last: the layout
is the same).

The second form checks that estimate on a rendered dataset: per image, the boxes
nuscenes-devkit's ``get_sample_data(..., box_vis_level=BoxVisibility.ANY)`` returns against the
estimate for the same flight and time (the dataset's generation.json gives config and seed).
Measurement only (no asserts): prints Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon

from coperception_uavs.core import config, geometry, schema
from coperception_uavs.core.config import FlightSpec, GenerationConfig
from coperception_uavs.core.tokens import make_token
from generator.scene.coverage import boxes_in_view
from generator.scene.flight import FlightScene, prepare_flight
from generator.scene.town import Town
from generator.scene.traffic import Traffic, simulate_traffic

#: The carriageway's classes, curb-parking strips included: the curb is at the strip's outer
#: edge (``ground.Road.carriage_hw``), so a corner over a strip is not over a curb.
_ON_ROAD = (schema.SEM["roadway"], schema.SEM["lane_marking"], schema.SEM["parking"])


def held_out_flights(cfg: GenerationConfig) -> list[FlightSpec]:
    """The first discipline and the first dynamic flight of each (town, altitude) cell."""
    picked: dict[tuple[str, float, str], FlightSpec] = {}
    for spec in config.flight_plan(cfg):
        picked.setdefault((spec.town, spec.altitude_m, spec.formation), spec)
    return list(picked.values())


def footprints(traffic: Traffic, t: float) -> np.ndarray:
    """Footprint corners <float: V, 4, 2> of every vehicle at ``t``."""
    state = traffic.state(t)
    return np.array(
        [
            geometry.bev_box_polygon(xy, v.size[1], v.size[0], yaw)
            for v, xy, yaw in zip(traffic.vehicles, state.xy, state.yaw, strict=True)
        ]
    ).reshape(-1, 4, 2)


def overlap_pairs(corners: np.ndarray, min_iou: float = 0.05) -> int:
    """Pairs of footprints <V, 4, 2> whose BEV IoU exceeds ``min_iou`` (shapely polygons)."""
    centre = corners.mean(axis=1)
    radius = np.linalg.norm(corners - centre[:, None], axis=-1).max(axis=1)
    dist = np.linalg.norm(centre[:, None] - centre[None], axis=-1)
    count = 0
    for i, j in zip(*np.nonzero(np.triu(dist < radius[:, None] + radius[None], k=1)), strict=True):
        a, b = Polygon(corners[i]), Polygon(corners[j])
        inter = a.intersection(b).area
        count += inter / (a.area + b.area - inter) > min_iou
    return int(count)


def off_road(town: Town, corners: np.ndarray, driving: np.ndarray) -> tuple[int, int]:
    """Driving vehicles whose footprint centre is off the carriageway, and those with only a
    corner of it beyond the carriageway (over a curb at a turn)."""
    points = np.concatenate([corners, corners.mean(axis=1, keepdims=True)], axis=1)
    on = np.isin(town.ground_class_at(points.reshape(-1, 2)), _ON_ROAD).reshape(points.shape[:2])
    centre_off = driving & ~on[:, -1]
    return int(centre_off.sum()), int(np.sum(driving & ~centre_off & ~on.all(axis=1)))


def flight_figures(cfg: GenerationConfig, scene: FlightScene) -> dict[str, list[float]]:
    """Per-sample and per-second figures of one flight (lists, pooled later per style)."""
    traffic, out = scene.traffic, defaultdict(list)
    parked = np.array([v.parked for v in traffic.vehicles], dtype=bool)
    for t in scene.times_s:
        positions, quaternions = scene.swarm.poses(t)
        per_image, seen = boxes_in_view(
            scene.town, traffic, t, positions, quaternions, scene.rig, cfg.annotation.range_m
        )
        attribute = np.array(traffic.state(t).attribute)[seen]
        out["in_view"] += per_image.tolist()
        out["annotated"].append(int(seen.sum()))
        for name in ("moving", "stopped", "parked"):
            out[name].append(int(np.sum(attribute == f"vehicle.{name}")))
    for t in np.arange(0.0, traffic.duration_s + 1e-9, 1.0):
        corners = footprints(traffic, float(t))
        stopped = np.array(traffic.state(float(t)).attribute) == "vehicle.stopped"
        out["stopped_of_driving"].append(float(stopped[~parked].mean()) if (~parked).any() else 0)
        out["overlaps"].append(overlap_pairs(corners))
        centre_off, corner_off = off_road(scene.town, corners, ~parked)
        out["off_road"].append(centre_off)
        out["corner_off_road"].append(corner_off)
    out["vehicles"].append(len(traffic.vehicles))
    out["parked_vehicles"].append(int(parked.sum()))
    return out


def held_out_check(cfg: GenerationConfig, seed: int) -> None:
    """Prints the held-out table (per style, pooled over its flights) and boxes in view per
    style and altitude."""
    pooled: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    by_altitude: dict[tuple[str, float], list[float]] = defaultdict(list)
    for spec in held_out_flights(cfg):
        scene = prepare_flight(cfg, seed, spec)
        figures = flight_figures(cfg, scene)
        start = time.perf_counter()  # again, network cached: the simulation alone
        simulate_traffic(
            scene.town, cfg.traffic, scene.traffic.duration_s, np.random.default_rng(0)
        )
        figures["seconds"] = [time.perf_counter() - start]
        for key, values in figures.items():
            pooled[spec.town][key] += values
        by_altitude[(spec.town, spec.altitude_m)] += figures["in_view"]
    print(f"## Held-out traffic (seed {seed}, {cfg.town.extent_m:.0f} m towns)\n")
    print(
        "| style | vehicles (parked) | boxes in view / image | annotated / sample | moving % "
        "| stopped % | parked % | stopped of driving: mean / max % | overlap pairs "
        "| off-road | corner over a curb | simulation s |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for style, f in pooled.items():
        boxes = np.sum(f["annotated"])
        share = [100 * np.sum(f[k]) / max(boxes, 1) for k in ("moving", "stopped", "parked")]
        print(
            f"| {style} | {np.mean(f['vehicles']):.0f} ({np.mean(f['parked_vehicles']):.0f}) "
            f"| {np.mean(f['in_view']):.1f} | {np.mean(f['annotated']):.0f} | {share[0]:.0f} "
            f"| {share[1]:.0f} | {share[2]:.0f} | {100 * np.mean(f['stopped_of_driving']):.0f} "
            f"/ {100 * np.max(f['stopped_of_driving']):.0f} | {int(np.sum(f['overlaps']))} "
            f"| {int(np.sum(f['off_road']))} | {int(np.sum(f['corner_off_road']))} "
            f"| {np.mean(f['seconds']):.2f} |"
        )
    print("\n| style | " + " | ".join(f"{a:.0f} m" for a in cfg.dataset.altitudes_m) + " |")
    print("|---|" + "---:|" * len(cfg.dataset.altitudes_m))
    for style in pooled:
        cells = [np.mean(by_altitude[(style, a)]) for a in cfg.dataset.altitudes_m]
        print(f"| {style} | " + " | ".join(f"{c:.1f}" for c in cells) + " |")


def crosscheck(dataroot: Path) -> None:
    """Prints devkit's boxes in view per image against the estimate, per flight."""
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.geometry_utils import BoxVisibility

    version = next(p.parent.name for p in dataroot.glob("*/generation.json"))
    generation = json.loads((dataroot / version / "generation.json").read_text())
    cfg, seed = config.from_dict(generation["config"]), int(generation["seed"])
    nusc = NuScenes(version=version, dataroot=str(dataroot), verbose=False)
    channels = [
        schema.channel_name(d, k) for k in range(cfg.swarm.num_uavs) for d in schema.DIRECTIONS
    ]
    print(
        "| flight | town | altitude m | images | devkit ANY / image | estimate / image "
        "| mean abs. difference | written boxes / sample | moving % of them |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for spec in config.flight_plan(cfg):
        scene = prepare_flight(cfg, seed, spec)
        real, est = [], []
        for index, t in enumerate(scene.times_s):
            positions, quaternions = scene.swarm.poses(t)
            per_image, _ = boxes_in_view(
                scene.town,
                scene.traffic,
                t,
                positions,
                quaternions,
                scene.rig,
                cfg.annotation.range_m,
            )
            for channel, estimate in zip(channels, per_image, strict=True):
                token = make_token(seed, "sample_data", spec.index, index, channel)
                _, boxes, _ = nusc.get_sample_data(token, box_vis_level=BoxVisibility.ANY)
                real.append(len(boxes)), est.append(int(estimate))
        real_a, est_a = np.array(real), np.array(est)
        written = _written_attributes(nusc, seed, spec.index, len(scene.times_s))
        print(
            f"| {spec.index} | {spec.town} | {spec.altitude_m:.0f} | {len(real)} "
            f"| {real_a.mean():.1f} | {est_a.mean():.1f} "
            f"| {np.abs(real_a - est_a).mean():.1f} | {len(written) / len(scene.times_s):.0f} "
            f"| {100 * np.mean(np.array(written) == 'vehicle.moving'):.0f} |"
        )


def _written_attributes(nusc: object, seed: int, flight: int, samples: int) -> list[str]:
    """Attribute names of every sample_annotation written for a flight's samples."""
    out = []
    for index in range(samples):
        sample = nusc.get("sample", make_token(seed, "sample", flight, index))
        for token in sample["anns"]:
            ann = nusc.get("sample_annotation", token)
            out += [nusc.get("attribute", a)["name"] for a in ann["attribute_tokens"]]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--seed", type=int, default=4242)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--crosscheck", type=Path, help="a rendered DATAROOT to compare with")
    args = parser.parse_args()
    if args.crosscheck is not None:
        crosscheck(args.crosscheck)
        return
    overrides = ["town.texture_m_per_px=0.5", *args.overrides]
    held_out_check(config.resolve(args.preset, overrides=overrides), args.seed)


if __name__ == "__main__":
    main()
