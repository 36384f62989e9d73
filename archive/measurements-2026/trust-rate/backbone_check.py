"""The paper benchmark's backbone at this commit, its first 20 steps (the warm-up, which does
not depend on the run's length), against the losses the f3107a4 run logged for those steps.

    PYTHONPATH=. .venv/bin/python archive/measurements-2026/trust-rate/backbone_check.py OUT
"""

import json
import sys
from pathlib import Path

from benchmarks import paper_benchmark as pb
from model.training import train

bench, out = Path("/work/bench/bench_paper"), Path(sys.argv[1])
train.train(bench / "data-train", out, pb.run_config("no_collab", 20, max_rounds=1), device="cpu")
new = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
logged = (bench / "run-backbone/metrics.jsonl").read_text().splitlines()
old = {r["step"]: r for r in map(json.loads, logged)}
keys = ("loss", "heatmap", "offset", "size", "z", "rot", "lr")
for r in new:
    same = all(r[k] == old[r["step"]][k] for k in keys)
    pairs = {k: (r[k], old[r["step"]][k]) for k in keys}
    print(r["step"], "identical" if same else "DIFFERENT", pairs)
