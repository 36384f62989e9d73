"""The generated tiny dataset against the official nuscenes-devkit."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest

from tests.conftest import TINY_SEED, tiny_config

matplotlib.use("Agg")

from nuscenes.nuscenes import NuScenes  # noqa: E402
from nuscenes.scripts import export_2d_annotations_as_json as export2d  # noqa: E402
from nuscenes.utils.geometry_utils import view_points  # noqa: E402

from coperception_uavs.core import config  # noqa: E402
from coperception_uavs.core.tokens import make_token  # noqa: E402
from generator.scene.flight import prepare_flight  # noqa: E402


@pytest.fixture(scope="module")
def nusc(tiny_dataset: Path) -> NuScenes:
    return NuScenes(tiny_config().dataset.version, str(tiny_dataset), verbose=False)


@pytest.fixture(scope="module")
def image_annotations(tiny_dataset: Path) -> list[dict]:
    path = tiny_dataset / tiny_config().dataset.version / "image_annotations.json"
    return json.loads(path.read_text())


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union


def test_devkit_loads_every_table(nusc: NuScenes) -> None:
    cfg = tiny_config()
    assert len(nusc.scene) == 3
    assert len(nusc.sample) == 3 * cfg.dataset.samples_per_flight
    assert len(nusc.sample_data) == len(nusc.sample) * cfg.swarm.num_uavs * 5
    assert len(nusc.sample_annotation) > 0
    sample = nusc.sample[0]
    assert len(sample["data"]) == cfg.swarm.num_uavs * 5
    assert {nusc.get("category", i["category_token"])["name"] for i in nusc.instance} <= {
        "vehicle.car",
        "vehicle.truck",
        "vehicle.bus.rigid",
    }


def test_projection_of_fully_visible_vehicles_overlaps_their_tight_box(
    nusc, image_annotations
) -> None:
    checked = 0
    for rec in image_annotations:
        if rec["visible_fraction"] < 0.95 or rec["visible_pixels"] < 200:
            continue
        _, boxes, k = nusc.get_sample_data(
            rec["sample_data_token"], selected_anntokens=[rec["sample_annotation_token"]]
        )
        (box,) = boxes
        corners = view_points(box.corners(), k, normalize=True)[:2]
        sd = nusc.get("sample_data", rec["sample_data_token"])
        width, height = sd["width"], sd["height"]
        if corners.min() < 0 or corners[0].max() > width or corners[1].max() > height:
            continue  # cut by the border: min/max of the corners overstates what is in view
        projected = [
            max(corners[0].min(), 0.0),
            max(corners[1].min(), 0.0),
            min(corners[0].max(), width),
            min(corners[1].max(), height),
        ]
        assert _iou(projected, rec["tight_bbox"]) >= 0.5, rec
        checked += 1
    assert checked >= 5


def test_render_sample_data_writes_every_channel(nusc: NuScenes, tmp_path: Path) -> None:
    sample = nusc.sample[0]
    for channel, token in sample["data"].items():
        out = tmp_path / f"{channel}.png"
        nusc.render_sample_data(token, out_path=str(out), verbose=False)
        assert out.stat().st_size > 0
    matplotlib.pyplot.close("all")


def test_box_velocity_matches_the_true_velocity(nusc: NuScenes) -> None:
    """The devkit's central difference over ±1 sample equals the true velocity wherever finite
    differencing is meaningful, i.e. where the velocity barely changes across the window."""
    cfg = tiny_config()
    dt = cfg.dataset.sample_interval_s
    errors = []
    for spec in config.flight_plan(cfg):
        scene = prepare_flight(cfg, TINY_SEED, spec)
        for s_index, t in enumerate(scene.times_s[1:-1], start=1):
            now = scene.traffic.state(t)
            window = np.stack(
                [scene.traffic.state(t + d).velocity for d in np.linspace(-dt, dt, 9)]
            )
            for i, vehicle in enumerate(scene.traffic.vehicles):
                token = make_token(
                    TINY_SEED, "sample_annotation", spec.index, s_index, vehicle.instance
                )
                if token not in nusc._token2ind["sample_annotation"]:
                    continue
                ann = nusc.get("sample_annotation", token)
                steady = np.ptp(window[:, i], axis=0).max() < 0.2  # all through the window
                if not ann["prev"] or not ann["next"] or not steady:
                    continue
                errors.append(np.linalg.norm(nusc.box_velocity(token)[:2] - now.velocity[i, :2]))
    assert len(errors) >= 10
    assert max(errors) < 0.1, np.sort(errors)[-5:]


@pytest.fixture(scope="module")
def devkit_2d_records(nusc: NuScenes, image_annotations) -> list[dict]:
    """The devkit's export_2d_annotations_as_json records of every camera with one of ours,
    made by its own ``get_2d_boxes`` (clipped to our image size, not its 1600×900)."""
    cfg = tiny_config()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(export2d, "nusc", nusc, raising=False)  # the script reads a module global
        clip = functools.partial(
            export2d.post_process_coords, imsize=(cfg.rig.width, cfg.rig.height)
        )
        patch.setattr(export2d, "post_process_coords", clip)
        return [
            dict(rec)
            for sd_token in sorted({r["sample_data_token"] for r in image_annotations})
            for rec in export2d.get_2d_boxes(sd_token, visibilities=["", "1", "2", "3", "4"])
        ]


def test_image_annotations_carry_every_key_of_the_devkit_export_format(
    image_annotations, devkit_2d_records
) -> None:
    devkit_keys = {key for rec in devkit_2d_records for key in rec}
    assert {"prev", "next", "bbox_corners", "sample_annotation_token"} <= devkit_keys
    for rec in image_annotations:
        assert devkit_keys <= set(rec), devkit_keys - set(rec)


def test_devkit_2d_export_matches_our_records(image_annotations, devkit_2d_records) -> None:
    """Every key the devkit writes holds the devkit's value in our record (``prev``/``next``
    are the vehicle's neighbouring sample_annotations; the box to 1e-6 px)."""
    ours = {(r["sample_data_token"], r["sample_annotation_token"]): r for r in image_annotations}
    compared = 0
    for rec in devkit_2d_records:
        mine = ours.get((rec["sample_data_token"], rec["sample_annotation_token"]))
        if mine is None:  # the devkit also keeps vehicles this camera does not see
            continue
        np.testing.assert_allclose(mine["bbox_corners"], rec["bbox_corners"], atol=1e-6)
        assert {k: mine[k] for k in rec if k != "bbox_corners"} == {
            k: v for k, v in rec.items() if k != "bbox_corners"
        }
        compared += 1
    assert compared == len(image_annotations)
    assert any(r["prev"] for r in image_annotations) and any(r["next"] for r in image_annotations)
