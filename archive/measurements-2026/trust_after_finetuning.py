"""The neighbour path's trust parameters after a paper benchmark run's fine-tuning (they start
at -8), read from its checkpoints; the first argument says how they were trained.

cd CLONE_THAT_RAN_MAKE_BENCH_PAPER && python PATH/trust_after_finetuning.py "HOW"

f3107a4: HOW = "100 AdamW steps at lr 5e-4"; b6f464e: HOW = "100 AdamW steps, the trust offsets
at train.trust_lr 0.3, the rest at lr 5e-4".
"""

import pathlib
import sys

from model.runtime import checkpoint

print(f"# parameter values per run; start -8.0 (model.config.NEIGHBOUR_LOGIT_INIT), {sys.argv[1]}")
for run in sorted(pathlib.Path("bench_paper").glob("run-*")):
    if run.name in ("run-backbone", "run-early_fusion") or not (run / "checkpoint.pt").exists():
        continue
    ck = checkpoint.load(run)
    for key in ("fusion.neighbour_logit", "collab_share.bias"):
        if key in ck.model:
            values = [round(v, 4) for v in ck.model[key].flatten().tolist()]
            print(f"{run.name} step {ck.step} {key} {values}")
