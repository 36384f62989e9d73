"""devkit.visualize: the projections by hand; rendered PNGs, a readable MP4, predictions drawn."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from nuscenes.eval.detection.utils import category_to_detection_name

from coperception_uavs.core import drawing, geometry
from coperception_uavs.core.errors import DatasetError
from devkit import visualize as vis
from devkit.dataset import CoUAVs

K = np.array([[200.0, 0.0, 200.0], [0.0, 200.0, 112.5], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- pure projections
def test_project_box_edges_in_front_of_the_camera():
    corners = geometry.box_corners([0.0, 0.0, 10.0], [2.0, 2.0, 2.0], np.eye(3)).T  # [3, 8]
    segments = vis.project_box_edges(corners, K)
    assert len(segments) == 12
    ends = np.concatenate(segments)
    expected = geometry.project_points(K, corners.T)
    for point in ends:
        assert np.min(np.linalg.norm(expected - point, axis=1)) < 1e-9


def test_project_box_edges_clips_at_the_near_plane():
    behind = geometry.box_corners([0.0, 0.0, -10.0], [2.0, 2.0, 2.0], np.eye(3)).T
    assert vis.project_box_edges(behind, K) == []
    straddling = geometry.box_corners([0.0, 0.0, 0.0], [2.0, 2.0, 2.0], np.eye(3)).T
    segments = vis.project_box_edges(straddling, K)
    assert 0 < len(segments) <= 12
    assert all(np.isfinite(s).all() for s in segments)


def test_camera_footprint_of_a_camera_looking_down():
    # OpenCV camera 20 m above the origin, looking straight down (z_cam = -z_global).
    cam_to_global = geometry.make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 20.0])
    fp = vis.camera_footprint(K, 400, 225, cam_to_global)
    # K gives half-widths 20·200/200 = 20 m and 20·112.5/200 = 11.25 m on the ground.
    assert fp[:, 0].min() == pytest.approx(-20.0) and fp[:, 0].max() == pytest.approx(20.0)
    assert np.abs(fp[:, 1]).max() == pytest.approx(11.25)


def test_bev_and_map_pixels():
    res, rng = 0.5, 10.0
    grid = geometry.Grid(rng, res)
    centre_of_first_cell = np.array([[rng / 2 - res / 2, rng / 2 - res / 2, 0.0]])
    assert vis.bev_pixels(centre_of_first_cell, np.eye(4), grid) == pytest.approx(
        np.array([[0.5, 0.5]])
    )
    # A UAV at (3, 0), 40 m up, heading +90° (forward = global +y) and pitched: the BEV frame
    # keeps the heading only. The point (4, 2) is 2 m ahead and 1 m to the right (left = -1):
    # row = (5 - 2) / 0.5 = 6, column = (5 + 1) / 0.5 = 12; its height does not matter.
    ego = geometry.make_transform(geometry.rot_z(np.pi / 2) @ geometry.rot_y(0.3), [3.0, 0, 40])
    assert vis.bev_pixels(np.array([[4.0, 2.0, 7.0]]), ego, grid) == pytest.approx(
        np.array([[12.0, 6.0]])
    )
    # Map raster: column 0 = west edge, row 0 = north edge.
    town = geometry.Grid(100.0, 0.5, "north_up")
    assert vis.map_pixels(np.array([[-50.0, 50.0], [0.0, 0.0]]), town) == pytest.approx(
        np.array([[0.0, 0.0], [100.0, 100.0]])
    )


def test_bev_pixels_agree_with_the_written_bev_maps(tiny_dataset: Path):
    """The pose-derived BEV frame gives the pixels of each map's own recorded frame (the former
    hand-written arithmetic: global -> recorded BEV frame -> (R/2 - y, R/2 - x) / res)."""
    ds = CoUAVs(tiny_dataset)
    rng = np.random.default_rng(0)
    for token in ds.samples(vis.first_scene(tiny_dataset)):
        for agent in ds.agents(token):
            bev = ds.bev_map(token, agent.uav)
            range_m = bev.classes.shape[0] * bev.resolution_m
            points = agent.ego_to_global[:3, 3] + rng.uniform(-60, 60, (200, 3))
            local = geometry.transform_points(geometry.invert_transform(bev.bev_to_global), points)
            expected = np.stack([range_m / 2 - local[:, 1], range_m / 2 - local[:, 0]], 1)
            grid = geometry.Grid(range_m, bev.resolution_m)
            got = vis.bev_pixels(points, agent.ego_to_global, grid)
            np.testing.assert_allclose(got, expected / bev.resolution_m, atol=1e-6)


def test_bad_predictions_file(tmp_path: Path):
    path = tmp_path / "p.json"
    path.write_text('{"nope": 1}')
    with pytest.raises(DatasetError, match="detection results"):
        vis.load_predictions(path)
    box = {
        "sample_token": "t",
        "translation": [0, 0, 0],
        "size": [1, 2, 1],
        "rotation": [1, 0, 0, 0],
        "velocity": [0, 0],
        "detection_score": 0.5,
        "attribute_name": "",
    }
    for name in ("vehicle.car", None):  # a category, not a nuScenes detection name
        path.write_text(json.dumps({"results": {"t": [box | {"detection_name": name}]}}))
        with pytest.raises(DatasetError, match="detection results"):
            vis.load_predictions(path)
    path.write_text(json.dumps({"results": {"t": [box | {"detection_name": "car"}]}}))
    assert [b.name for b in vis.load_predictions(path)["t"]] == ["car"]


# --------------------------------------------------------------------------- on the tiny dataset
@pytest.fixture(scope="module")
def rendered(
    tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, list[Path]]:
    scene = vis.first_scene(tiny_dataset)
    return scene, vis.render_scene(tiny_dataset, scene, tmp_path_factory.mktemp("render"))


def test_render_writes_pngs_and_video(tiny_dataset: Path, rendered):
    scene, paths = rendered
    n = CoUAVs(tiny_dataset).flight(scene).nbr_samples
    pngs = [p for p in paths if p.suffix == ".png"]
    assert len(pngs) == 2 * n + 1
    for p in pngs:
        image = cv2.imread(str(p))
        assert image is not None and image.shape[0] > 100 and image.shape[1] > 100
    (video,) = [p for p in paths if p.suffix == ".mp4"]
    capture = cv2.VideoCapture(str(video))
    frames = 0
    while capture.read()[0]:
        frames += 1
    assert frames == n
    assert not list(video.parent.glob("*.partial*"))


def test_render_draws_ground_truth_on_the_mosaic(rendered):
    _, paths = rendered
    mosaic = cv2.cvtColor(cv2.imread(str(paths[0])), cv2.COLOR_BGR2RGB)
    green = np.all(mosaic == vis.GT_RGB, axis=-1)
    assert green.sum() > 50


def test_render_with_predictions_draws_them(tiny_dataset: Path, rendered, tmp_path: Path):
    scene, paths = rendered
    ds = CoUAVs(tiny_dataset)
    token = ds.samples(scene)[0]
    results = {
        token: [
            {
                "sample_token": token,
                "translation": list(b.center + [1.5, 0.0, 0.0]),
                "size": list(b.wlh),
                "rotation": list(b.orientation.elements),
                "velocity": [0.0, 0.0],
                "detection_name": category_to_detection_name(b.name),
                "detection_score": 0.9,
                "attribute_name": "",
                "ego": 0,
            }
            for b in ds.boxes(token)
        ]
    }
    pred_file = tmp_path / "pred.json"
    pred_file.write_text(json.dumps({"meta": {}, "results": results}))
    with_preds = vis.render_scene(tiny_dataset, scene, tmp_path / "out", predictions=pred_file)
    before, after = cv2.imread(str(paths[0])), cv2.imread(str(with_preds[0]))
    assert before.shape == after.shape and not np.array_equal(before, after)
    red = np.all(cv2.cvtColor(after, cv2.COLOR_BGR2RGB) == vis.PRED_RGB, axis=-1)
    assert red.sum() > 50
    bev_before, bev_after = cv2.imread(str(paths[1])), cv2.imread(str(with_preds[1]))
    assert not np.array_equal(bev_before, bev_after)


def test_unknown_scene_lists_the_available_ones(tiny_dataset: Path, tmp_path: Path):
    with pytest.raises(DatasetError, match="available: flight-0000"):
        vis.render_scene(tiny_dataset, "no-such-flight", tmp_path)


def test_preview_dataset(tiny_dataset: Path, tmp_path: Path):
    paths = vis.preview_dataset(tiny_dataset, tmp_path)
    assert [p.name for p in paths] == ["rgb_mosaic.png", "semantic_mosaic.png", "bev_maps.png"]
    rgb, sem = (cv2.imread(str(p)) for p in paths[:2])
    assert rgb.shape[1] == sem.shape[1] and sem.shape[0] > rgb.shape[0]  # over its legend
    assert cv2.imread(str(paths[2])) is not None


@pytest.fixture()
def drawn(monkeypatch) -> tuple[list, list]:
    """The labels drawn, (text, box, the canvas's shape), and the legends' entries."""
    labels, legends = [], []
    label, with_legend = drawing.label, drawing.with_legend

    def spy_label(image, text, anchor, *args, **kwargs):
        box = label(image, text, anchor, *args, **kwargs)
        labels.append((text, box, image.shape))
        return box

    def spy_legend(image, entries, *args, **kwargs):
        legends.extend(entries)
        return with_legend(image, entries, *args, **kwargs)

    monkeypatch.setattr(drawing, "label", spy_label)
    monkeypatch.setattr(drawing, "with_legend", spy_legend)
    return labels, legends


def _labelled_inside(labels: list, uavs: list[int]) -> None:
    assert sorted(text for text, *_ in labels) == sorted(f"UAV {u}" for u in uavs)
    for text, (x0, y0, x1, y1), (height, width, _) in labels:
        assert 0 <= x0 < x1 < width and 0 <= y0 < y1 < height, text


def test_bev_panel_labels_every_uav_and_names_its_colours(tiny_dataset: Path, drawn) -> None:
    labels, legend = drawn
    ds = CoUAVs(tiny_dataset)
    token = ds.samples(vis.first_scene(tiny_dataset))[0]
    uavs = [a.uav for a in ds.agents(token)]
    panel = vis.bev_panel(ds, token)
    _labelled_inside(labels, uavs)
    names = {e.name: e for e in legend}
    assert {"ground truth", "roadway"} <= set(names) and "prediction" not in names
    footprints = {names[f"UAV {u} footprints"].rgb for u in uavs}
    assert footprints == {drawing.uav_colour(u) for u in uavs} and len(footprints) == len(uavs)
    assert panel.shape[0] > panel.shape[1]  # the square map over its legend


def test_flight_overview_labels_every_uav_and_shows_its_track(tiny_dataset: Path, drawn) -> None:
    labels, legend = drawn
    ds = CoUAVs(tiny_dataset)
    scene = vis.first_scene(tiny_dataset)
    uavs = [a.uav for a in ds.agents(ds.samples(scene)[0])]
    vis.flight_overview(ds, scene)
    _labelled_inside(labels, uavs)
    names = {e.name for e in legend}
    assert {f"UAV {u}" for u in uavs} <= names and "sidewalk" in names
