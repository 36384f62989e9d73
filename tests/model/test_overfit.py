"""Where2comm overfits a tiny generated dataset on the CPU (slow: ``make test-all``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from devkit.evaluate import evaluate_frames
from model.config import resolve_run_config
from model.scoring import evaluation
from model.scoring.infer import Setting, load_detector, predict
from model.training import train


@pytest.mark.slow
def test_where2comm_overfits_the_tiny_training_split(tiny_dataset: Path, tmp_path: Path) -> None:
    steps = 300
    cfg = resolve_run_config(
        overrides=[
            f"train.steps={steps}",
            "train.warmup_steps=10",
            "train.lr=0.003",
            "train.shuffle_agents=false",
            "train.checkpoint_every=1000",
            "model.head.score_threshold=0.05",
        ]
    )
    summary = train.train(tiny_dataset, tmp_path / "run", cfg, device="cpu")
    rows = [
        json.loads(line) for line in (tmp_path / "run" / train.METRICS).read_text().splitlines()
    ]
    first = sum(r["loss"] for r in rows[:3]) / 3
    last = sum(r["loss"] for r in rows[-3:]) / 3
    assert first >= 5 * last, (first, last)

    detector, loaded = load_detector(summary.run_dir, torch.device("cpu"))
    tags = evaluation.flight_tags(tiny_dataset, None)
    frames = []
    for prediction in predict(
        detector, loaded, tiny_dataset, "train", Setting(1.0, 1), device=torch.device("cpu")
    ):
        frames += evaluation.frames_of(prediction, tags[prediction.sample_token])
    metrics = evaluate_frames(frames)
    assert metrics["num_gt"] > 20
    assert metrics["ap50"] >= 0.8, metrics
