"""Predictions of ``cpuav evaluate`` are in the frame of the dataset evaluated: a perfect
detector's boxes (the ground truth through the model's BEV frames), written by
``predictions_json`` and compared with the dataset's own ``sample_annotation.json`` as its files
hold it, score AP 1.0; ``render --predictions`` and ``view`` read them back into our frame."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from coperception_uavs.core import geometry
from devkit.dataset import CoUAVs
from devkit.evaluate import FrameDetections, evaluate_frames
from devkit.rerun_view import read_predictions
from devkit.targets import Detections, boxes_to_bev
from devkit.visualize import load_predictions
from model.config import RunConfig
from model.scoring import evaluation
from model.scoring.infer import SamplePrediction, Setting


def _yaw(rotation) -> float:
    """The heading of a box's length axis (x) in the plane of its frame."""
    r = geometry.quat_to_matrix(np.asarray(rotation, float))
    return math.atan2(r[1, 0], r[0, 0])


def _plane_boxes(records: list[dict]) -> np.ndarray:
    """<n, 7> boxes (x, y, z, w, l, h, yaw) of records in the frame their file holds them."""
    rows = [[*r["translation"], *r["size"], _yaw(r["rotation"])] for r in records]
    return np.asarray(rows, float).reshape(-1, 7)


def _perfect_prediction(ds: CoUAVs, token: str) -> SamplePrediction:
    """The first UAV detecting every box of the sample (in its order), exactly, with score 1."""
    agent = ds.agents(token)[0]
    boxes = ds.boxes(token)
    bev = boxes_to_bev(
        np.array([b.center for b in boxes]).reshape(-1, 3),
        np.array([b.wlh for b in boxes]).reshape(-1, 3),
        np.array([_yaw(b.orientation.elements) for b in boxes]),
        agent.ego_to_global,
    )
    detections = Detections(
        torch.from_numpy(bev), torch.ones(len(bev)), torch.zeros(len(bev), dtype=torch.long)
    )
    return SamplePrediction(
        token, [agent.uav], [detections], [], [], [], agent.ego_to_global[None], []
    )


@pytest.mark.parametrize("dataset", ["tiny_dataset", "cop_uavs_copy"])
def test_a_perfect_detectors_predictions_score_ap_1_against_the_layouts_own_gt(
    dataset: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    ds = CoUAVs(request.getfixturevalue(dataset))
    tokens = [t for scene in ds.split("val") for t in ds.samples(scene)]
    predictions = [_perfect_prediction(ds, t) for t in tokens]
    payload = evaluation.predictions_json(predictions, RunConfig(), Setting(), "gt", ds.layout)
    assert payload["meta"]["layout"] == ds.layout
    written = json.loads((ds.table_root / "sample_annotation.json").read_text())
    frames = []
    for token in tokens:
        gt = _plane_boxes([a for a in written if a["sample_token"] == token])
        pred = _plane_boxes(payload["results"][token])
        frames.append(
            FrameDetections(
                pred,
                np.ones(len(pred)),
                np.zeros(len(pred), int),
                gt,
                np.zeros(len(gt), int),
                np.full(len(gt), "4"),
                40.0,
                "f",
                "t",
            )
        )
    metrics = evaluate_frames(frames)
    assert metrics["num_gt"] > 0 and metrics["ap70"] == pytest.approx(1.0)
    path = tmp_path / "predictions.json"
    path.write_text(json.dumps(payload))
    drawn = load_predictions(path)  # what render --predictions draws, in our frame
    viewed = read_predictions(path)  # and cpuav view
    for token, prediction in zip(tokens, predictions, strict=True):
        expected = np.array([b.center for b in ds.boxes(token)])  # in the order of sample.anns
        np.testing.assert_allclose([b.center for b in drawn[token]], expected, atol=1e-6)
        boxes = viewed[token][prediction.agent_ids[0]].boxes
        np.testing.assert_allclose(boxes[:, :3], expected, atol=1e-6)
