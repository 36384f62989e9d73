"""The paper benchmark's recall groups: seen by the ego, seen only by a neighbour, seen by no
camera of the sample's agents."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from benchmarks.paper_scoring import recall_by_sight
from devkit.targets import Detections


def _box(x: float) -> list[float]:
    return [x, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0]


def test_unseen_gt_is_its_own_group_not_a_neighbours() -> None:
    gt = np.array([_box(0.0), _box(10.0), _box(20.0)])  # own, neighbour's, nobody's
    found = torch.tensor([_box(10.0), _box(20.0)])  # the ego finds the last two
    ego = Detections(found, torch.tensor([0.9, 0.8]), torch.zeros(2, dtype=torch.int64))
    nothing = Detections(torch.zeros(0, 7), torch.zeros(0), torch.zeros(0, dtype=torch.int64))
    prediction = SimpleNamespace(
        sample_token="s",
        agent_ids=[0, 1],
        detections=[ego, nothing],
        gt_boxes=[gt, np.zeros((0, 7))],
        gt_tokens=[["own", "theirs", "nobody"], []],
    )
    visible = {("s", 0): {"own"}, ("s", 1): {"theirs"}}
    out = recall_by_sight([prediction], visible)
    assert out == {
        "recall_own": 0.0,
        "recall_neighbour_only": 1.0,
        "recall_unseen": 1.0,
        "neighbour_only_share": pytest.approx(1 / 3),
        "unseen_share": pytest.approx(1 / 3),
    }
