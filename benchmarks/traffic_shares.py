"""Traffic shares per town style at the defaults: parked / stopped / moving vehicles and the
stopped share of the driving ones, over a `paper`-length flight (no rendering).

    python benchmarks/traffic_shares.py [--seeds 1 2 3] [--extent 480]

Measurement only (no asserts): prints a Markdown table. Towns are built with a coarse texture
(it is drawn last, so the layout is the default one) to keep this quick.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from coperception_uavs import config, schema
from coperception_uavs.config import TownConfig, TrafficConfig
from generator.scene.flight import sample_times
from generator.scene.town import build_town
from generator.scene.traffic import simulate_traffic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--extent", type=float, default=TownConfig().extent_m)
    args = parser.parse_args()
    _, duration = sample_times(config.preset("paper"))
    times = np.arange(0.0, duration + 1e-9, 1.0)
    print(f"## Traffic at the defaults ({args.extent:.0f} m towns, {duration:.0f} s, seeds "
          f"{' '.join(map(str, args.seeds))})\n")  # fmt: skip
    print("| style | vehicles | parked % | stopped % | moving % | min moving % "
          "| stopped of driving: mean % | max % | simulation s |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for style in schema.TOWN_STYLES:
        rows, seconds = [], 0.0
        for seed in args.seeds:
            rng = np.random.default_rng(config.town_seed_sequence(seed, style))
            town = build_town(style, TownConfig(extent_m=args.extent, texture_m_per_px=0.5), rng)
            start = time.perf_counter()
            traffic = simulate_traffic(town, TrafficConfig(), duration, np.random.default_rng(seed))
            seconds += time.perf_counter() - start
            for t in times:
                attribute = np.array(traffic.state(float(t)).attribute)
                driving = attribute != "vehicle.parked"
                rows.append(
                    (len(attribute), *(np.mean(attribute == f"vehicle.{a}") for a in
                                       ("parked", "stopped", "moving")),
                     np.mean(attribute[driving] == "vehicle.stopped"))
                )  # fmt: skip
        r = np.array(rows)
        pct = 100 * r[:, 1:]
        print(f"| {style} | {r[:, 0].mean():.0f} | {pct[:, 0].mean():.0f} | "
              f"{pct[:, 1].mean():.0f} | {pct[:, 2].mean():.0f} | {pct[:, 2].min():.0f} | "
              f"{pct[:, 3].mean():.0f} | {pct[:, 3].max():.0f} | "
              f"{seconds / len(args.seeds):.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
