"""Fine-tune each named learned fusion from the b6f464e paper rerun's backbone exactly as the paper
benchmark does (its FULL plan: 100 steps at 5e-4, the trust at 0.3, a quarter of the samples
blind; cached features, DiscoNet on images with the run's early-fusion ceiling as its teacher)
and score the headline test set at the full map, sighted and with every ego blind.

    PYTHONPATH=. .venv/bin/python archive/measurements-2026/baseline-start/fine_tune_from_backbone.py \\
        when2com disconet v2vnet v2xvit > fine_tune.log

(the rerun's output directory, /work/bench2/bench_paper, is not in git: ``make bench-paper``
at b6f464e makes it; its data were split before the split fix, 64 training samples).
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

bench = Path("/work/bench2/bench_paper")
plan = pb.FULL
backbone, _ = load_detector(bench / "run-backbone", torch.device("cpu"))
source = CachedFeatures()
data_cfg = pb.dataset_config(pb.run_config("no_collab", plan.collab_steps))
for split, root in (("train", bench / "data-train"), ("test", bench / "data-test-discipline")):
    source.dataset(CollabDetectionDataset(root, split, data_cfg), backbone.eval(), pb.CPU)
test = make_test_set("discipline", bench / "data-test-discipline", source, 5, seen=True)
scorer = Scorer(200)
for method in sys.argv[1:]:
    teacher = bench / "run-early_fusion" if method == "disconet" else None
    cfg = pb.run_config(
        method,
        plan.collab_steps,
        agents=plan.collab_agents,
        backbone=bench / "run-backbone",
        teacher=teacher,
        plan=plan,
    )
    seconds: dict[str, float] = {}
    out = Path("/work/exp-start") / method
    detector = pb.train_run(
        method, cfg, bench / "data-train", out, seconds, None if teacher else source
    )
    trust = [p.detach().tolist() for p in detector.trust_parameters()]
    print({"trust": trust}, flush=True)
    full_map = Setting(1.0, 1, cfg.model.comm.smoothing)
    sighted = scorer.score(detector, cfg, test, full_map, run="seed0")
    blind = scorer.score(detector, cfg, test, replace(full_map, blind_ego=True), run="seed0")
    result = {
        "method": method,
        "trust": trust,
        "ap50": sighted.ap50,
        "extras": sighted.extras,
        "blind_ap50": blind.ap50,
        "train_s": seconds,
    }
    print(json.dumps(result), flush=True)
