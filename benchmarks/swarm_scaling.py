"""Swarm size scaling: seconds per sample and peak RSS of generation against N, in one run.

    python benchmarks/swarm_scaling.py [--sizes 3 5 10 16] [--samples 3] [--preset tiny]
        [--set KEY=VALUE ...]

Measurement only (no asserts): prints a Markdown table. Each N generates the first flight of the
preset (with ``--set`` overrides) in a fresh process through the public API
(``coperception_uavs.core.config.resolve``, ``generator.run.pipeline.generate``, one worker),
so its peak RSS is that process's own. Seconds per sample are the steady cadence of the
renders: the time between the progress reports of the first and the last sample, over the
samples between them (the town, traffic and world are built before the first report); the
wall column holds the whole run, set-up and table writing included.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

#: One generation, run as ``python -c`` in a fresh process: prints one JSON line.
_ONE_RUN = """
import json, resource, sys, tempfile, time
from pathlib import Path
from coperception_uavs.core import config
from generator.run import pipeline

cfg = config.resolve(sys.argv[1], overrides=sys.argv[2:])
reports = []
start = time.perf_counter()
with tempfile.TemporaryDirectory() as tmp:
    pipeline.generate(cfg, seed=0, out=Path(tmp) / "data",
                      on_progress=lambda done, total: reports.append(time.perf_counter()))
wall = time.perf_counter() - start
print(json.dumps({"wall_s": wall, "reports": [t - start for t in reports],
                  "peak_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def measure(preset: str, overrides: list[str]) -> dict:
    """Wall seconds, per-sample progress times and peak RSS (KiB) of one generation."""
    out = subprocess.run(
        [sys.executable, "-c", _ONE_RUN, preset, *overrides],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[3, 5, 10, 16])
    parser.add_argument("--samples", type=int, default=3, help="samples of the one flight (>= 2)")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V")
    args = parser.parse_args()
    if args.samples < 2:
        parser.error("--samples must be >= 2 (the cadence needs two samples)")
    base = [*args.overrides, "dataset.max_flights=1", f"dataset.samples_per_flight={args.samples}"]
    print(f"## Swarm size scaling ({args.preset}, {' '.join(base)}; {os.cpu_count()} CPUs)\n")
    print(
        "| N | images | wall s | s/sample | s/sample per UAV | peak RSS MiB | RSS above N = "
        f"{args.sizes[0]} MiB |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|")
    first_rss = None
    for n in args.sizes:
        run = measure(args.preset, [*base, f"swarm.num_uavs={n}"])
        reports = run["reports"]
        per_sample = (reports[-1] - reports[0]) / (len(reports) - 1)
        rss = run["peak_rss_kib"] / 1024
        first_rss = rss if first_rss is None else first_rss
        print(
            f"| {n} | {args.samples * n * 5} | {run['wall_s']:.1f} | {per_sample:.2f} | "
            f"{per_sample / n:.3f} | {rss:.0f} | {rss - first_rss:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
