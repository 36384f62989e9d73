"""Scaling: images/s for 1 and 2 workers, local vs Ray; pipeline/render-only; projected paper time.

    python benchmarks/scale.py [--flights 4]

Measurement only (no asserts); prints Markdown tables for docs/benchmark.md.
"""

from __future__ import annotations

import argparse
import os

from _common import pipeline_seconds, render_only_seconds, run_generate

from coperception_uavs.core import config


def paper_flight_costs(short: int = 2, long: int = 6) -> tuple[float, float]:
    """(fixed seconds per `paper` flight, seconds per sample) of the full pipeline, 1 worker.

    Two flight lengths separate the per-flight cost (traffic, swarm, world, texture upload) from
    the per-sample cost; a warm-up run first builds the town, as each worker does once per town.
    """

    def seconds(n: int) -> float:
        return pipeline_seconds(
            config.resolve("paper", overrides=[f"dataset.samples_per_flight={n}"])
        )

    seconds(short)
    t_short, t_long = seconds(short), seconds(long)
    per_sample = (t_long - t_short) / (long - short)
    return t_short - short * per_sample, per_sample


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flights", type=int, default=4, help="flights of `small` per run")
    args = parser.parse_args()
    overrides = [f"dataset.max_flights={args.flights}"]
    cfg = config.resolve("small", overrides=overrides)
    images = len(config.flight_plan(cfg)) * cfg.dataset.samples_per_flight * cfg.swarm.num_uavs * 5

    print(
        f"## Backends (`small`, {args.flights} flights, {images} images, {os.cpu_count()} CPUs)\n"
    )
    print("| backend | workers | wall s | images/s | peak RSS MiB (largest process) |")
    print("|---|---:|---:|---:|---:|")
    rates = {}
    for backend, workers in (("local", 1), ("local", 2), ("ray", 2)):
        extra = ["--backend", backend]
        wall, rss = run_generate("small", overrides, workers, extra)
        rates[backend, workers] = images / wall
        print(f"| {backend} | {workers} | {wall:.1f} | {images / wall:.2f} | {rss:.0f} |")

    passes_s, silhouettes_s, n = render_only_seconds(cfg)
    render_s = passes_s + silhouettes_s
    full_s = pipeline_seconds(cfg)
    print(
        f"\npipeline / render-only (first `small` flight, {n} images, every render pass the pipeline "
        f"makes): {full_s:.1f} s / {render_s:.1f} s = {full_s / render_s:.2f}"
    )

    prepare_s, per_sample = paper_flight_costs()
    paper = config.preset("paper")
    flights = config.flight_plan(paper)
    speedup = rates["local", 2] / rates["local", 1]
    serial_h = len(flights) * (prepare_s + paper.dataset.samples_per_flight * per_sample) / 3600
    print(
        f"\n`paper` preset: {len(flights)} flights × {paper.dataset.samples_per_flight} samples; "
        f"measured per flight {prepare_s:.1f} s preparation + {per_sample:.2f} s per sample "
        f"(1 worker); 2-worker speed-up {speedup:.2f} → projected {serial_h:.1f} h with 1 worker, "
        f"{serial_h / speedup:.1f} h with 2 workers"
    )


if __name__ == "__main__":
    main()
