"""Rendering throughput: milliseconds per image for each pass of the first flight of a preset.

    python benchmarks/render.py --preset tiny --repeats 5

Measurement only: prints a Markdown table (median / p90 ms per image, images per second).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from coperception_uavs import config
from generator.render.renderer import SceneRenderer
from generator.render.world import build_world
from generator.scene.flight import prepare_flight


def _time_ms(fn: Callable[[str], object], channels: list[str], repeats: int) -> np.ndarray:
    """Milliseconds per call of ``fn(channel)`` over ``repeats`` sweeps of all channels."""
    samples = []
    for _ in range(repeats):
        for channel in channels:
            start = time.perf_counter()
            fn(channel)
            samples.append(1e3 * (time.perf_counter() - start))
    return np.array(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="tiny", choices=sorted(config.PRESETS))
    parser.add_argument("--repeats", type=int, default=3, help="sweeps over all cameras per pass")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    cfg = config.preset(args.preset)
    start = time.perf_counter()
    scene = prepare_flight(cfg, args.seed, config.flight_plan(cfg)[0])
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render
    )
    world.set_state(scene.traffic.state(0.0), *scene.swarm.poses(0.0))
    build_s = time.perf_counter() - start
    channels = list(world.camera_names)
    with SceneRenderer(world) as renderer:
        for channel in channels:  # warm-up: texture upload, shader compilation, caches
            renderer.render(channel)
        passes: dict[str, Callable[[str], object]] = {
            "rgb": lambda c: renderer.render(c, passes=("rgb",)),
            "segmentation (semantic + instance, incl. ground lookup)": lambda c: renderer.render(
                c, passes=("segmentation",)
            ),
            "depth": lambda c: renderer.render(c, passes=("depth",)),
            "silhouettes": renderer.silhouettes,
            "all three passes": renderer.render,
        }
        results = {name: _time_ms(fn, channels, args.repeats) for name, fn in passes.items()}

    cam = world.rig[0]
    print(
        f"preset `{args.preset}`, {cam.width}×{cam.height}, {len(channels)} cameras × {args.repeats} "
        f"sweeps, {world.model.ngeom} geoms, MUJOCO_GL={os.environ['MUJOCO_GL']}, "
        f"{platform.processor() or platform.machine()}; world built in {build_s:.1f} s\n"
    )
    print("| pass | median ms | p90 ms | images/s |")
    print("|---|---:|---:|---:|")
    for name, ms in results.items():
        median, p90 = np.median(ms), np.percentile(ms, 90)
        print(f"| {name} | {median:.1f} | {p90:.1f} | {1e3 / median:.1f} |")


if __name__ == "__main__":
    main()
