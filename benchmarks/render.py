"""Rendering throughput: milliseconds per image for each pass of the first flight of a preset.

    python benchmarks/render.py --preset tiny --repeats 5
    python benchmarks/render.py --preset paper --looks plain defaults shadows --repeats 1 [--samples 4]
    python benchmarks/render.py --preset paper --helpers [--samples 4]

Measurement only: prints a Markdown table (median / p90 ms per image, images per second).
``--looks`` compares appearance settings (:data:`LOOKS`) on the same flight instead, camera by
camera in turn at ``--samples`` sample times spread over the flight (a drift of the shared
machine's speed touches every look alike): the render thread's work per image (GL passes and
readbacks, plus the silhouette pass where a vehicle is in view, as the pipeline does), the
helpers' numpy work that finishes the frame, and their sum, the per-image render time, against
the first look (``--looks plain defaults``: the target "defaults ≤ 1.3× the plain scene", docs/benchmark.md "Rendering").
``--helpers`` times, step by step, the work the capture's helper threads do per camera beside
the render thread (finishing the frame, the four encoders, the annotation, the BEV maps), in one
thread on an otherwise idle machine, at ``--samples`` sample times of flight 0.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from coperception_uavs.core import config
from coperception_uavs.core.geometry import make_transform
from generator.export import annotate, bev, encode
from generator.render.renderer import SceneRenderer
from generator.render.world import build_world
from generator.run import capture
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
    parser.add_argument("--looks", nargs="+", choices=sorted(LOOKS), help="compare looks")
    parser.add_argument(
        "--samples", type=int, default=4, help="with --looks: sample times spread over the flight"
    )
    parser.add_argument("--helpers", action="store_true", help="time the helpers' steps instead")
    args = parser.parse_args()
    if args.helpers:
        helper_work(args.preset, args.seed, args.samples)
        return
    if args.looks:
        compare_looks(args.preset, args.looks, args.repeats, args.seed, args.samples)
        return

    cfg = config.preset(args.preset)
    start = time.perf_counter()
    scene = prepare_flight(cfg, args.seed, config.flight_plan(cfg)[0])
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render, scene.look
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


#: Appearance settings --looks compares (``--set`` overrides of the preset).
LOOKS: dict[str, list[str]] = {
    "plain": [
        "appearance.preset=plain",
        "appearance.facades=false",
        "appearance.roof_furniture=false",
        "appearance.road_wear=0",
    ],
    "defaults": [],
    "shadows": ["render.shadows=true"],
    "no-facades": ["appearance.facades=false"],
    "no-roof-furniture": ["appearance.roof_furniture=false"],
    "hazy": ["appearance.preset=hazy"],
    "clear": ["appearance.preset=clear"],
}


def compare_looks(preset: str, looks: list[str], repeats: int, seed: int, samples: int) -> None:
    """Per-image cost of each look on flight 0, camera by camera in turn at ``samples`` sample
    times spread over the flight, the frame's finishing counted with its renders."""
    worlds, scenes = {}, {}
    # Looks that share the town's road wear follow each other: the town is built once for them.
    for name in sorted(looks, key=lambda n: "appearance.road_wear=0" in LOOKS[n]):
        cfg = config.resolve(preset, overrides=LOOKS[name])
        scenes[name] = prepare_flight(cfg, seed, config.flight_plan(cfg)[0])
        worlds[name] = build_world(
            scenes[name].town,
            scenes[name].traffic.vehicles,
            cfg.swarm.num_uavs,
            scenes[name].rig,
            cfg.render,
            scenes[name].look,
        )
    times = scenes[looks[0]].times_s
    spread = np.linspace(0, len(times) - 1, min(samples, len(times))).round().astype(int)
    picked = [times[i] for i in spread]
    renderers = {name: SceneRenderer(world) for name, world in worlds.items()}
    gl_ms: dict[str, list[float]] = {name: [] for name in looks}
    finish_ms: dict[str, list[float]] = {name: [] for name in looks}
    try:
        for t in picked:
            for name in looks:
                worlds[name].set_state(scenes[name].traffic.state(t), *scenes[name].swarm.poses(t))
            for sweep in range(repeats + 1):  # sweep 0 warms up (texture upload, shaders)
                for channel in worlds[looks[0]].camera_names:
                    for name in looks:
                        gl, finish = _time_image(renderers[name], channel)
                        if sweep:
                            gl_ms[name].append(gl)
                            finish_ms[name].append(finish)
    finally:
        for renderer in renderers.values():
            renderer.close()
    images = len(gl_ms[looks[0]])
    print(
        f"preset `{preset}` flight 0, {len(picked)} sample times (t = "
        f"{', '.join(f'{t:g}' for t in picked)} s) × {len(worlds[looks[0]].camera_names)} "
        f"cameras × {repeats} sweeps = {images} images per look, looks in turn per camera\n"
    )
    _print_look_table(looks, {n: worlds[n].model.ngeom for n in looks}, gl_ms, finish_ms)


def _time_image(renderer: SceneRenderer, channel: str) -> tuple[float, float]:
    """(render thread ms, finishing ms) of one image as the pipeline makes it: the passes and
    readbacks, the silhouette pass where a vehicle geom is drawn, then the numpy finishing."""
    start = time.perf_counter()
    raw = renderer.render_raw(channel)
    silhouette = renderer.silhouettes_raw(channel) if raw.may_show_vehicles else None
    middle = time.perf_counter()
    raw.finish()
    if silhouette is not None:
        silhouette.finish()
    return 1e3 * (middle - start), 1e3 * (time.perf_counter() - middle)


def _print_look_table(looks, geoms, gl_ms, finish_ms) -> None:
    """One row per look: mean ms per image of the render thread, of the finishing and of both
    (the per-image render time), and each against the first look."""
    total = {n: np.add(gl_ms[n], finish_ms[n]) for n in looks}
    base_total, base_gl = np.mean(total[looks[0]]), np.mean(gl_ms[looks[0]])
    print(
        "| look | geoms | render thread ms | finishing ms | render + finishing ms (p90) "
        f"| × {looks[0]}: render + finishing | × {looks[0]}: render thread |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in looks:
        mean_total = np.mean(total[name])
        print(
            f"| {name} (`{' '.join(LOOKS[name]) or 'defaults'}`) | {geoms[name]} | "
            f"{np.mean(gl_ms[name]):.1f} | {np.mean(finish_ms[name]):.1f} | {mean_total:.1f} "
            f"({np.percentile(total[name], 90):.1f}) | **{mean_total / base_total:.3f}** | "
            f"{np.mean(gl_ms[name]) / base_gl:.3f} |"
        )
    print(
        "\nms are means per image; the pipeline's per-image render time is the render + "
        "finishing column (finishing runs on the helper threads, but it is rendering work)."
    )


def helper_work(preset: str, seed: int, samples: int) -> None:
    """Mean ms per camera of each step of the helpers' work (``generator/run/capture.py``) on
    flight 0, against the render thread's GL work of the same cameras."""
    cfg = config.preset(preset)
    scene = prepare_flight(cfg, seed, config.flight_plan(cfg)[0])
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render, scene.look
    )
    bev_index = bev.TownBevIndex.of(scene.town)
    times = scene.times_s
    picked = [
        times[i]
        for i in np.linspace(0, len(times) - 1, min(samples, len(times))).round().astype(int)
    ]
    gl_name = "render thread: GL passes and readbacks"
    steps: dict[str, list[float]] = {}

    def timed(step: str, fn: Callable[..., object], *args) -> object:
        start = time.perf_counter()
        result = fn(*args)
        steps.setdefault(step, []).append(1e3 * (time.perf_counter() - start))
        return result

    cameras = 0
    with SceneRenderer(world) as renderer:
        for channel in world.camera_names:  # warm-up: texture upload, shader compilation, caches
            renderer.render(channel)
        for t in picked:
            states = scene.traffic.state(t)
            positions, quaternions = scene.swarm.poses(t)
            world.set_state(states, positions, quaternions)
            corners = annotate.vehicle_box_corners(states, scene.traffic.vehicles)
            bev_ms = []
            for k in range(cfg.swarm.num_uavs):
                start = time.perf_counter()
                encode.bev_png(
                    bev.render_bev(
                        bev_index,
                        scene.traffic.vehicles,
                        states,
                        positions[k],
                        quaternions[k],
                        cfg.annotation,
                    )
                )
                bev_ms.append(1e3 * (time.perf_counter() - start))
            for channel in world.camera_names:
                cameras += 1
                start = time.perf_counter()
                raw = renderer.render_raw(channel)
                silhouette = renderer.silhouettes_raw(channel) if raw.may_show_vehicles else None
                steps.setdefault(gl_name, []).append(1e3 * (time.perf_counter() - start))
                frame = timed("finish the frame (ids, depth, ground labels)", raw.finish)
                timed("JPEG", encode.jpeg, frame.rgb, cfg.render.jpeg_quality)
                timed("semantic PNG", encode.semantic_png, frame.semantic)
                timed("instance PNG", encode.uint16_png, frame.instance)
                timed("depth PNG", encode.depth_png, frame.depth)
                cam = world.camera(channel)
                timed(
                    "annotation (silhouette ids, 2D boxes)",
                    capture.camera_boxes,
                    frame,
                    silhouette,
                    make_transform(*raw.pose),
                    cam,
                    corners,
                )
            share = sum(bev_ms) / len(world.camera_names)
            steps.setdefault("BEV maps (a sample's, per camera)", []).extend(
                [share] * len(world.camera_names)
            )
    print(
        f"preset `{preset}` flight 0, {len(picked)} sample times, {cameras} cameras, "
        "each step in turn in one thread\n"
    )
    print("| step | mean ms per camera | p90 ms |")
    print("|---|---:|---:|")
    for name, ms in steps.items():
        print(f"| {name} | {np.mean(ms):.2f} | {np.percentile(ms, 90):.2f} |")
    helpers = sum(np.mean(ms) for name, ms in steps.items() if name != gl_name)
    print(f"| **helpers, all steps** | **{helpers:.2f}** | |")
    print(f"\nhelper work / render thread's GL work: {helpers / np.mean(steps[gl_name]):.3f}")


if __name__ == "__main__":
    main()
