"""Measurement helpers shared by the generation and scaling benchmarks (public tools only)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from coperception_uavs.core import config


def run_generate(
    preset: str, overrides: list[str], workers: int, extra: tuple[str, ...] | list[str] = ()
) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB of the largest process) of one ``cpuav generate`` run."""
    with tempfile.TemporaryDirectory() as tmp:
        sets = [x for o in overrides for x in ("--set", o)]
        cmd = [
            sys.executable,
            "-m",
            "coperception_uavs",
            "generate",
            "--preset",
            preset,
            *sets,
            "--workers",
            str(workers),
            *extra,
            "--out",
            str(Path(tmp) / "data"),
        ]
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


def render_only_seconds(cfg: config.GenerationConfig, seed: int = 0) -> tuple[float, float, int]:
    """Render-only cost of the first flight's cameras, world prepared beforehand, nothing
    annotated or written: (seconds of the RGB, segmentation and depth passes, seconds of the
    silhouette passes the pipeline also needs — cameras with a vehicle in view —, images)."""
    from generator.render.renderer import SceneRenderer
    from generator.render.world import build_world
    from generator.scene.flight import prepare_flight

    scene = prepare_flight(cfg, seed, config.flight_plan(cfg)[0])
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render, scene.look
    )
    passes_s = silhouettes_s = 0.0
    n = 0
    with SceneRenderer(world) as renderer:
        for t in scene.times_s:
            p, s, k = _render_sample(scene, world, renderer, t)
            passes_s, silhouettes_s, n = passes_s + p, silhouettes_s + s, n + k
    return passes_s, silhouettes_s, n


def _render_sample(scene, world, renderer, t: float) -> tuple[float, float, int]:
    """Every render the pipeline's render thread makes of the sample at ``t`` — the GL work and
    readbacks; the helpers finish the frames — : (passes s, silhouettes s, images)."""
    world.set_state(scene.traffic.state(t), *scene.swarm.poses(t))
    passes_s = silhouettes_s = 0.0
    for channel in world.camera_names:
        start = time.perf_counter()
        raw = renderer.render_raw(channel)
        middle = time.perf_counter()
        if raw.may_show_vehicles:
            renderer.silhouettes_raw(channel)
        passes_s += middle - start
        silhouettes_s += time.perf_counter() - middle
    return passes_s, silhouettes_s, len(world.camera_names)


def pipeline_seconds(cfg: config.GenerationConfig, seed: int = 0) -> float:
    """Seconds of the full pipeline (prepare, render, annotate, BEV, encode, write) of flight 0."""
    from generator.run import capture

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)  # a flight writes its pictures and fragment; no run record needed
        start = time.perf_counter()
        capture.capture_flight(cfg, seed, config.flight_plan(cfg)[0], out)
        return time.perf_counter() - start
