"""``cpuav evaluate`` scores AP over every GT box and over the boxes some camera of the swarm
shows (model/scoring/evaluation.py: swarm_seen, seen_only, score)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from coperception_uavs.core import io
from devkit.targets import Detections
from devkit.torch_dataset import CollabDatasetConfig, CollabDetectionDataset
from model.scoring import evaluation
from model.scoring.infer import SamplePrediction, Setting


def _prediction(found: int) -> SamplePrediction:
    """One sample, one ego, two vehicles 20 m apart (tokens "shown", "hidden"); the ego
    detects the first ``found`` of them exactly."""
    gt = np.array([[0, 0, 0, 1.8, 4.5, 1.5, 0], [20, 0, 0, 1.8, 4.5, 1.5, 0]], np.float32)
    boxes = torch.from_numpy(gt[:found].copy())
    return SamplePrediction(
        sample_token="s",
        agent_ids=[0],
        detections=[Detections(boxes, torch.linspace(0.9, 0.8, found), torch.zeros(found).long())],
        gt_boxes=[gt],
        gt_classes=[np.zeros(2, np.int64)],
        gt_visibility=[np.full(2, 4)],
        ego2global_true=np.eye(4)[None],
        comm=[],
        gt_tokens=[["shown", "hidden"]],
    )


def test_ap_over_every_box_and_over_the_boxes_the_swarm_sees() -> None:
    tags = {"s": evaluation.FlightTags(40.0, "discipline", "t")}
    seen = {"s": {"shown"}}
    # the ego finds the box that a camera shows: half of all GT, every seen one
    row, _ = evaluation.score([_prediction(1)], tags, "where2comm", Setting(1.0, 1), seen=seen)
    assert row.num_gt == 2 and row.extras["num_gt_seen"] == 1
    assert row.ap50 < 0.75 and row.extras["ap50_seen"] == pytest.approx(1.0)
    # it also finds the box that no camera shows: a false positive among the seen GT
    row, _ = evaluation.score([_prediction(2)], tags, "where2comm", Setting(1.0, 1), seen=seen)
    assert row.ap50 == pytest.approx(1.0) and row.extras["ap50_seen"] == pytest.approx(1.0)
    assert row.extras["ap30_seen"] == pytest.approx(1.0)
    # without the map (a dataset with no 2D annotations) the row says nothing about it
    row, _ = evaluation.score([_prediction(1)], tags, "where2comm", Setting(1.0, 1))
    assert "ap50_seen" not in row.extras
    assert "| – |" in evaluation.summary_table([row]).splitlines()[-1]


def test_the_seen_boxes_are_the_ones_seen_only_training_keeps(tiny_copy: Path) -> None:
    # The generator annotates what some camera of the swarm shows: hide every other camera's
    # 2D boxes so that some boxes are seen by none.
    (table,) = tiny_copy.rglob("image_annotations.json")
    records = io.read_json(table)
    cameras = sorted({r["sample_data_token"] for r in records})[::2]
    io.write_json(table, [r for r in records if r["sample_data_token"] not in set(cameras)])
    every = CollabDatasetConfig(image_size=(56, 100), shuffle_agents=False, min_seen_pixels=0)
    kept = replace(every, min_seen_pixels=1)  # what train.seen_targets_only trains on
    hidden = 0
    for split in ("train", "val"):
        seen = evaluation.swarm_seen(tiny_copy, split, None)
        all_boxes = CollabDetectionDataset(tiny_copy, split, every)
        seen_boxes = CollabDetectionDataset(tiny_copy, split, kept)
        for index in range(len(all_boxes)):
            a, b = all_boxes.without_images(index), seen_boxes.without_images(index)
            shown = seen[a["sample_token"]]
            for tokens, tokens_seen in zip(a["gt_tokens"], b["gt_tokens"], strict=True):
                assert [t for t in tokens if t in shown] == tokens_seen
                hidden += len(tokens) - len(tokens_seen)
    assert hidden > 0
    io.write_json(table, [])  # no 2D annotation at all: nothing can be said
    assert evaluation.swarm_seen(tiny_copy, "val", None) is None
