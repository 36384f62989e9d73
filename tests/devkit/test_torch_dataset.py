"""Tests of devkit/torch_dataset.py on the session's tiny generated dataset."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from pyquaternion import Quaternion
from torch.utils.data import DataLoader

from coperception_uavs.core import schema
from coperception_uavs.core.errors import ConfigError
from devkit.dataset import CoUAVs
from devkit.torch_dataset import CollabDatasetConfig, CollabDetectionDataset, collate, decode_flag

CFG = CollabDatasetConfig()
HALF_X = CFG.grid_range_m / 2  # forward (rows)
HALF_Y = (CFG.grid_width_m or CFG.grid_range_m) / 2  # lateral (columns)


@pytest.fixture(scope="module")
def dataset(tiny_dataset: Path) -> CollabDetectionDataset:
    return CollabDetectionDataset(tiny_dataset, split=None)


@pytest.fixture(scope="module")
def db(tiny_dataset: Path) -> CoUAVs:
    return CoUAVs(tiny_dataset)


def _assert_items_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], torch.Tensor):
            assert torch.equal(a[key], b[key]), key
        elif key in ("gt_boxes", "gt_classes", "gt_visibility"):
            assert all(torch.equal(x, y) for x, y in zip(a[key], b[key], strict=True)), key
        else:
            assert a[key] == b[key], key


def test_item_shapes_and_dtypes(dataset: CollabDetectionDataset) -> None:
    assert len(dataset) == 9
    item = dataset[0]
    a, v, c, k = 2, 5, len(CFG.classes), CFG.max_objects
    h, w = 112, 200  # half of 225 x 400
    rows, cols = round(2 * HALF_X / CFG.grid_m_per_cell), round(2 * HALF_Y / CFG.grid_m_per_cell)
    expected = {
        "images": ((a, v, 3, h, w), torch.float32),
        "intrinsics": ((a, v, 3, 3), torch.float32),
        "cam2ego": ((a, v, 4, 4), torch.float32),
        "ego2global": ((a, 4, 4), torch.float32),
        "ego2global_true": ((a, 4, 4), torch.float32),
        "agent_ids": ((a,), torch.int64),
        "heatmap": ((a, c, rows, cols), torch.float32),
        "offset": ((a, k, 2), torch.float32),
        "log_size": ((a, k, 3), torch.float32),
        "rot": ((a, k, 2), torch.float32),
        "z": ((a, k, 1), torch.float32),
        "indices": ((a, k), torch.int64),
        "mask": ((a, k), torch.bool),
        "classes": ((a, k), torch.int64),
    }
    for key, (shape, dtype) in expected.items():
        assert tuple(item[key].shape) == shape, key
        assert item[key].dtype == dtype, key
    assert item["images"].is_contiguous()
    assert float(item["images"].min()) >= 0 and float(item["images"].max()) <= 1
    assert len(item["gt_boxes"]) == a and item["gt_boxes"][0].shape[1] == 7
    # K rescaled with the image: 400 -> 200 columns, 225 -> 112 rows
    k0 = item["intrinsics"][0, 0].double()
    assert float(k0[0, 2]) == pytest.approx(200 / 2) and float(k0[1, 2]) == pytest.approx(112 / 2)


def test_heatmap_peaks_at_gt_centres(dataset: CollabDetectionDataset, db: CoUAVs) -> None:
    """Expected cells worked out with pyquaternion from the global boxes and the true UAV pose.

    (Not the devkit's ``use_flat_vehicle_coordinates``: its pyquaternion ``yaw_pitch_roll`` yaw is
    not the heading of a tilted body, so that frame is not the BEV frame of a rolling UAV.)
    """
    res = CFG.grid_m_per_cell
    for index, entry in enumerate(dataset.entries):
        item = dataset[index]
        peaks = 0
        world = db.boxes(entry.sample_token)
        for a, agent in enumerate(db.agents(entry.sample_token)):
            pose = db.nusc.get(
                "ego_pose",
                db.nusc.get("sample_data", agent.cameras["BOTTOM"].sample_data_token)[
                    "ego_pose_token"
                ],
            )
            forward = Quaternion(pose["rotation"]).rotate([1.0, 0.0, 0.0])
            to_bev = Quaternion(axis=[0, 0, 1], angle=-np.arctan2(forward[1], forward[0]))
            expected = []
            for box in world:
                x, y, _ = to_bev.rotate(box.center - np.array(pose["translation"]))
                if box.name in CFG.classes and abs(x) < HALF_X and abs(y) < HALF_Y:
                    row, col = int(np.floor((HALF_X - x) / res)), int(np.floor((HALF_Y - y) / res))
                    expected.append((CFG.classes.index(box.name), row, col))
            heatmap = item["heatmap"][a]
            for cls, row, col in expected:
                assert float(heatmap[cls, row, col]) == 1.0
            assert int((heatmap == 1).sum()) == len(set(expected))
            assert int(item["mask"][a].sum()) == len(item["gt_boxes"][a]) == len(expected)
            flat = item["indices"][a][item["mask"][a]]
            assert {
                (int(c), int(i) // heatmap.shape[-1], int(i) % heatmap.shape[-1])
                for c, i in zip(item["classes"][a][item["mask"][a]], flat, strict=True)
            } == set(expected)
            peaks += len(expected)
        if index == 0:
            assert peaks > 0, "the tiny dataset should have vehicles near the swarm"


def test_regression_targets_decode_to_gt(dataset: CollabDetectionDataset) -> None:
    item, grid = dataset[0], dataset.grid
    for a, gt in enumerate(item["gt_boxes"]):
        gt = gt.double().numpy()
        assert np.all(np.abs(gt[:, :2]) <= [HALF_X, HALF_Y])
        m = item["mask"][a]
        idx = item["indices"][a][m].numpy()
        cells = (
            np.stack([idx // grid.cols, idx % grid.cols], 1) + item["offset"][a][m].double().numpy()
        )
        np.testing.assert_allclose(grid.to_xy(cells), gt[:, :2], atol=1e-4)
        np.testing.assert_allclose(
            np.exp(item["log_size"][a][m].double().numpy()), gt[:, 3:6], rtol=1e-5
        )
        rot = item["rot"][a][m].double().numpy()
        np.testing.assert_allclose(np.arctan2(rot[:, 1], rot[:, 0]), gt[:, 6], atol=1e-5)
        np.testing.assert_allclose(item["z"][a][m, 0].double().numpy(), gt[:, 2], atol=1e-5)


def test_dataloader_workers_match_single_process(dataset: CollabDetectionDataset) -> None:
    def batches(workers: int) -> list[dict]:
        loader = DataLoader(dataset, batch_size=2, num_workers=workers, collate_fn=collate)
        return list(loader)

    single, parallel = batches(0), batches(2)
    assert len(single) == len(parallel) == 5
    for a, b in zip(single, parallel, strict=True):
        assert a["images"].shape[:2] == (len(a["sample_token"]), 2)
        for key in a:
            if isinstance(a[key], torch.Tensor):
                assert torch.equal(a[key], b[key]), key
        assert a["sample_token"] == b["sample_token"]


def test_noise_moves_only_the_model_poses(
    tiny_dataset: Path, dataset: CollabDetectionDataset
) -> None:
    noisy_cfg = CollabDatasetConfig(loc_noise_std_m=0.5, loc_noise_std_deg=2.0, seed=3)
    noisy = CollabDetectionDataset(tiny_dataset, None, noisy_cfg)
    clean, item = dataset[1], noisy[1]
    assert torch.equal(clean["ego2global"], clean["ego2global_true"])
    assert torch.equal(item["ego2global_true"], clean["ego2global_true"])
    delta = (item["ego2global"] - item["ego2global_true"]).abs()
    assert float(delta[:, :2, 3].max()) > 1e-3 and float(delta[:, :3, :3].max()) > 1e-4
    assert torch.equal(delta[:, 2, 3], torch.zeros(2))  # altitude untouched
    for key in ("heatmap", "offset", "indices", "mask", "log_size", "rot", "images"):
        assert torch.equal(item[key], clean[key]), key
    _assert_items_equal(item, CollabDetectionDataset(tiny_dataset, None, noisy_cfg)[1])
    other = CollabDetectionDataset(tiny_dataset, None, dataclasses.replace(noisy_cfg, seed=4))[1]
    assert not torch.equal(other["ego2global"], item["ego2global"])


def test_max_agents_and_shuffle(tiny_dataset: Path, dataset: CollabDetectionDataset) -> None:
    capped = CollabDetectionDataset(tiny_dataset, None, CollabDatasetConfig(max_agents=1))
    item = capped[0]
    assert item["images"].shape[0] == item["heatmap"].shape[0] == len(item["gt_boxes"]) == 1
    assert torch.equal(item["heatmap"][0], dataset[0]["heatmap"][0])

    shuffled_cfg = CollabDatasetConfig(shuffle_agents=True, seed=1)
    shuffled = CollabDetectionDataset(tiny_dataset, None, shuffled_cfg)
    orders = [shuffled[i]["agent_ids"].tolist() for i in range(len(shuffled))]
    assert all(sorted(o) == [0, 1] for o in orders)
    assert [1, 0] in orders and [0, 1] in orders
    assert orders == [shuffled[i]["agent_ids"].tolist() for i in range(len(shuffled))]
    i = orders.index([1, 0])
    swapped, straight = shuffled[i], dataset[i]
    assert torch.equal(swapped["heatmap"], straight["heatmap"].flip(0))
    assert torch.equal(swapped["images"], straight["images"].flip(0))


def test_boxes_no_camera_of_the_agents_sees_can_be_dropped(tiny_dataset: Path, db: CoUAVs) -> None:
    """With one agent of two, ``min_seen_pixels=1`` keeps exactly the boxes its own cameras
    show; with both agents every box stays (the generator annotates only what some camera of
    the swarm sees)."""
    alone = CollabDatasetConfig(max_agents=1)
    every = CollabDetectionDataset(tiny_dataset, None, alone)
    seen = CollabDetectionDataset(tiny_dataset, None, dataclasses.replace(alone, min_seen_pixels=1))
    both = CollabDetectionDataset(tiny_dataset, None, CollabDatasetConfig(min_seen_pixels=1))
    dropped = 0
    for i in range(len(every)):
        token, uav = every[i]["sample_token"], int(every[i]["agent_ids"][0])
        (agent,) = [a for a in db.agents(token) if a.uav == uav]
        shown = {
            rec["sample_annotation_token"]
            for view in agent.cameras.values()
            for rec in db.image_annotations(view.sample_data_token)
            if rec["visible_pixels"] >= 1
        }
        kept, all_tokens = seen[i]["gt_tokens"][0], every[i]["gt_tokens"][0]
        assert kept == [t for t in all_tokens if t in shown]
        dropped += len(all_tokens) - len(kept)
        assert both[i]["gt_tokens"] == CollabDetectionDataset(tiny_dataset, None)[i]["gt_tokens"]
    assert dropped > 0


def test_split_and_collate(tiny_dataset: Path, db: CoUAVs, dataset: CollabDetectionDataset) -> None:
    train = CollabDetectionDataset(tiny_dataset, "train")
    assert len(train) == sum(len(db.samples(s)) for s in db.split("train"))
    capped = CollabDetectionDataset(tiny_dataset, None, CollabDatasetConfig(max_agents=1))
    with pytest.raises(ValueError, match="different agent counts"):
        collate([dataset[0], capped[0]])
    batch = collate([dataset[0], dataset[1]])
    assert batch["heatmap"].shape[:2] == (2, 2) and len(batch["gt_boxes"]) == 2


def test_explicit_image_size(tiny_dataset: Path) -> None:
    ds = CollabDetectionDataset(tiny_dataset, None, CollabDatasetConfig(image_size=(90, 160)))
    item = ds[0]
    assert tuple(item["images"].shape[-2:]) == (90, 160)
    k = item["intrinsics"][0, 0].double()
    assert float(k[0, 0]) == pytest.approx(200 * 160 / 400)  # 90° FoV: f = W / 2


# --------------------------------------------------------------------------- pure helpers
def test_decode_flag_only_when_exact() -> None:
    import cv2

    assert decode_flag((450, 800), (225, 400)) == cv2.IMREAD_REDUCED_COLOR_2
    assert (
        decode_flag((450, 800), (100, 200)) == cv2.IMREAD_REDUCED_COLOR_2
    )  # 450 not divisible by 4
    assert decode_flag((225, 400), (112, 200)) == cv2.IMREAD_COLOR
    assert decode_flag((480, 800), (60, 100)) == cv2.IMREAD_REDUCED_COLOR_8


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="grid_m_per_cell"):
        CollabDatasetConfig(grid_m_per_cell=0)
    with pytest.raises(ConfigError, match="min_visibility"):
        CollabDatasetConfig(min_visibility="5")
    assert CollabDatasetConfig().classes == schema.DETECTION_CLASSES
