"""Generation throughput: seconds per sample, images/s, pipeline/render-only ratio, peak RSS.

    MUJOCO_GL=egl python benchmarks/generate.py [--presets tiny small] [--workers 1]

Measurement only (no asserts): prints Markdown tables. Each generation runs as a separate
``cpuav generate`` process so that wall time and peak RSS are whole-process figures.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from coperception_uavs import config  # noqa: E402


def run_generate(preset: str, overrides: list[str], workers: int) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB of the largest process) of one ``cpuav generate`` run."""
    with tempfile.TemporaryDirectory() as tmp:
        sets = [x for o in overrides for x in ("--set", o)]
        cmd = [sys.executable, "-m", "coperception_uavs", "generate", "--preset", preset, *sets,
               "--workers", str(workers), "--out", str(Path(tmp) / "data")]  # fmt: skip
        code = (
            "import resource, subprocess, sys, time; t = time.perf_counter(); "
            "subprocess.run(sys.argv[1:], check=True, stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL); "
            "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
        )
        out = subprocess.run(
            [sys.executable, "-c", code, *cmd], check=True, capture_output=True, text=True
        )
        wall, rss_kib = out.stdout.split()
        return float(wall), float(rss_kib) / 1024


def render_only_seconds(cfg: config.GenerationConfig, seed: int = 0) -> tuple[float, int]:
    """Seconds to render the dataset's RGB, segmentation and depth of every camera of the
    first flight (world prepared beforehand, nothing annotated or written), and the image count."""
    from generator.pipeline import prepare_flight
    from generator.render import SceneRenderer
    from generator.world import build_world

    scene = prepare_flight(cfg, seed, config.flight_plan(cfg)[0])
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render
    )
    n = 0
    with SceneRenderer(world) as renderer:
        start = time.perf_counter()
        for t in scene.times_s:
            world.set_state(scene.traffic.state(t), *scene.swarm.poses(t))
            for channel in world.camera_names:
                renderer.render(channel)
                n += 1
        return time.perf_counter() - start, n


def pipeline_seconds(cfg: config.GenerationConfig, seed: int = 0) -> float:
    """Seconds of the full pipeline (prepare, render, annotate, BEV, encode, write) of flight 0."""
    from generator import pipeline

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        pipeline._prepare_root(out, cfg, seed, resume=False, shard=None)
        start = time.perf_counter()
        pipeline.capture_flight(cfg, seed, config.flight_plan(cfg)[0], out)
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["tiny", "small"])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--small-flights", type=int, default=4, help="flights of `small` to time (0 = all)"
    )
    args = parser.parse_args()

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
        print(f"| {preset} | {flights} | {samples} | {images} | {wall:.1f} | {wall / samples:.2f} | "
              f"{images / wall:.2f} | {rss:.0f} |")  # fmt: skip

    print("\n## Full pipeline / render-only, first flight, same cameras\n")
    print("| preset | samples | render-only s | pipeline s | ratio |")
    print("|---|---:|---:|---:|---:|")
    for preset in args.presets:
        cfg = config.preset(preset)
        render_s, _ = render_only_seconds(cfg)
        full_s = pipeline_seconds(cfg)
        print(
            f"| {preset} | {cfg.dataset.samples_per_flight} | {render_s:.1f} | {full_s:.1f} | {full_s / render_s:.2f} |"
        )

    print("\n## Peak RSS: 2 vs 8 flights (`tiny`, 2 samples per flight)\n")
    print("| flights | peak RSS MiB |")
    print("|---:|---:|")
    rss = {}
    for n in (2, 8):
        overrides = [
            f"dataset.max_flights={n}",
            "dataset.samples_per_flight=2",
            "dataset.altitudes_m=[40,60,80]",
        ]
        _, rss[n] = run_generate("tiny", overrides, 1)
        print(f"| {n} | {rss[n]:.0f} |")
    print(f"\nratio 8/2 flights: {rss[8] / rss[2]:.2f}")


if __name__ == "__main__":
    main()
