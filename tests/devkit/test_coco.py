"""Tests of devkit/coco.py (``cpuav export --layout coco``), checked with pycocotools."""

from __future__ import annotations

import contextlib
import io
import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from coperception_uavs.cli import main
from devkit.dataset import CoUAVs

SPLITS = ("train", "val", "test")


@pytest.fixture(scope="module")
def coco_export(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("coco") / "coco"
    assert main(["export", str(tiny_dataset), "--layout", "coco", "--out", str(out)]) == 0
    return out


def _load(path: Path) -> COCO:
    with contextlib.redirect_stdout(io.StringIO()):
        return COCO(str(path))


def test_files_load_and_counts_match_image_annotations(tiny_dataset: Path, coco_export: Path):
    ds = CoUAVs(tiny_dataset)
    records = json.loads((ds.table_root / "image_annotations.json").read_text())
    expected = Counter(r["sample_data_token"] for r in records)
    seen_images = 0
    for split in SPLITS:
        coco = _load(coco_export / "annotations" / f"instances_{split}.json")
        split_samples = {t for scene in ds.split(split) for t in ds.samples(scene)}
        images = coco.loadImgs(coco.getImgIds())
        assert {im["sample_token"] for im in images} == split_samples
        for im in images:
            sd = ds.nusc.get("sample_data", im["sample_data_token"])
            assert (im["width"], im["height"]) == (sd["width"], sd["height"])
            assert (coco_export / "images" / im["file_name"]).read_bytes() == (
                ds.resolve(sd["filename"]).read_bytes()
            )
            anns = coco.loadAnns(coco.getAnnIds(imgIds=[im["id"]]))
            assert len(anns) == expected[im["sample_data_token"]]
            by_token = {r["sample_annotation_token"]: r for r in ds.image_annotations(sd["token"])}
            for ann in anns:
                rec = by_token[ann["sample_annotation_token"]]
                x1, y1, x2, y2 = rec["tight_bbox"]
                assert ann["bbox"] == [x1, y1, x2 - x1, y2 - y1]
                assert coco.loadCats(ann["category_id"])[0]["name"] == rec["category_name"]
                assert ann["instance_id"] == rec["instance_id"]
                assert ann["occlusion"] == pytest.approx(1 - rec["visible_fraction"])
        seen_images += len(images)
    assert seen_images == len(ds.nusc.sample_data)


def test_track_ids_follow_the_vehicle_across_images(coco_export: Path) -> None:
    tokens_of_track: dict[int, set[str]] = {}
    for split in SPLITS:
        coco = _load(coco_export / "annotations" / f"instances_{split}.json")
        for ann in coco.dataset["annotations"]:
            tokens_of_track.setdefault(ann["track_id"], set()).add(ann["instance_token"])
    assert all(len(tokens) == 1 for tokens in tokens_of_track.values())
    assert len({t for tokens in tokens_of_track.values() for t in tokens}) == len(tokens_of_track)


@pytest.mark.parametrize("split", SPLITS)
def test_cocoeval_of_the_ground_truth_against_itself_is_one(coco_export: Path, split: str):
    gt = _load(coco_export / "annotations" / f"instances_{split}.json")
    results = [
        {
            "image_id": a["image_id"],
            "category_id": a["category_id"],
            "bbox": a["bbox"],
            "score": 1.0,
        }
        for a in gt.dataset["annotations"]
    ]
    with contextlib.redirect_stdout(io.StringIO()):
        evaluator = COCOeval(gt, gt.loadRes(results), "bbox")
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    assert evaluator.stats[0] == pytest.approx(1.0)  # AP @ IoU 0.50:0.95
    assert evaluator.stats[1] == pytest.approx(1.0)  # AP @ IoU 0.50


def test_projected_boxes_and_copies(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "coco"
    argv = ["export", str(tiny_dataset), "--layout", "coco", "--out", str(out)]
    assert main([*argv, "--coco-box", "projected", "--copy"]) == 0
    coco = _load(out / "annotations" / "instances_val.json")
    ann = coco.dataset["annotations"][0]
    assert ann["bbox"] == ann["bbox_projected"]
    x, y, w, h = ann["bbox"]
    assert np.isclose(ann["area"], w * h)
    image = coco.loadImgs(ann["image_id"])[0]
    assert (out / "images" / image["file_name"]).stat().st_nlink == 1
