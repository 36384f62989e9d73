"""Generation throughput: seconds per sample, images/s, pipeline/render-only ratio, peak RSS.

    MUJOCO_GL=egl python benchmarks/generate.py [--presets tiny small] [--workers 1]

Measurement only (no asserts): prints Markdown tables. Each generation runs as a separate
``cpuav generate`` process so that wall time and peak RSS are whole-process figures.
"""

from __future__ import annotations

import argparse
import os

from _common import pipeline_seconds, render_only_seconds, run_generate

from coperception_uavs import config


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


if __name__ == "__main__":
    main()
