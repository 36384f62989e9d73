"""Tests of devkit/export_layout.py: ``cpuav export --layout cop-uavs`` on the tiny dataset.

The exported copy is read here the way the public DVDET / Where2comm-UAV loader reads it
(github.com/PhyllisH/DVDET, src/tools/transformation.py: ``global_points_to_image``,
``get_vehicle_coord``), re-implemented independently below, and the source is read the standard
nuScenes way (ego_pose ∘ calibrated_sensor, as UCDNet's coUAV_converter.py does).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.geometry_utils import transform_matrix, view_points
from PIL import Image
from pyquaternion import Quaternion

from coperception_uavs.cli import main
from coperception_uavs.core import schema
from coperception_uavs.core.errors import DatasetError
from devkit import export_layout
from devkit.dataset import CoUAVs
from tests.devkit.same_reading import assert_agents_equal, assert_boxes_equal

#: Our global frame (east, north, up) -> the loader's (north, east, up), as documented.
SWAP_XY = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- the loader's reading
def dvdet_world_to_camera(calib: dict) -> tuple[np.ndarray, np.ndarray]:
    """(R, t') with p_cam = R (p_global - t'): DVDET's global_points_to_image, step by step."""
    position = np.array(calib["translation"], dtype=float)
    position[2] = -position[2]  # "in airsim coordinate system, +Z is down"
    rotation = list(calib["rotation"])
    rotation[3] = -rotation[3]
    reverse = np.eye(3)
    reverse[0, 0] = -1
    r = reverse @ Quaternion([0.5, -0.5, 0.5, -0.5]).rotation_matrix.T
    return r @ Quaternion(rotation).rotation_matrix, position


def dvdet_cam_to_global(calib: dict) -> np.ndarray:
    """<4, 4> camera (OpenCV) -> the loader's global frame, inverted from its projection."""
    r, t = dvdet_world_to_camera(calib)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = r.T, t
    return pose


def dvdet_project(points: np.ndarray, calib: dict, k: np.ndarray) -> np.ndarray:
    """<3, n> pixels (x, y, 1) of global points <3, n> in front of the camera, as DVDET does."""
    r, t = dvdet_world_to_camera(calib)
    cam = r @ (points - t[:, None])
    cam = cam[:, cam[2] > 0]
    pix = k @ cam
    return pix / pix[2:3]


def dvdet_box_corners(ann: dict) -> np.ndarray:
    """<3, 8> corners of a sample_annotation, as DVDET's get_vehicle_coord builds them."""
    width, length, height = ann["size"]
    l2, w2, h2 = length / 2, width / 2, height / 2
    signs = [(sx, sy, sz) for sz in (-1, 1) for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
    local = np.array([[sx * l2, sy * w2, sz * h2, 1.0] for sx, sy, sz in signs]).T  # [4, 8]
    yaw, pitch, roll = Quaternion(ann["rotation"]).yaw_pitch_roll
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    m = np.eye(4)
    m[:3, 3] = ann["translation"]
    m[:3, :3] = [
        [cp * cy, cy * sp * sr - sy * cr, -cy * sp * cr - sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, -sy * sp * cr + cy * sr],
        [sp, -cp * sr, cp * cr],
    ]
    return (m @ local)[:3]


def nuscenes_cam_to_global(nusc: NuScenes, sd: dict) -> np.ndarray:
    """<4, 4> camera -> global the standard nuScenes way: ego_pose ∘ calibrated_sensor."""
    calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    ego = nusc.get("ego_pose", sd["ego_pose_token"])
    return transform_matrix(ego["translation"], Quaternion(ego["rotation"])) @ transform_matrix(
        calib["translation"], Quaternion(calib["rotation"])
    )


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def source(tiny_dataset: Path) -> CoUAVs:
    return CoUAVs(tiny_dataset)


@pytest.fixture(scope="module")
def exported(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "cop-uavs"
    summary = export_layout.export(tiny_dataset, out, layout="cop-uavs")
    assert summary.out == out and summary.versions == ("v1.0-40m-group",)
    return out


@pytest.fixture(scope="module")
def loader_nusc(exported: Path) -> NuScenes:
    return NuScenes("v1.0-40m-group", str(exported), verbose=False)


def _old_name(exported: Path, version: str) -> dict[str, str]:
    return json.loads((exported / version / export_layout.EXPORT_FILE).read_text())["scenes"]


def _exported_calib(loader_nusc: NuScenes, sd: dict) -> dict:
    """The exported calibrated_sensor of source sample_data ``sd`` (matched by file name)."""
    by_filename = {r["filename"]: r for r in loader_nusc.sample_data}
    return loader_nusc.get(
        "calibrated_sensor", by_filename[sd["filename"]]["calibrated_sensor_token"]
    )


# --------------------------------------------------------------------------- poses
def test_same_camera_poses_from_both_layouts(source: CoUAVs, loader_nusc: NuScenes) -> None:
    """Every camera: ours (ego_pose ∘ calibrated_sensor) == the loader's reading of the export."""
    assert len(loader_nusc.sample_data) == len(source.nusc.sample_data) == 90
    for sd in source.nusc.sample_data:
        ours = nuscenes_cam_to_global(source.nusc, sd)
        loader = dvdet_cam_to_global(_exported_calib(loader_nusc, sd))
        back = np.eye(4)
        back[:3] = SWAP_XY.T @ loader[:3]
        np.testing.assert_allclose(back, ours, atol=1e-6)
        assert np.linalg.det(loader[:3, :3]) == pytest.approx(-1.0)  # its frame is a reflection
    view = source.agents(source.samples(source.flights[0].name)[0])[1].cameras["FRONT"]
    ours = nuscenes_cam_to_global(
        source.nusc, source.nusc.get("sample_data", view.sample_data_token)
    )
    np.testing.assert_allclose(view.cam_to_global, ours, atol=1e-9)


def test_ego_pose_is_the_airsim_body_pose(source: CoUAVs, loader_nusc: NuScenes) -> None:
    """ego_pose: body (forward, right, down) -> NED; NED = (our y, our x, -our z)."""
    exported_sd = {r["filename"]: r for r in loader_nusc.sample_data}
    ned_from_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    frd_to_flu = np.diag([1.0, -1.0, -1.0])
    for sd in source.nusc.sample_data[::7]:
        ours = source.nusc.get("ego_pose", sd["ego_pose_token"])
        theirs = loader_nusc.get("ego_pose", exported_sd[sd["filename"]]["ego_pose_token"])
        r_ours = Quaternion(ours["rotation"]).rotation_matrix
        np.testing.assert_allclose(
            Quaternion(theirs["rotation"]).rotation_matrix,
            ned_from_enu @ r_ours @ frd_to_flu,
            atol=1e-8,
        )
        t = ours["translation"]
        np.testing.assert_allclose(theirs["translation"], [t[1], t[0], -t[2]], atol=1e-8)
        assert theirs["translation"][2] < -30  # 40 m flights: z down in NED


def test_box_corners_and_pixels_agree(source: CoUAVs, loader_nusc: NuScenes) -> None:
    """The loader's corners of each exported box are ours in its frame; projected through its
    reading of the exported camera they land on the pixels our devkit reading gives."""
    checked = 0
    for sample in source.nusc.sample[::2]:
        for box, ann_token in zip(source.boxes(sample["token"]), sample["anns"], strict=True):
            ann = loader_nusc.get("sample_annotation", ann_token)
            theirs = dvdet_box_corners(ann)
            ours = SWAP_XY @ box.corners()
            gaps = np.linalg.norm(theirs[:, :, None] - ours[:, None, :], axis=0)  # [8, 8]
            assert gaps.min(axis=1).max() < 1e-6
        for sd_token in list(sample["data"].values())[::3]:
            calib = _exported_calib(loader_nusc, source.nusc.get("sample_data", sd_token))
            k = np.array(calib["camera_intrinsic"])
            _, cam_boxes, _ = source.nusc.get_sample_data(sd_token)
            for cam_box in cam_boxes:
                corners_cam = cam_box.corners()
                if (corners_cam[2] <= 0.1).any():
                    continue
                ann = loader_nusc.get("sample_annotation", cam_box.token)
                theirs = dvdet_project(dvdet_box_corners(ann), calib, k)
                ours = view_points(corners_cam, k, normalize=True)
                assert theirs.shape == (3, 8)
                np.testing.assert_allclose(
                    np.sort(theirs[:2], axis=1), np.sort(ours[:2], axis=1), atol=1e-4
                )
                checked += 1
    assert checked > 50


def test_yaw_and_size_convention(loader_nusc: NuScenes, source: CoUAVs) -> None:
    """Hand-computed: a heading of yaw θ (from east, anticlockwise) becomes 90° − θ from north."""
    ann = source.nusc.sample_annotation[0]
    theta = Quaternion(ann["rotation"]).yaw_pitch_roll[0]
    exported = loader_nusc.get("sample_annotation", ann["token"])
    phi = Quaternion(exported["rotation"]).yaw_pitch_roll[0]
    assert np.cos(phi) == pytest.approx(np.sin(theta), abs=1e-8)
    assert np.sin(phi) == pytest.approx(np.cos(theta), abs=1e-8)
    assert exported["size"] == ann["size"]
    x, y, z = ann["translation"]
    assert exported["translation"] == pytest.approx([y, x, z], abs=1e-8)


# --------------------------------------------------------------------------- tables and files
def test_tables_names_and_splits(source: CoUAVs, exported: Path, loader_nusc: NuScenes) -> None:
    old = _old_name(exported, "v1.0-40m-group")
    assert [s["name"] for s in loader_nusc.scene] == ["scene_0", "scene_1", "scene_2"]
    assert [old[s["name"]] for s in loader_nusc.scene] == [f.name for f in source.flights]
    splits = json.loads((exported / "v1.0-40m-group" / "splits.json").read_text())
    for split in ("train", "val", "test"):
        assert [old[n] for n in splits[split]] == source.split(split)
    assert len(loader_nusc.sample_annotation) == len(source.nusc.sample_annotation)
    assert len(loader_nusc.calibrated_sensor) == len(loader_nusc.sample_data) == 90
    assert not list(exported.glob(".*"))  # no staging folder left, nothing hidden


def test_pictures_linked_and_seg_recoloured(tiny_dataset: Path, exported: Path) -> None:
    def segmentation(image: Path) -> np.ndarray:
        return np.asarray(Image.open(image.with_name(image.stem + "_seg.png")))

    images = sorted((tiny_dataset / "samples" / "CAM_BOTTOM_id_0").glob("*.jpg"))
    vehicle_ids = list(schema.VEHICLE_SEMANTIC_IDS)
    image = next(i for i in images if np.isin(segmentation(i), vehicle_ids).any())
    relative = image.relative_to(tiny_dataset)
    assert os.stat(exported / relative).st_ino == os.stat(image).st_ino
    seg = relative.with_name(relative.stem + "_seg.png")
    ids_src = segmentation(image)
    ids_out = np.asarray(Image.open(exported / seg))
    np.testing.assert_array_equal(ids_out, ids_src)
    vehicle = np.isin(ids_src, list(schema.VEHICLE_SEMANTIC_IDS))
    assert vehicle.any()
    bgr_src, bgr_out = cv2.imread(str(tiny_dataset / seg)), cv2.imread(str(exported / seg))
    assert (bgr_out[vehicle] == [229, 90, 95]).all()
    np.testing.assert_array_equal(bgr_out[~vehicle], bgr_src[~vehicle])


def test_one_version_per_altitude(tiny_copy: Path, tmp_path: Path) -> None:
    """Flights at another altitude go to their own ``v1.0-<h>m-group`` folder."""
    (version,) = [p.parent for p in tiny_copy.glob("*/scene.json")]
    scenes = json.loads((version / "scene.json").read_text())
    scenes[2]["description"] = scenes[2]["description"].replace("altitude=40", "altitude=60")
    (version / "scene.json").write_text(json.dumps(scenes))
    out = tmp_path / "by-altitude"
    summary = export_layout.export(tiny_copy, out)
    assert summary.versions == ("v1.0-40m-group", "v1.0-60m-group")
    low = NuScenes("v1.0-40m-group", str(out), verbose=False)
    high = NuScenes("v1.0-60m-group", str(out), verbose=False)
    assert [s["name"] for s in low.scene] == ["scene_0", "scene_1"]
    assert [s["name"] for s in high.scene] == ["scene_2"]
    assert len(low.sample) + len(high.sample) == 9
    assert {m["log_tokens"][0] for m in high.map} == {high.log[0]["token"]}
    assert set(_old_name(out, "v1.0-60m-group").values()) == {scenes[2]["name"]}


# --------------------------------------------------------------------------- refusals and faults
def test_refusals(tiny_dataset: Path, tmp_path: Path) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(DatasetError, match="not an empty directory"):
        export_layout.export(tiny_dataset, tmp_path / "full")
    with pytest.raises(DatasetError, match="overlaps the dataset"):
        export_layout.export(tiny_dataset, tiny_dataset / "inside")
    with pytest.raises(DatasetError, match="unknown layout 'nope'"):
        export_layout.export(tiny_dataset, tmp_path / "x", layout="nope")
    assert not (tmp_path / "x").exists()


def test_failure_leaves_nothing(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A failure half-way (here the 5th seg file) leaves neither the output nor a staging folder."""
    calls = {"n": 0}
    recolour = export_layout._recolour_seg

    def failing(src: Path, dst: Path) -> None:
        calls["n"] += 1
        if calls["n"] == 5:
            raise OSError(28, "No space left on device")
        recolour(src, dst)

    monkeypatch.setattr(export_layout, "_recolour_seg", failing)
    with pytest.raises(OSError, match="No space left"):
        export_layout.export(tiny_dataset, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- CLI
def test_cli_export(tiny_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "cli"
    assert main(["export", str(tiny_dataset), "--out", str(out), "--layout", "cop-uavs"]) == 0
    assert "exported 3 flights" in capsys.readouterr().out
    assert (out / "v1.0-40m-group" / "calibrated_sensor.json").is_file()
    root = str(tiny_dataset)
    for argv, message in (
        ([root, "--out", str(out), "--layout", "cop-uavs"], "not an empty"),
        ([root, "--out", str(tmp_path / "b"), "--layout", "x"], "unknown layout"),
        ([str(tmp_path / "none"), "--out", str(tmp_path / "c"), "--layout", "cop-uavs"], "not a"),
        ([root, "--layout", "cop-uavs"], "--out"),
    ):
        assert main(["export", *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1


# --------------------------------------------------------------------------- every pair of layouts
#: The fixture of a dataset in each layout that the reading side understands.
SOURCES = {"couavs": "tiny_dataset", "cop-uavs": "cop_uavs_copy", "uav3d": "uav3d_copy"}
#: (read, written) pairs refused: uav3d has no _seg.png (cop-uavs needs them); only ours has the
#: per-camera 2D boxes of COCO.
REFUSED = {("uav3d", "cop-uavs"): "_seg.png", ("cop-uavs", "coco"): "2D", ("uav3d", "coco"): "2D"}


@pytest.mark.parametrize("written", sorted(export_layout.LAYOUTS))
@pytest.mark.parametrize("read", sorted(SOURCES))
def test_export_from_every_readable_layout_to_every_writable_one_is_exact_or_refused(
    read: str, written: str, request, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Read back, the copy equals the source as the devkit reads it (poses, boxes, splits), or
    the export is refused with exit 2 in one line and nothing written."""
    root = request.getfixturevalue(SOURCES[read])
    out = tmp_path / "out"
    status = main(["export", str(root), "--layout", written, "--out", str(out)])
    err = capsys.readouterr().err
    if (read, written) in REFUSED:
        assert status == 2 and err.count("\n") == 1 and REFUSED[read, written] in err
        assert list(tmp_path.iterdir()) == []
        return
    assert status == 0
    source = CoUAVs(root)
    if written == "coco":
        images = [json.loads(p.read_text()) for p in (out / "annotations").glob("*.json")]
        assert sum(len(c["images"]) for c in images) == len(source.nusc.sample_data)
        return
    (version,) = (p.name for p in out.iterdir() if p.name.startswith("v1.0"))
    copy = CoUAVs(out, version)
    names = _old_name(out, version)
    for split in ("train", "val", "test"):
        assert sorted(names[n] for n in copy.split(split)) == sorted(source.split(split))
    for new, old in names.items():
        assert copy.samples(new) == source.samples(old)
        for token in copy.samples(new):
            assert_agents_equal(source.agents(token), copy.agents(token))
            assert_boxes_equal(source.boxes(token), copy.boxes(token))
