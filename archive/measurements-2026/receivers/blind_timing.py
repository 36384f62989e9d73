"""Seconds for the blind-ego passes of one random sample at the default config (5 agents):
the whole pass per ego (how ``detect_blind`` worked before 6d370b7) against the pass fused and
decoded for that ego alone (``collaborate(..., receivers=)``, as it works now).

    PYTHONPATH=. .venv/bin/python archive/measurements-2026/receivers/blind_timing.py \
        where2comm v2xvit when2com > blind_timing.log
"""

import sys
import time

import torch

from model.config import resolve_run_config
from model.methods.registry import build_detector, plan_for_budget
from model.runtime.data import blinded
from model.scoring.infer import detect, detect_blind
from tests.model.conftest import random_inputs

AGENTS = 5


def whole(detector, features, poses, plan, head) -> None:
    for agent in range(AGENTS):
        detect(detector, blinded(features, agent), poses, plan, head)


def alone(detector, features, poses, plan, head) -> None:
    detect_blind(detector, features, poses, plan, head)


torch.set_num_threads(2)
for name in sys.argv[1:]:
    cfg = resolve_run_config(overrides=[f"model.method={name}"])
    torch.manual_seed(0)
    detector = build_detector(cfg.model).eval()
    features = torch.rand(AGENTS, cfg.model.encoder.bev_channels, *detector.grid.shape)
    poses = random_inputs(agents=AGENTS, seed=1).ego2global
    args = (detector, features, poses, plan_for_budget(detector, 1.0, 1), cfg.model.head)
    with torch.inference_mode():
        for label, run in (("whole", whole), ("alone", alone)) * 2:
            start = time.perf_counter()
            run(*args)
            print(name, label, round(time.perf_counter() - start, 2), flush=True)
