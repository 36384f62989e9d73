"""Which nuscenes-devkit functions work on a generated dataset, and what the others get wrong.

    python benchmarks/devkit_interop.py DATAROOT [--version V] [--json OUT.json]

Calls each devkit entry point once on the dataset (figures go to a temporary folder) and prints
its outcome: ``ok`` or the first line of the exception it raised. Then measures the two ways the
devkit's camera boxes differ from what a camera sees (docs/devkit.md):

- ``get_sample_data`` / ``render_sample_data`` keep every box whose corners project into the
  image: the share of those boxes with no visible pixel in that camera (image_annotations.json);
- ``scripts/export_2d_annotations_as_json`` clips to a hard-coded 1600×900 canvas: the share of
  its boxes that reach past the real image, and of those that lie wholly outside it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from nuscenes.eval.common.config import config_factory  # noqa: E402
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: E402
from nuscenes.map_expansion.map_api import NuScenesMap  # noqa: E402
from nuscenes.scripts import export_2d_annotations_as_json as export2d  # noqa: E402
from nuscenes.utils.geometry_utils import BoxVisibility  # noqa: E402
from nuscenes.utils.splits import get_scenes_of_split  # noqa: E402

from devkit.dataset import CoUAVs  # noqa: E402


def _outcome(call: Callable[[], Any]) -> str:
    """``ok`` or ``ExceptionType: first line`` of running ``call`` with its stdout swallowed."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            call()
    except Exception as e:  # noqa: BLE001 — the failure is the measurement
        return f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    finally:
        plt.close("all")
    return "ok"


def _headless() -> None:
    """No-op OpenCV windows, so that the video renderers reach the data on a headless machine."""
    for name in ("namedWindow", "moveWindow", "imshow", "destroyAllWindows"):
        setattr(cv2, name, lambda *args, **kwargs: None)
    cv2.waitKey = lambda *args, **kwargs: -1


def function_outcomes(db: CoUAVs, out: Path) -> dict[str, str]:
    """Outcome of each devkit entry point on the first scene, sample, camera and annotation."""
    _headless()
    nusc, scene = db.nusc, db.nusc.scene[0]
    sample = nusc.get("sample", scene["first_sample_token"])
    channel, sd = next(iter(sample["data"].items()))
    ann = sample["anns"][0]
    log = nusc.get("log", scene["log_token"])
    calls: dict[str, Callable[[], Any]] = {
        "NuScenes(version, dataroot)": lambda: None,
        "list_scenes / list_sample / list_categories / list_attributes": lambda: (
            nusc.list_scenes(),
            nusc.list_sample(sample["token"]),
            nusc.list_categories(),
            nusc.list_attributes(),
        ),
        "get / get_box / get_boxes / box_velocity / get_sample_data_path": lambda: (
            nusc.get("sample", sample["token"]),
            nusc.get_box(ann),
            nusc.get_boxes(sd),
            nusc.box_velocity(ann),
            nusc.get_sample_data_path(sd),
        ),
        "get_sample_data(camera)": lambda: nusc.get_sample_data(sd),
        "render_sample_data(camera)": lambda: nusc.render_sample_data(
            sd, out_path=str(out / "sd.png"), verbose=False
        ),
        "render_annotation": lambda: nusc.render_annotation(ann, out_path=str(out / "a.png")),
        "render_instance": lambda: nusc.render_instance(
            nusc.get("sample_annotation", ann)["instance_token"], out_path=str(out / "i.png")
        ),
        "render_pointcloud_in_image": lambda: nusc.render_pointcloud_in_image(
            sample["token"], camera_channel=channel, out_path=str(out / "p.png"), verbose=False
        ),
        "render_sample": lambda: nusc.render_sample(
            sample["token"], out_path=str(out / "s.png"), verbose=False
        ),
        "render_scene_channel(our channel)": lambda: nusc.render_scene_channel(
            scene["token"], channel, out_path=str(out / "c.avi")
        ),
        "render_scene_channel('CAM_FRONT')": lambda: nusc.render_scene_channel(
            scene["token"], "CAM_FRONT", out_path=str(out / "c.avi")
        ),
        "render_scene": lambda: nusc.render_scene(scene["token"], out_path=str(out / "r.avi")),
        "render_egoposes_on_map": lambda: nusc.render_egoposes_on_map(
            log["location"], out_path=str(out / "e.png")
        ),
        "NuScenesMap (map expansion)": lambda: NuScenesMap(str(db.dataroot), log["location"]),
        "get_scenes_of_split('couavs_train')": lambda: _check_split(db),
        "DetectionEval (ground truth as results)": lambda: _detection_eval(db, out),
    }
    return {name: _outcome(call) for name, call in calls.items()}


def _check_split(db: CoUAVs) -> None:
    names = get_scenes_of_split("couavs_train", db.nusc)
    ours = set(db.split("train"))
    if set(names) != ours:
        raise LookupError(f"returned {len(names)} names, {len(ours & set(names))} of ours")


def _detection_eval(db: CoUAVs, out: Path) -> None:
    results = {
        s["token"]: [
            {
                "sample_token": s["token"],
                "translation": list(b.center),
                "size": list(b.wlh),
                "rotation": list(b.orientation.elements),
                "velocity": [0.0, 0.0],
                "detection_name": "car",
                "detection_score": 1.0,
                "attribute_name": "",
            }
            for b in db.boxes(s["token"])
        ]
        for s in db.nusc.sample
    }
    meta = {k: k == "use_camera" for k in ("use_camera", "use_lidar", "use_radar", "use_map")}
    path = out / "results.json"
    path.write_text(json.dumps({"meta": {**meta, "use_external": False}, "results": results}))
    config = config_factory("detection_cvpr_2019")
    DetectionEval(db.nusc, config, str(path), "train", str(out / "eval"), verbose=False).main()


def hidden_box_share(db: CoUAVs) -> dict[str, float]:
    """Boxes ``get_sample_data`` keeps per camera (BoxVisibility.ANY, render_sample_data's
    default): how many have no visible pixel in that camera, and how many visible ones it drops
    (no corner inside the image)."""
    kept = hidden = visible = dropped = 0
    for sd in db.nusc.sample_data:
        _, boxes, _ = db.nusc.get_sample_data(sd["token"], box_vis_level=BoxVisibility.ANY)
        seen = {b.token for b in db.visible_boxes(sd["token"])}
        tokens = {b.token for b in boxes}
        kept, visible = kept + len(tokens), visible + len(seen)
        hidden += len(tokens - seen)
        dropped += len(seen - tokens)
    return {
        "boxes drawn": kept,
        "hidden": hidden,
        "hidden share": hidden / max(kept, 1),
        "visible boxes": visible,
        "visible but not drawn": dropped,
    }


def export_2d_clipping(db: CoUAVs) -> dict[str, float]:
    """The devkit's 2D export on every camera, against the real image sizes."""
    export2d.nusc = db.nusc  # the script reads a module-level ``nusc``
    visibilities = [v["token"] for v in db.nusc.visibility]
    total = past = outside = 0
    keys: set[str] = set()
    for sd in db.nusc.sample_data:
        w, h = sd["width"], sd["height"]
        for rec in export2d.get_2d_boxes(sd["token"], visibilities):
            x1, y1, x2, y2 = rec["bbox_corners"]
            keys |= set(rec)
            total += 1
            past += int(x2 > w or y2 > h)
            outside += int(x1 >= w or y1 >= h)
    n = max(total, 1)
    ours = set().union(*(r.keys() for r in db.nusc.image_annotations))
    return {
        "export keys missing from image_annotations.json": sorted(keys - ours),
        "records": total,
        "past the image": past,
        "past share": past / n,
        "wholly outside": outside,
        "outside share": outside / n,
        "image size": f"{db.nusc.sample_data[0]['width']}x{db.nusc.sample_data[0]['height']}",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataroot", type=Path)
    parser.add_argument("--version", default=None)
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    db = CoUAVs(args.dataroot, args.version)
    with tempfile.TemporaryDirectory() as tmp:
        results = {
            "dataset": f"{db.dataroot} ({db.version}): {len(db.nusc.scene)} scenes, "
            f"{len(db.nusc.sample)} samples, {len(db.nusc.sample_data)} images",
            "functions": function_outcomes(db, Path(tmp)),
            "get_sample_data hidden boxes": hidden_box_share(db),
            "export_2d_annotations_as_json": export_2d_clipping(db),
        }
    json.dump(results, sys.stdout, indent=2)
    print()
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
