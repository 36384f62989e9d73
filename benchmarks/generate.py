"""Generation throughput: seconds per sample, images/s, pipeline/render-only ratio, peak RSS.

    python benchmarks/generate.py [--presets tiny small] [--workers 1]
    python benchmarks/generate.py --paper-flight [--repeats 3] [--prefetch-flights 2]

Measurement only (no asserts): prints Markdown tables. Each generation runs as a separate
``cpuav generate`` process so that wall time and peak RSS are whole-process figures.
``--paper-flight`` times the first flight of `paper` instead: its preparation step by step,
the full pipeline against its renders alone as whole flights in turn (the pipeline as it runs;
a fair ratio on an idle machine only), ``--repeats`` times, and what preparing the next flight
on a thread while one renders saves over a run of ``--prefetch-flights`` flights (1 worker).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np
from _common import pipeline_seconds, render_only_seconds, run_generate

from coperception_uavs.core import config, config_io


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["tiny", "small"])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--small-flights", type=int, default=4, help="flights of `small` to time (0 = all)"
    )
    parser.add_argument("--paper-flight", action="store_true", help="time `paper` flight 0 only")
    parser.add_argument(
        "--prefetch-flights", type=int, default=2, help="with --paper-flight (0: skip)"
    )
    parser.add_argument("--flight-preset", default="paper", help="with --paper-flight")
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="with --paper-flight: pipeline and render-only flights, in turn",
    )
    args = parser.parse_args()
    if args.paper_flight:
        paper_flight(args.flight_preset, args.prefetch_flights, args.repeats)
        return

    print(f"## Throughput ({args.workers} worker(s), {os.cpu_count()} CPUs)\n")
    print("| preset | flights | samples | images | wall s | s/sample | images/s | peak RSS MiB |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for preset in args.presets:
        overrides = (
            [f"dataset.max_flights={args.small_flights}"]
            if preset == "small" and args.small_flights
            else []
        )
        cfg = config.resolve(preset, overrides=overrides)
        flights = len(config.flight_plan(cfg))
        samples = flights * cfg.dataset.samples_per_flight
        images = samples * cfg.swarm.num_uavs * 5
        wall, rss = run_generate(preset, overrides, args.workers)
        print(
            f"| {preset} | {flights} | {samples} | {images} | {wall:.1f} | {wall / samples:.2f} | "
            f"{images / wall:.2f} | {rss:.0f} |"
        )

    print("\n## Full pipeline / render-only, first flight, same cameras\n")
    print(
        "| preset | samples | passes s | + silhouettes s | pipeline s | ratio to passes | ratio to all renders |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for preset in args.presets:
        cfg = config.preset(preset)
        passes_s, silhouettes_s, _ = render_only_seconds(cfg)
        full_s = pipeline_seconds(cfg)
        print(
            f"| {preset} | {cfg.dataset.samples_per_flight} | {passes_s:.1f} | {silhouettes_s:.1f} | {full_s:.1f} | "
            f"{full_s / passes_s:.2f} | {full_s / (passes_s + silhouettes_s):.2f} |"
        )

    print("\n## Peak RSS: 2 vs 8 flights (`tiny` downtown flights, 2 samples each, 1 worker)\n")
    print("| flights | peak RSS MiB |")
    print("|---:|---:|")
    rss = {}
    for n in (2, 8):
        overrides = [
            f"dataset.max_flights={n}",
            "dataset.samples_per_flight=2",
            "dataset.towns=[downtown]",
            "dataset.altitudes_m=[40,60,80]",
            "dataset.discipline_per_cell=3",
        ]
        _, rss[n] = run_generate("tiny", overrides, 1)
        print(f"| {n} | {rss[n]:.0f} |")
    print(f"\nratio 8/2 flights: {rss[8] / rss[2]:.2f}")


def _seconds(fn, *args):
    start = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - start


def paper_flight(preset: str, prefetch_flights: int, repeats: int) -> None:
    """Preparation, render-only and pipeline seconds of flight 0 of ``preset`` (1 worker)."""
    from generator.render.renderer import SceneRenderer
    from generator.render.world import build_world
    from generator.scene import flight
    from generator.scene.network import RoadNetwork
    from generator.scene.traffic import simulate_traffic

    cfg = config.preset(preset)
    spec = config.flight_plan(cfg)[0]
    # the flight's traffic seed, the first child of its seed sequence (generator.scene.flight)
    traffic_seed = config.flight_seed_sequence(0, spec.index).spawn(4)[0]
    _, duration = flight.sample_times(cfg)
    flight.forget_towns()
    town, t_town = _seconds(flight.town_for, cfg, 0, spec.town)
    _, t_network = _seconds(RoadNetwork.of, town)
    traffic, t_traffic = _seconds(
        simulate_traffic, town, cfg.traffic, duration, np.random.default_rng(traffic_seed)
    )
    _, t_swarm = _seconds(flight.plan_swarm, cfg, 0, spec)  # the town is cached by now
    scene = flight.prepare_flight(cfg, 0, spec)
    world, t_world = _seconds(
        build_world,
        scene.town,
        scene.traffic.vehicles,
        cfg.swarm.num_uavs,
        scene.rig,
        cfg.render,
        scene.look,
    )
    start = time.perf_counter()
    with SceneRenderer(world):
        t_renderer = time.perf_counter() - start
    print(
        f"## `{preset}` flight 0 ({cfg.dataset.samples_per_flight} samples, "
        f"{len(traffic.vehicles)} vehicles), 1 worker, {os.cpu_count()} CPUs\n"
    )
    print("| preparation step | s | cached per |")
    print("|---|---:|---|")
    for name, sec, per in (
        (
            f"town ({cfg.town.extent_m:.0f} m, {cfg.town.texture_m_per_px} m/px ground)",
            t_town,
            "town and process",
        ),
        ("road network (paths, conflict tables, swept spots)", t_network, "town and process"),
        ("traffic simulation", t_traffic, "flight (prefetched)"),
        ("swarm plan", t_swarm, "flight (prefetched)"),
        ("MuJoCo world", t_world, "flight"),
        ("renderer start (GL context, texture upload)", t_renderer, "flight"),
    ):
        print(f"| {name} | {sec:.2f} | {per} |")
    print(
        "\nWhole flights in turn (the pipeline as it runs: a sample's helper work overlaps the "
        "next sample's renders; fair on an idle machine only)\n"
    )
    print("| run | render-only s | pipeline s | ratio |")
    print("|---:|---:|---:|---:|")
    ratios, fulls, renders = [], [], []
    for run in range(1, repeats + 1):
        fulls.append(pipeline_seconds(cfg))
        passes_s, silhouettes_s, _ = render_only_seconds(cfg)
        renders.append(passes_s + silhouettes_s)
        ratios.append(fulls[-1] / renders[-1])
        print(f"| {run} | {renders[-1]:.1f} | {fulls[-1]:.1f} | {ratios[-1]:.3f} |")
    full_s, render_s = float(np.median(fulls)), float(np.median(renders))
    print(
        f"\n{len(scene.times_s) * len(world.camera_names)} images; town and network cached, as "
        f"for every flight of a town but its worker's first; median ratio "
        f"{np.median(ratios):.3f} (min {min(ratios):.3f}, max {max(ratios):.3f})"
    )
    if prefetch_flights < 2:
        return
    with_prefetch, without = _run_flights(cfg, prefetch_flights)
    hidden = (without - with_prefetch) / (prefetch_flights - 1)
    steady = (full_s - hidden) / render_s
    print(
        f"\n{prefetch_flights} flights in one process: {without:.1f} s without prefetching, "
        f"{with_prefetch:.1f} s with it ({hidden:.1f} s saved per flight after the first); "
        f"steady-state ratio (pipeline - saved) / renders = {steady:.2f}"
    )


def _run_flights(cfg: config.GenerationConfig, flights: int) -> tuple[float, float]:
    """Wall seconds of ``flights`` flights, 1 worker, with and without prefetching (the town
    already built, as in a long run)."""
    from generator.run import pipeline
    from generator.scene import flight

    cfg = config.from_dict(
        config_io.merge_dicts(config_io.to_dict(cfg), {"dataset": {"max_flights": flights}})
    )
    walls = {}
    for prefetch in (False, True):
        patch = (
            contextlib.nullcontext()
            if prefetch
            else mock.patch.object(flight, "prefetching", lambda *a: contextlib.nullcontext())
        )
        with tempfile.TemporaryDirectory() as tmp, patch:
            start = time.perf_counter()
            pipeline.generate(cfg, seed=0, out=Path(tmp) / "data", workers=1)
            walls[prefetch] = time.perf_counter() - start
    return walls[True], walls[False]


if __name__ == "__main__":
    main()
