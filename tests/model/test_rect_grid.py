"""The model on a rectangular BEV grid (rows ≠ cols): warping, encoder, targets, decoding,
training and the evaluation's ground-truth filter."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.errors import ConfigError
from devkit.targets import TargetConfig, build_targets, decode_detections
from model.config import GridConfig, RunConfig, TrainConfig
from model.encoding.warp import bev_relative_transforms, warp_to_ego
from model.methods.registry import METHODS, build_detector, plan_for_budget
from model.scoring.evaluation import predictions_json
from model.training import train
from tests.model.conftest import random_inputs, small_model_config

#: 16 rows (32 m forward) × 32 columns (64 m lateral) at 2 m.
RECT = GridConfig(range_m=32.0, m_per_cell=2.0, width_m=64.0)


def rect_model(method: str = "where2comm"):
    return replace(small_model_config(method), grid=RECT)


def test_grid_config_validates_each_axis() -> None:
    assert RECT.grid().shape == (16, 32) and GridConfig().grid().shape == (96, 176)
    assert GridConfig(range_m=96.0, width_m=0.0).grid() == geometry.Grid(96.0, 2.0)  # 0 = square
    with pytest.raises(ConfigError, match="width_m / m_per_cell"):
        GridConfig(range_m=32.0, m_per_cell=2.0, width_m=60.0)  # 30 cells
    with pytest.raises(ConfigError, match="model.grid.width_m"):
        GridConfig(width_m=500.0)


def _bilinear_zero_padded(image: np.ndarray, row: float, col: float) -> float:
    """``grid_sample`` (align_corners=False, zeros) of one channel at continuous cell (row, col)."""
    r, c = row - 0.5, col - 0.5  # pixel-centre coordinates
    r0, c0 = int(np.floor(r)), int(np.floor(c))
    total = 0.0
    for dr, dc in ((0, 0), (0, 1), (1, 0), (1, 1)):
        rr, cc = r0 + dr, c0 + dc
        if 0 <= rr < image.shape[0] and 0 <= cc < image.shape[1]:
            total += (1 - abs(r - rr)) * (1 - abs(c - cc)) * image[rr, cc]
    return total


def test_warp_of_a_rectangle_matches_a_per_cell_computation() -> None:
    grid = geometry.Grid(16.0, 1.0, width_m=40.0)  # 16 × 40
    rng = np.random.default_rng(4)
    poses = np.stack(
        [
            geometry.make_transform(geometry.rot_z(0.3), [0.0, 0.0, 50.0]),
            geometry.make_transform(geometry.rot_z(-1.1), [3.0, 9.0, 45.0]),
        ]
    )
    features = rng.normal(size=(2, 1, 16, 40))
    warped = warp_to_ego(
        torch.from_numpy(features), bev_relative_transforms(torch.from_numpy(poses)), grid
    ).numpy()
    expected = np.zeros((16, 40))
    for r in range(16):
        for c in range(40):
            # by hand: centre of ego cell (r, c), x = 8 - (r + 0.5), y = 20 - (c + 0.5)
            centre = np.array([[8 - (r + 0.5), 20 - (c + 0.5)]])
            ground = geometry.bev_points_to_global(poses[0], centre)
            x, y = geometry.global_to_bev_points(poses[1], ground)[0]
            expected[r, c] = _bilinear_zero_padded(features[1, 0], 8 - x, 20 - y)
    np.testing.assert_allclose(warped[0, 1, 0], expected, atol=1e-6)
    assert np.count_nonzero(expected) > 100  # the neighbour's map does land
    np.testing.assert_array_equal(warped[1, 1], features[1])


@pytest.mark.parametrize("method", sorted(METHODS))
def test_detector_maps_have_the_rectangle_shape(method: str) -> None:
    detector = build_detector(rect_model(method)).eval()
    inputs = random_inputs(agents=3)
    with torch.no_grad():
        features = detector.encode(inputs)
        output = detector.collaborate(
            features, inputs.ego2global, plan_for_budget(detector, 0.3, 1)
        )
    assert features.shape == (3, 16, 16, 32) and detector.num_cells == 16 * 32
    for maps in (output.single, output.final):
        assert maps.heatmap.shape == (3, 3, 16, 32) and maps.log_size.shape == (3, 3, 16, 32)


def test_targets_decode_back_on_a_rectangle() -> None:
    grid = RECT.grid()
    boxes = np.array(
        [[13.0, 27.0, 0.8, 2.0, 4.5, 1.6, 0.3], [-11.0, -29.5, 0.9, 2.5, 9.0, 3.0, -2.0]]
    )
    targets = build_targets(boxes, np.array([0, 1]), grid, TargetConfig(num_classes=2))
    assert targets["heatmap"].shape == (2, 16, 32)
    # centre cells by hand: row = (16 - x) / 2, col = (32 - y) / 2
    assert targets["indices"][:2].tolist() == [1 * 32 + 2, 13 * 32 + 30]
    probs = torch.from_numpy(targets["heatmap"][None])
    maps = {"offset": 2, "log_size": 3, "z": 1, "rot": 2}
    dense = {k: torch.zeros(1, n, 16, 32) for k, n in maps.items()}
    for slot, index in enumerate(targets["indices"][:2]):
        r, c = divmod(int(index), 32)
        dense["offset"][0, :, r, c] = torch.from_numpy(targets["offset"][slot])
        dense["log_size"][0, :, r, c] = torch.from_numpy(targets["log_size"][slot])
        dense["z"][0, :, r, c] = torch.from_numpy(targets["z"][slot])
        dense["rot"][0, :, r, c] = torch.from_numpy(targets["rot"][slot])
    (det,) = decode_detections(probs, grid=grid, **dense)
    np.testing.assert_allclose(
        sorted(det.boxes.numpy().tolist()), sorted(boxes.tolist()), atol=1e-5
    )


def test_two_training_steps_on_a_rectangle(tiny_dataset: Path, tmp_path: Path) -> None:
    cfg = RunConfig(
        model=rect_model(),
        train=TrainConfig(steps=2, warmup_steps=1, log_every=1, checkpoint_every=2),
    )
    summary = train.train(tiny_dataset, tmp_path / "run", cfg, device="cpu")
    assert summary.steps == 2 and np.isfinite(summary.last_loss)
    assert summary.detector.encoder(*_first_cameras(tiny_dataset, cfg)).shape[-2:] == (16, 32)


def test_dataset_and_evaluation_keep_the_ground_truth_inside_the_rectangle(
    tiny_dataset: Path,
) -> None:
    from devkit.dataset import CoUAVs
    from devkit.torch_dataset import CollabDetectionDataset
    from model.runtime.data import dataset_config

    cfg = RunConfig(model=rect_model())
    dataset = CollabDetectionDataset(tiny_dataset, "train", dataset_config(cfg))
    db, item = CoUAVs(tiny_dataset), dataset.every_agent(0)
    assert item["heatmap"].shape[-2:] == (16, 32)
    token = item["sample_token"]
    records = [db.nusc.get("sample_annotation", t) for t in db.nusc.get("sample", token)["anns"]]
    centres = np.array(
        [r["translation"] for r in records if r["category_name"] in schema.DETECTION_CLASSES]
    )
    counts = []
    for agent, boxes in zip(db.agents(token), item["gt_boxes"], strict=True):
        bev = geometry.global_to_bev_points(agent.ego_to_global, centres)
        # independent filter: |x| within 16 m ahead/behind (forward edge in), |y| within 32 m
        inside = (bev[:, 0] <= 16) & (bev[:, 0] > -16) & (bev[:, 1] <= 32) & (bev[:, 1] > -32)
        assert len(boxes) == int(inside.sum())
        counts.append(len(boxes))
    assert 0 < sum(counts) < len(centres) * len(counts)  # some kept, some filtered out
    meta = predictions_json([], cfg, plan_setting(), "run")["meta"]
    assert meta["grid_extent_m"] == [-16.0, 16.0, -32.0, 32.0]


def _first_cameras(data: Path, cfg: RunConfig) -> tuple[torch.Tensor, ...]:
    """The encoder's inputs of the first training sample of ``data`` under ``cfg``."""
    from devkit.torch_dataset import CollabDetectionDataset, collate
    from model.encoding.inputs import batch_inputs
    from model.runtime.data import dataset_config

    sample = batch_inputs(collate([CollabDetectionDataset(data, "train", dataset_config(cfg))[0]]))
    x = sample[0]
    return x.images, x.intrinsics, x.cam2ego, x.ego2global


def plan_setting():
    from model.scoring.evaluation import Setting

    return Setting(budget=1.0, rounds=1)


def test_a_checkpoint_from_before_width_m_keeps_its_square(tmp_path: Path) -> None:
    from model.runtime import checkpoint

    cfg = RunConfig(model=replace(small_model_config(), grid=GridConfig(96.0, 1.0, width_m=0.0)))
    detector = build_detector(cfg.model)
    path = tmp_path / "checkpoint.pt"
    checkpoint.save(path, cfg, step=1, model_state=detector.state_dict(), training={})
    payload = torch.load(path, weights_only=True)
    del payload["config"]["model"]["grid"]["width_m"]  # as written before the key existed
    torch.save(payload, path)
    assert checkpoint.load(path).config.model.grid.grid().shape == (96, 96)
