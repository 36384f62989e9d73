"""Tests of devkit/layouts.py: the public releases' layouts read back in our frames.

- cop-uavs: our dataset exported by ``cpuav export --layout cop-uavs`` and read back equals the
  source (poses, boxes, visibility, splits).
- uav3d: a fixture written here from UAV3D's public description (CARLA camera global poses in
  calibrated_sensor, ``CAMERA_<DIR>_id_<k>`` channels, no splits or extension tables) loads; its
  boxes project where CARLA's own camera matrix (the converter's ``get_matrix``, written out
  below) puts them; it trains 2 steps and evaluates.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from coperception_uavs.cli import main
from coperception_uavs.core import geometry
from devkit import export_layout, layouts
from devkit.dataset import CoUAVs

FLIP_Y = np.diag([1.0, -1.0, 1.0])


# --------------------------------------------------------------------------- cop-uavs
@pytest.fixture(scope="module")
def exported(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cop") / "export"
    export_layout.export(tiny_dataset, out, layout="cop-uavs")
    return out


def test_cop_uavs_export_reads_back_equal(tiny_dataset: Path, exported: Path) -> None:
    source = CoUAVs(tiny_dataset)
    (version,) = (p.name for p in exported.iterdir() if p.name.startswith("v1.0"))
    copy = CoUAVs(exported, version)
    assert (source.layout, copy.layout) == ("couavs", "cop-uavs")
    names = json.loads((copy.table_root / layouts.EXPORT_FILE).read_text())["scenes"]
    for split in ("train", "val", "test"):
        assert sorted(names[n] for n in copy.split(split)) == sorted(source.split(split))
    for new, old in names.items():
        samples = copy.samples(new)
        assert samples == source.samples(old)
        for token in samples:
            _assert_agents_equal(source.agents(token), copy.agents(token))
            _assert_boxes_equal(source.boxes(token), copy.boxes(token))


def _assert_agents_equal(expected, actual) -> None:
    assert [a.uav for a in actual] == [a.uav for a in expected]
    for a, b in zip(expected, actual, strict=True):
        np.testing.assert_allclose(b.ego_to_global, a.ego_to_global, atol=1e-6)
        assert list(b.cameras) == list(a.cameras)
        for direction, view in a.cameras.items():
            other = b.cameras[direction]
            np.testing.assert_allclose(other.cam_to_global, view.cam_to_global, atol=1e-6)
            np.testing.assert_allclose(other.cam_to_ego, view.cam_to_ego, atol=1e-6)
            np.testing.assert_array_equal(other.intrinsic, view.intrinsic)
            assert other.image_path.read_bytes() == view.image_path.read_bytes()


def _assert_boxes_equal(expected, actual) -> None:
    assert [b.token for b in actual] == [b.token for b in expected]
    for a, b in zip(expected, actual, strict=True):
        np.testing.assert_allclose(b.center, a.center, atol=1e-6)
        np.testing.assert_allclose(b.wlh, a.wlh)
        np.testing.assert_allclose(b.rotation_matrix, a.rotation_matrix, atol=1e-6)
        assert (b.name, b.visibility_token, b.instance_token) == (
            a.name,
            a.visibility_token,
            a.instance_token,
        )


def test_stats_of_an_export_names_what_is_unavailable(
    exported: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(["stats", str(exported)]) == 0
    out = capsys.readouterr().out
    assert "layout cop-uavs" in out
    (line,) = [x for x in out.splitlines() if x.startswith("unavailable")]
    assert "per-camera 2D boxes" in line and "BEV semantic maps" in line
    assert "collaboration potential:" not in out.replace(line, "")


def test_a_named_layout_that_does_not_exist_is_one_line(exported: Path, capsys) -> None:
    assert main(["stats", str(exported), "--layout", "kitti"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


# --------------------------------------------------------------------------- uav3d
def carla_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """UAV3D's converter's ``get_matrix`` (CARLA's transform), angles in radians."""
    cy, sy, cr, sr = math.cos(yaw), math.sin(yaw), math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.array(
        [
            [cp * cy, cy * sp * sr - sy * cr, -cy * sp * cr - sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, -sy * sp * cr + cy * sr],
            [sp, -cp * sr, cp * cr],
        ]
    )


def carla_quaternion(m: np.ndarray) -> list[float]:
    """The stored quaternion (standard x-y-z Euler of CARLA's roll, pitch, yaw) of a CARLA
    rotation matrix ``m``, found by solving ``get_matrix`` for its angles (a nadir camera, pitch
    -90 deg, with yaw 0 and the turn in roll, as transforms3d decomposes it)."""
    pitch = math.asin(np.clip(m[2, 0], -1.0, 1.0))
    if abs(math.cos(pitch)) < 1e-6:
        roll, yaw = math.atan2(m[1, 2], m[1, 1]), 0.0
    else:
        roll, yaw = math.atan2(-m[2, 1], m[2, 2]), math.atan2(m[1, 0], m[0, 0])
    np.testing.assert_allclose(carla_matrix(roll, pitch, yaw), m, atol=1e-9)
    q = geometry.matrix_to_quat(geometry.rpy_to_matrix(roll, pitch, yaw))
    return [float(v) for v in q]


#: CARLA camera body (forward, right, up) -> OpenCV: (right, -up, forward).
BODY_TO_OPENCV = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def write_uav3d(source: Path, out: Path) -> None:
    """A UAV3D-layout copy of our dataset: CARLA world = ours with y negated."""
    ds = CoUAVs(source)
    tables = {
        n: json.loads((ds.table_root / f"{n}.json").read_text())
        for n in export_layout.NUSCENES_TABLES
    }
    for sensor in tables["sensor"]:
        sensor["channel"] = sensor["channel"].replace("CAM_", "CAMERA_")
    views = {
        v.sample_data_token: v
        for s in tables["sample"]
        for a in ds.agents(s["token"])
        for v in a.cameras.values()
    }
    calibrated, sensor_of = [], {c["token"]: c["sensor_token"] for c in tables["calibrated_sensor"]}
    for sd in tables["sample_data"]:
        pose = views[sd["token"]].cam_to_global
        carla = FLIP_Y @ pose[:3, :3] @ BODY_TO_OPENCV
        calibrated.append(
            {
                "token": "cs" + sd["token"],
                "sensor_token": sensor_of[sd["calibrated_sensor_token"]],
                "translation": (FLIP_Y @ pose[:3, 3]).tolist(),
                "rotation": carla_quaternion(carla),
                "camera_intrinsic": views[sd["token"]].intrinsic.tolist(),
            }
        )
        sd["calibrated_sensor_token"] = "cs" + sd["token"]
        sd["ego_pose_token"] = "unused"
        channel = views[sd["token"]].channel.replace("CAM_", "CAMERA_")
        sd["filename"] = f"sweeps/town_row1/{channel}/{sd['token']}.png"
        (out / sd["filename"]).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out / sd["filename"]), cv2.imread(str(views[sd["token"]].image_path)))
    tables["calibrated_sensor"] = calibrated
    tables["map"] = [
        {
            "token": "map",
            "category": "semantic_prior",
            "filename": "maps/town.png",
            "log_tokens": [r["token"] for r in tables["log"]],
        }
    ]
    (out / "maps").mkdir(parents=True)
    cv2.imwrite(str(out / "maps" / "town.png"), np.zeros((4, 4), np.uint8))
    tables["ego_pose"] = [
        {
            "token": "unused",
            "timestamp": 0,
            "rotation": [1, 0, 0, 0],
            "translation": [999.0, 999.0, 999.0],
        }
    ]
    for ann in tables["sample_annotation"]:
        rotation = FLIP_Y @ geometry.quat_to_matrix(np.asarray(ann["rotation"])) @ FLIP_Y
        ann["translation"] = (FLIP_Y @ np.asarray(ann["translation"])).tolist()
        ann["rotation"] = carla_quaternion(rotation)
        ann["visibility_token"] = ""
    for k, scene in enumerate(tables["scene"]):
        scene["name"] = f"scene_{(0, 1, 11)[k]:04d}"  # train, val, test by UAV3D's rule
        scene["description"] = "UAV3D"
    (out / "v1.0-trainval").mkdir(parents=True)
    for name, records in tables.items():
        (out / "v1.0-trainval" / f"{name}.json").write_text(json.dumps(records))


@pytest.fixture(scope="module")
def uav3d(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("uav3d") / "UAV3D"
    write_uav3d(tiny_dataset, out)
    return out


def test_uav3d_loads_in_our_frames(tiny_dataset: Path, uav3d: Path) -> None:
    ds = CoUAVs(uav3d)
    assert ds.layout == "uav3d"
    assert (ds.split("train"), ds.split("val"), ds.split("test")) == (
        ["scene_0000"],
        ["scene_0001"],
        ["scene_0011"],
    )
    source = CoUAVs(tiny_dataset)
    sample = ds.samples("scene_0001")[1]
    boxes = ds.boxes(sample)
    _assert_boxes_equal_in_place(source.boxes(sample), boxes)
    assert {b.visibility_token for b in boxes} == {"4"}  # UAV3D has none: all visible
    raw = json.loads((ds.table_root / "sample_annotation.json").read_text())
    raw_of = {a["token"]: a for a in raw}
    calib = {
        c["token"]: c for c in json.loads((ds.table_root / "calibrated_sensor.json").read_text())
    }
    sd_raw = {s["token"]: s for s in json.loads((ds.table_root / "sample_data.json").read_text())}
    for agent in ds.agents(sample):
        for view in agent.cameras.values():
            c = calib[sd_raw[view.sample_data_token]["calibrated_sensor_token"]]
            _assert_projects_as_carla(view, c, [raw_of[b.token] for b in boxes])


def _assert_boxes_equal_in_place(expected, actual) -> None:
    assert [b.token for b in actual] == [b.token for b in expected]
    for a, b in zip(expected, actual, strict=True):
        np.testing.assert_allclose(b.center, a.center, atol=1e-6)
        np.testing.assert_allclose(b.rotation_matrix, a.rotation_matrix, atol=1e-6)


def transforms3d_sxyz(m: np.ndarray) -> tuple[float, float, float]:
    """transforms3d's ``mat2euler(m, 'sxyz')`` (the converter's ``quat2euler``), written out."""
    cy = math.hypot(m[0, 0], m[1, 0])
    if cy > 1e-6:
        return math.atan2(m[2, 1], m[2, 2]), math.atan2(-m[2, 0], cy), math.atan2(m[1, 0], m[0, 0])
    return math.atan2(-m[1, 2], m[1, 1]), math.atan2(-m[2, 0], cy), 0.0


def _assert_projects_as_carla(view, calib: dict, raw_boxes: list[dict]) -> None:
    """Box centres in CARLA's world projected with CARLA's matrix land where ours put them."""
    roll, pitch, yaw = transforms3d_sxyz(geometry.quat_to_matrix(np.asarray(calib["rotation"])))
    world_from_body = carla_matrix(roll, pitch, yaw)
    k = np.asarray(calib["camera_intrinsic"])
    for ann in raw_boxes:
        body = world_from_body.T @ (np.asarray(ann["translation"]) - calib["translation"])
        cam = BODY_TO_OPENCV @ body
        ours = np.linalg.inv(view.cam_to_global) @ np.append(FLIP_Y @ ann["translation"], 1.0)
        np.testing.assert_allclose(ours[:3], cam, atol=1e-6)
        if cam[2] > 1:
            np.testing.assert_allclose(
                geometry.project_points(k, ours[None, :3]),
                geometry.project_points(k, cam[None]),
                atol=1e-6,
            )


def test_uav3d_trains_two_steps_and_evaluates_from_the_cli(
    uav3d: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from coperception_uavs.core.io import write_json
    from model.config import run_config_to_dict
    from tests.model.conftest import small_run_config

    config = tmp_path / "small.yaml"  # JSON is YAML
    write_json(config, run_config_to_dict(small_run_config(steps=2)))
    run, evaldir = tmp_path / "run", tmp_path / "eval"
    common = ["--data", str(uav3d), "--layout", "uav3d", "--device", "cpu"]
    assert main(["train", *common, "--out", str(run), "--config", str(config)]) == 0
    out = capsys.readouterr().out
    assert f"dataset {uav3d}: layout uav3d (named)" in out and "trained 2 steps" in out
    sweep = ["--budgets", "1", "--rounds", "1", "--loc-noise", "0", "--no-smoothing-sweep"]
    assert main(["evaluate", *common, "--checkpoint", str(run), "--out", str(evaldir), *sweep]) == 0
    assert f"dataset {uav3d}: layout uav3d (named)" in capsys.readouterr().out
    row, control = json.loads((evaldir / "results.json").read_text())["rows"]
    assert row["method"] == "where2comm"
    assert (control["budget"], control["rounds"]) == (0.0, 1)  # its zero-budget control
    ds = CoUAVs(uav3d)
    (written,) = (evaldir / "predictions").glob("*/*.json")
    tokens = json.loads(written.read_text())["results"]
    assert set(tokens) == set(ds.samples("scene_0001"))


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_a_wrong_layout_name_stops_train_and_evaluate_in_one_line(
    uav3d: Path, tmp_path: Path, capsys: pytest.CaptureFixture, command: str
) -> None:
    target = ["--out", str(tmp_path / "out")]
    if command == "evaluate":
        target += ["--checkpoint", str(tmp_path / "missing")]
    assert main([command, "--data", str(uav3d), "--layout", "kitti", *target]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown layout 'kitti'" in err
    assert not (tmp_path / "out").exists()
