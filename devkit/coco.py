"""COCO detection files of a dataset's camera images (``cpuav export --layout coco``).

Layout written (docs/devkit.md):

- ``annotations/instances_<split>.json`` for each split (train, val, test): ``images`` (one per
  camera image: ``id``, ``file_name``, ``width``, ``height`` and ``sample_data_token``,
  ``sample_token``, ``channel``, ``uav``, ``timestamp``), ``annotations`` (one per record of
  image_annotations.json: ``bbox`` [x, y, w, h] = the tight box from the instance mask, or the
  projected 3D box with ``box="projected"``; both also as ``bbox_tight`` and ``bbox_projected``;
  ``category_id``, ``area``, ``iscrowd`` 0, ``instance_id`` (the ``_inst.png`` value),
  ``track_id`` (one integer per vehicle across the whole dataset), ``instance_token``,
  ``sample_annotation_token``, ``visibility_token``, ``visible_fraction``, ``occlusion`` =
  1 − visible fraction, ``attributes``), ``categories`` (nuScenes names, ids from 1);
- ``images/``: the camera images under their dataset file names, hard-linked (or copied).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from coperception_uavs.core import io
from coperception_uavs.core.errors import DatasetError
from devkit import layouts
from devkit.dataset import CoUAVs

BOX_KINDS: tuple[str, ...] = ("tight", "projected")
SPLITS: tuple[str, ...] = ("train", "val", "test")
#: ``place(src, dst) -> True if hard-linked`` (export_layout's link-or-copy, or a copy).
Place = Callable[[Path, Path], bool]


def xyxy_to_xywh(box: list[float]) -> list[float]:
    """``[x1, y1, x2, y2]`` (exclusive max) -> COCO's ``[x, y, w, h]``."""
    x1, y1, x2, y2 = (float(v) for v in box)
    return [x1, y1, x2 - x1, y2 - y1]


def write_coco(ds: CoUAVs, staging: Path, box: str, place: Place) -> dict[str, Any]:
    """Write the COCO files and images of ``ds`` into ``staging``; returns summary counts.

    :raises DatasetError: an unknown ``box`` kind, or a dataset without image_annotations.json.
    """
    if box not in BOX_KINDS:
        raise DatasetError(f"unknown COCO box {box!r} (have: {', '.join(BOX_KINDS)})")
    if getattr(ds.nusc, "image_annotations", None) is None:
        raise DatasetError(f"{ds.table_root} has no image_annotations.json; no 2D boxes to export")
    categories = [
        {"id": k + 1, "name": c["name"], "supercategory": c["name"].split(".")[0]}
        for k, c in enumerate(ds.nusc.category)
    ]
    category_id = {c["name"]: c["id"] for c in categories}
    track_id = {r["token"]: k + 1 for k, r in enumerate(ds.nusc.instance)}
    attribute = {a["token"]: a["name"] for a in ds.nusc.attribute}
    counts = {"linked": 0, "copied": 0}
    next_image, next_ann = 1, 1
    for split in SPLITS:
        images, annotations = [], []
        for scene in ds.split(split):
            for sample in ds.samples(scene):
                for channel, sd_token in sorted(ds.nusc.get("sample", sample)["data"].items()):
                    sd = ds.nusc.get("sample_data", sd_token)
                    images.append(_image(next_image, sd, channel))
                    src = ds.resolve(sd["filename"])
                    linked = place(src, staging / "images" / src.relative_to(ds.dataroot))
                    counts["linked" if linked else "copied"] += 1
                    for rec in ds.image_annotations(sd_token):
                        ann = _annotation(rec, box, category_id, track_id, attribute)
                        annotations.append({"id": next_ann, "image_id": next_image, **ann})
                        next_ann += 1
                    next_image += 1
        coco = {
            "info": {"description": f"{ds.dataroot.name} {ds.version} {split}", "version": "1.0"},
            "images": images,
            "annotations": annotations,
            "categories": categories,
        }
        io.write_json(staging / "annotations" / f"instances_{split}.json", coco)
    return {"versions": (ds.version,), "flights": len(ds.nusc.scene), **counts}


def _image(image_id: int, sd: dict[str, Any], channel: str) -> dict[str, Any]:
    _, uav = layouts.parse_channel(channel)
    return {
        "id": image_id,
        "file_name": sd["filename"],
        "width": int(sd["width"]),
        "height": int(sd["height"]),
        "sample_data_token": sd["token"],
        "sample_token": sd["sample_token"],
        "channel": channel,
        "uav": uav,
        "timestamp": sd["timestamp"],
    }


def _annotation(
    rec: dict[str, Any],
    box: str,
    category_id: dict[str, int],
    track_id: dict[str, int],
    attribute: dict[str, str],
) -> dict[str, Any]:
    """The COCO fields of one image_annotations.json record (without ``id``, ``image_id``)."""
    tight, projected = xyxy_to_xywh(rec["tight_bbox"]), xyxy_to_xywh(rec["bbox_corners"])
    chosen = tight if box == "tight" else projected
    return {
        "category_id": category_id[rec["category_name"]],
        "bbox": chosen,
        "area": chosen[2] * chosen[3],
        "iscrowd": 0,
        "bbox_tight": tight,
        "bbox_projected": projected,
        "instance_id": int(rec["instance_id"]),
        "track_id": track_id[rec["instance_token"]],
        "instance_token": rec["instance_token"],
        "sample_annotation_token": rec["sample_annotation_token"],
        "visibility_token": rec["visibility_token"],
        "visible_fraction": float(rec["visible_fraction"]),
        "occlusion": round(1.0 - float(rec["visible_fraction"]), 6),
        "attributes": [attribute[t] for t in rec["attribute_tokens"]],
    }
