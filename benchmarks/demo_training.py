"""How many steps the demo's Where2comm run needs for its training split to show learning.

    cpuav generate --preset tiny --seed 0 --out demo_data        # the demo's dataset
    python benchmarks/demo_training.py --data demo_data --out demo_runs --steps 40 50 60 \
        --set train.max_rounds=1 --set train.max_agents=3

Trains the default model as ``cpuav demo`` does (``demo.training_overrides``: N steps, warm-up a
tenth of N, 1 round on 3 UAVs; then the ``--set`` overrides) once per step count and scores each
run at full budget, one round, on val and on the training split: the demo's closing line counts
learning as shown when the training split's AP@0.5 beats val's by ``LEARNING_MARGIN``. Prints
one line per run: seconds per step, and both APs.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from coperception_uavs.cli.demo import LEARNING_MARGIN, full_budget_row, training_overrides
from model.config import resolve_run_config
from model.scoring import evaluation
from model.training import train


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="the demo's DATAROOT")
    parser.add_argument("--out", type=Path, required=True, help="folder for the runs")
    parser.add_argument("--steps", type=int, nargs="+", default=[40, 50, 60])
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a run-config override (repeatable)",
    )
    args = parser.parse_args(argv)
    full = evaluation.Sweep(budgets=(1.0,), rounds=(1,), loc_noise=(0.0,), smoothing_off=False)
    for steps in args.steps:
        run_dir = args.out / f"run-{steps}"
        cfg = resolve_run_config(overrides=[*training_overrides(steps), *args.set])
        start = time.perf_counter()
        train.train(args.data, run_dir, cfg, device="cpu", resume=False)
        seconds = time.perf_counter() - start
        ap = {}
        for split in ("val", "train"):
            rows = evaluation.evaluate_checkpoints(
                [run_dir],
                args.data,
                args.out / f"eval-{steps}-{split}",
                split=split,
                sweep=full,
                device="cpu",
            )
            ap[split] = full_budget_row(rows)  # beside the zero-budget row
        shown = ap["train"].ap50 > ap["val"].ap50 + LEARNING_MARGIN
        print(
            f"{steps} steps {' '.join(args.set)}: {seconds:.0f} s ({seconds / steps:.2f} s/step)"
            f"; val AP@0.5 {100 * ap['val'].ap50:.1f} AP@0.3 {100 * ap['val'].ap30:.1f}; train "
            f"AP@0.5 {100 * ap['train'].ap50:.1f} AP@0.3 {100 * ap['train'].ap30:.1f}; "
            f"learning {'shown' if shown else 'not shown'}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
