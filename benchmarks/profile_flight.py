"""Profile the full pipeline on the first flight of a preset with cProfile.

    python benchmarks/profile_flight.py --preset small [--samples 10] [--top 25]

Prints the functions by internal time; the summary lives in docs/benchmark.md.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import tempfile
from pathlib import Path

from coperception_uavs.core import config
from generator.run import capture


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small", choices=sorted(config.PRESETS))
    parser.add_argument(
        "--samples", type=int, default=None, help="samples of the flight (default: preset's)"
    )
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args()
    overrides = [f"dataset.samples_per_flight={args.samples}"] if args.samples else []
    cfg = config.resolve(args.preset, overrides=overrides)
    spec = config.flight_plan(cfg)[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "data"  # a flight writes its pictures and fragment; no run record needed
        profiler = cProfile.Profile()
        profiler.runcall(capture.capture_flight, cfg, 0, spec, out)
    stats = pstats.Stats(profiler)
    stats.sort_stats("tottime").print_stats(args.top)
    stats.sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
