"""Fine-tune one method from the f3107a4 paper rerun's backbone exactly as the paper benchmark
does (its FULL plan: 100 steps at 5e-4, a quarter of the samples blind, cached features) at a
given ``train.trust_lr``; score the headline test set at the full map, sighted and blind.

    PYTHONPATH=. .venv/bin/python archive/measurements-2026/trust-rate/fine_tune_from_backbone.py \
        where2comm 0.3 w2c_t0.3 > w2c_t0.3.log

(the rerun's output directory, /work/bench/bench_paper, is not in git: ``make bench-paper``
at f3107a4 makes it).
"""

import json
import sys
from dataclasses import replace
from pathlib import Path

import torch

from benchmarks import paper_benchmark as pb
from benchmarks.paper_scoring import Scorer, make_test_set
from devkit.torch_dataset import CollabDetectionDataset
from model.runtime.data import CachedFeatures
from model.scoring.infer import Setting, load_detector

method, trust_lr, tag = sys.argv[1], float(sys.argv[2]), sys.argv[3]
bench = Path("/work/bench/bench_paper")
plan = pb.FULL
cfg = pb.run_config(
    method, plan.collab_steps, agents=plan.collab_agents, backbone=bench / "run-backbone", plan=plan
)
cfg = replace(cfg, train=replace(cfg.train, trust_lr=trust_lr))
backbone, _ = load_detector(bench / "run-backbone", torch.device("cpu"))
source = CachedFeatures()
data_cfg = pb.dataset_config(pb.run_config("no_collab", plan.collab_steps))
for split, root in (("train", bench / "data-train"), ("test", bench / "data-test-discipline")):
    source.dataset(CollabDetectionDataset(root, split, data_cfg), backbone.eval(), pb.CPU)
test = make_test_set("discipline", bench / "data-test-discipline", source, 5, seen=True)
seconds: dict[str, float] = {}
detector = pb.train_run(tag, cfg, bench / "data-train", Path("/work/exp") / tag, seconds, source)
trust = [p.detach().tolist() for p in detector.trust_parameters()]
print({"trust": trust}, flush=True)
scorer = Scorer(200)
full_map = Setting(1.0, 1, cfg.model.comm.smoothing)
sighted = scorer.score(detector, cfg, test, full_map, run="seed0")
blind = scorer.score(detector, cfg, test, replace(full_map, blind_ego=True), run="seed0")
print(
    json.dumps(
        {
            "tag": tag,
            "trust": trust,
            "ap50": sighted.ap50,
            "extras": sighted.extras,
            "blind_ap50": blind.ap50,
            "train_s": seconds,
        }
    ),
    flush=True,
)
