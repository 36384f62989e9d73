"""Tests of devkit/layouts.py: the public releases' layouts read back in our frames.

- cop-uavs: our dataset exported by ``cpuav export --layout cop-uavs`` and read back equals the
  source (poses, boxes, visibility, splits).
- uav3d: the tiny dataset in UAV3D's own layout (tests/devkit/uav3d_fixture.py: CARLA camera
  global poses in calibrated_sensor, ``CAMERA_<DIR>_id_<k>`` channels, no splits or extension
  tables) loads; its boxes project where CARLA's own camera matrix (the converter's
  ``get_matrix``) puts them; its CARLA blueprint categories read as ``vehicle.car`` and an unknown
  one is dropped with a warning that counts its boxes; it trains 2 steps and evaluates.
- a named layout that the data contradict stops every command in one line.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from coperception_uavs.cli import main
from coperception_uavs.core import geometry
from coperception_uavs.core.errors import DatasetError
from devkit import layouts
from devkit.dataset import CoUAVs
from tests.devkit.same_reading import assert_agents_equal, assert_boxes_equal
from tests.devkit.uav3d_fixture import (
    BLUEPRINTS,
    BODY_TO_OPENCV,
    FLIP_Y,
    VERSION,
    carla_matrix,
    transforms3d_sxyz,
)


# --------------------------------------------------------------------------- cop-uavs
@pytest.fixture(scope="module")
def exported(cop_uavs_copy: Path) -> Path:
    return cop_uavs_copy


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
            assert_agents_equal(source.agents(token), copy.agents(token))
            assert_boxes_equal(source.boxes(token), copy.boxes(token))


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
@pytest.fixture(scope="module")
def uav3d(uav3d_copy: Path) -> Path:
    return uav3d_copy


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


def test_uav3d_categories_read_as_the_detection_classes(tiny_dataset: Path, uav3d: Path) -> None:
    """Every CARLA ``vehicle.*`` blueprint reads as ``vehicle.car``, as UAV3D's converter maps
    them all to its one class; the boxes stay those of the source."""
    raw = {c["name"] for c in json.loads((uav3d / VERSION / "category.json").read_text())}
    assert raw == set(BLUEPRINTS.values())
    ds, source = CoUAVs(uav3d), CoUAVs(tiny_dataset)
    for token in ds.samples("scene_0000"):
        assert {b.name for b in ds.boxes(token)} == {"vehicle.car"}
        assert [b.token for b in ds.boxes(token)] == [b.token for b in source.boxes(token)]


def test_an_unknown_uav3d_category_is_dropped_with_a_warning_that_counts_its_boxes(
    uav3d: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    copy = tmp_path / "uav3d"
    shutil.copytree(uav3d, copy)
    categories = json.loads((copy / VERSION / "category.json").read_text())
    categories[0]["name"] = "static.prop.streetbarrier"
    (copy / VERSION / "category.json").write_text(json.dumps(categories))
    instances = json.loads((copy / VERSION / "instance.json").read_text())
    mine = {i["token"] for i in instances if i["category_token"] == categories[0]["token"]}
    anns = json.loads((copy / VERSION / "sample_annotation.json").read_text())
    dropped = {a["token"] for a in anns if a["instance_token"] in mine}
    assert dropped
    with caplog.at_level(logging.WARNING, logger="devkit.layouts"):
        ds = CoUAVs(copy)
    (warning,) = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert warning.startswith(f"{len(dropped)} UAV3D boxes dropped")
    assert f"static.prop.streetbarrier ({len(dropped)})" in warning
    kept = [b.token for s in ds.nusc.sample for b in ds.boxes(s["token"])]
    assert len(kept) == len(anns) - len(dropped) and not dropped & set(kept)


def _assert_boxes_equal_in_place(expected, actual) -> None:
    assert [b.token for b in actual] == [b.token for b in expected]
    for a, b in zip(expected, actual, strict=True):
        np.testing.assert_allclose(b.center, a.center, atol=1e-6)
        np.testing.assert_allclose(b.rotation_matrix, a.rotation_matrix, atol=1e-6)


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


# --------------------------------------------------------------------------- a named layout is checked
@pytest.mark.parametrize(
    ("dataset", "named", "detected", "why"),
    [
        ("tiny_dataset", "uav3d", "couavs", "our extension table"),
        ("tiny_dataset", "cop-uavs", "couavs", "our extension table"),
        ("cop_uavs_copy", "couavs", "cop-uavs", "export.json"),
        ("cop_uavs_copy", "uav3d", "cop-uavs", "export.json"),
        ("uav3d_copy", "cop-uavs", "uav3d", "CAMERA_*"),
    ],
)
def test_a_named_layout_that_the_data_contradict_stops_stats_in_one_line(
    dataset: str, named: str, detected: str, why: str, request, capsys
) -> None:
    root = request.getfixturevalue(dataset)
    assert main(["stats", str(root), "--layout", named]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"--layout {named} contradicts" in err and f"detected {detected}" in err and why in err


def test_a_layout_the_data_contradict_stops_train_before_any_file_is_written(
    cop_uavs_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    argv = ["train", "--data", str(cop_uavs_copy), "--layout", "couavs", "--out", str(run)]
    assert main([*argv, "--device", "cpu"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "detected cop-uavs" in err
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []  # nothing written in the run


def test_a_layout_the_data_contradict_stops_evaluate_before_the_checkpoint_is_read(
    uav3d_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    argv = ["evaluate", "--data", str(uav3d_copy), "--layout", "cop-uavs"]
    argv += ["--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "eval")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "detected uav3d" in err and "CAMERA_*" in err
    assert list(tmp_path.iterdir()) == []


def test_the_library_checks_a_named_layout_too(tiny_dataset: Path, uav3d_copy: Path) -> None:
    with pytest.raises(DatasetError, match="detected couavs"):
        CoUAVs(tiny_dataset, layout="uav3d")
    assert CoUAVs(uav3d_copy, layout="uav3d").layout == "uav3d"  # agreeing names pass
