"""devkit.validate: pure checks by hand, a fresh tiny dataset passes, planted corruptions are named,
a broken table is reported once as the root cause."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from coperception_uavs.core.errors import DatasetError
from devkit import validate
from devkit.validate import files
from devkit.validate import values as v


# --------------------------------------------------------------------------- pure checks
def test_quaternion_problem():
    assert v.quaternion_problem([1.0, 0.0, 0.0, 0.0]) is None
    assert v.quaternion_problem(list(np.array([1.0, 2.0, 3.0, 4.0]) / np.sqrt(30))) is None
    assert "unit" in v.quaternion_problem([1.0, 1e-2, 0.0, 0.0])
    assert v.quaternion_problem([1.0 + 5e-7, 0.0, 0.0, 0.0]) is None
    assert v.quaternion_problem([1.0, 0.0, 0.0]) is not None
    assert v.quaternion_problem([float("nan"), 0.0, 0.0, 0.0]) is not None
    assert v.quaternion_problem(None) is not None


def test_field_problem():
    assert v.field_problem(3, int) is None and v.field_problem(3, float) is None
    assert v.field_problem(True, int) == "is bool, expected int"
    assert v.field_problem(None, str) == "is NoneType, expected str"
    assert v.field_problem([1], list) is None


def test_intrinsic_and_size_problems():
    assert v.intrinsic_problem([[400, 0, 400], [0, 400, 225], [0, 0, 1]]) is None
    assert "focal" in v.intrinsic_problem([[-400, 0, 400], [0, 400, 225], [0, 0, 1]])
    assert v.intrinsic_problem([[400, 0], [0, 400]]) is not None
    assert v.size_problem([1.8, 4.5, 1.5]) is None
    assert v.size_problem([1.8, -4.5, 1.5]) is not None
    assert v.size_problem([1.8, 0.0, 1.5]) is not None
    assert v.size_problem([1.8, float("nan"), 1.5]) is not None
    assert v.size_problem([1.8, 4.5]) is not None


@pytest.mark.parametrize(
    "k",
    [
        [[400, 0, 400, 0], [0, 400, 225, 0], [0, 0, 1, 0]],  # 3x4 projection matrix
        [[400, 0, 400], [0, 400, 225]],  # 2x3
        [400, 0, 400, 0, 400, 225, 0, 0, 1],  # flat 9
        [[400, 0, 400], [0, 400], [0, 0, 1]],  # ragged
        [[400, 0, float("inf")], [0, 400, 225], [0, 0, 1]],
        "K",
    ],
)
def test_intrinsic_problem_names_non_3x3_matrices(k):
    assert "3x3" in v.intrinsic_problem(k)


def test_box_inside():
    assert v.box_inside([0, 0, 400, 225], 400, 225)
    assert not v.box_inside([10, 0, 5, 10], 400, 225)  # x2 < x1
    assert not v.box_inside([0, 0, 401, 10], 400, 225)
    assert not v.box_inside([0, 0, 1, 1], 400.0, 225)


def test_escape_problem(tmp_path: Path):
    root, outside = tmp_path / "root", tmp_path / "outside.jpg"
    (root / "samples").mkdir(parents=True)
    outside.write_bytes(b"x")
    (root / "samples" / "real.jpg").write_bytes(b"x")
    (root / "samples" / "inner.jpg").symlink_to(root / "samples" / "real.jpg")
    (root / "samples" / "outer.jpg").symlink_to(outside)
    assert files.escape_problem(root, "samples/real.jpg") is None
    assert files.escape_problem(root, "samples/inner.jpg") is None
    assert "outside DATAROOT" in files.escape_problem(root, "samples/outer.jpg")
    assert "outside DATAROOT" in files.escape_problem(root, "samples/../../outside.jpg")


@pytest.mark.parametrize(
    ("name", "ok"),
    [
        ("samples/CAM_FRONT_id_0/a.jpg", True),
        ("maps/downtown.png", True),
        ("/etc/passwd", False),
        ("samples/../../x.jpg", False),
        ("..", False),
        ("C:/x.jpg", False),
        ("samples\\x.jpg", False),
        ("", False),
        (None, False),
    ],
)
def test_path_problem(name, ok):
    assert (v.path_problem(name) is None) == ok


def _chain(tokens: list[str]) -> list[dict]:
    recs = [{"token": t, "prev": "", "next": "", "timestamp": i} for i, t in enumerate(tokens)]
    for a, b in zip(recs, recs[1:], strict=False):
        a["next"], b["prev"] = b["token"], a["token"]
    return recs


def test_chain_problems_accepts_a_good_chain():
    assert v.chain_problems("sample", _chain(["a", "b", "c"]), "g", first="a", last="c") == []
    assert v.chain_problems("sample", _chain(["a"]), "g", first="a", last="a") == []


def test_chain_problems_names_the_broken_link():
    recs = _chain(["a", "b", "c"])
    recs[1]["next"] = ""  # b no longer points at c, c still points back at b
    problems = v.chain_problems("sample", recs, "g")
    assert any(p.startswith("sample.json: c: prev b does not link back") for p in problems)
    assert any("reaches 2 of 3" in p for p in problems)


def test_chain_problems_ends_order_and_cycles():
    recs = _chain(["a", "b", "c"])
    assert any("recorded first x" in p for p in v.chain_problems("t", recs, "g", first="x"))
    assert any("recorded last b" in p for p in v.chain_problems("t", recs, "g", last="b"))
    recs[2]["timestamp"] = 0
    assert any("timestamps" in p for p in v.chain_problems("t", recs, "g"))
    loop = _chain(["a", "b"])
    loop[0]["prev"], loop[1]["next"] = "b", "a"
    assert any("0 chain starts" in p for p in v.chain_problems("t", loop, "g"))


def test_image_problem(tmp_path: Path):
    path = tmp_path / "x.jpg"
    noise = np.random.default_rng(0).integers(0, 255, (100, 200, 3), dtype=np.uint8)
    Image.fromarray(noise).save(path)
    assert files.image_problem(path, (200, 100), {"RGB"}) is None
    assert "size 200x100" in files.image_problem(path, (100, 200), {"RGB"})
    assert "mode" in files.image_problem(path, (200, 100), {"P"})
    assert files.image_problem(tmp_path / "none.jpg", None, None) == "missing"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert "truncated" in files.image_problem(path, (200, 100), {"RGB"})
    path.write_bytes(b"not an image")
    assert "decode" in files.image_problem(path, None, None)
    png = tmp_path / "x.png"
    Image.new("I;16", (8, 4)).save(png)
    assert files.image_problem(png, (8, 4), {"I;16", "I;16B", "I"}) is None


def test_not_a_dataset(tmp_path: Path):
    with pytest.raises(DatasetError, match="not a dataset"):
        validate.validate(tmp_path)
    with pytest.raises(DatasetError, match="not a dataset"):
        validate.validate(tmp_path / "missing")
    (tmp_path / "v1.0-x").mkdir()
    with pytest.raises(DatasetError):
        validate.validate(tmp_path, version="v1.0-x")


# --------------------------------------------------------------------------- on the tiny dataset
def test_fresh_dataset_is_valid(tiny_dataset: Path):
    report = validate.validate(tiny_dataset)
    assert report.ok, report.format()
    assert report.summary["scene"] == 3 and report.summary["sample"] == 9
    assert report.summary["files checked"] > report.summary["sample_data"]
    text = report.format()
    assert "OK" in text.splitlines()[0]


def test_progress_is_reported_through_the_callback(tiny_dataset: Path):
    calls: list[tuple[int, int]] = []
    report = validate.validate(
        tiny_dataset, progress=lambda done, total: calls.append((done, total))
    )
    total = report.summary["files checked"]
    assert calls == [(i, total) for i in range(1, total + 1)]


def test_several_versions_need_version(tiny_copy: Path):
    (version,) = [p.parent.name for p in tiny_copy.glob("*/scene.json")]
    second = tiny_copy / "v1.0-second"
    second.mkdir()
    for table in (tiny_copy / version).glob("*.json"):
        (second / table.name).write_bytes(table.read_bytes())
    with pytest.raises(DatasetError, match="several versions .*--version"):
        validate.validate(tiny_copy)
    assert validate.validate(tiny_copy, version=version).ok
    assert validate.validate(tiny_copy, version="v1.0-second").version == "v1.0-second"


def _version_dir(root: Path) -> Path:
    return validate.find_version_dir(root)


def _load(root: Path, table: str):
    return json.loads((_version_dir(root) / f"{table}.json").read_text())


def _save(root: Path, table: str, data) -> None:
    (_version_dir(root) / f"{table}.json").write_text(json.dumps(data))


def _with_next(records: list[dict]) -> dict:
    return next(r for r in records if r["next"])


# Each corruption edits the copy and returns a string that must appear in some problem line.
def _delete_image(root: Path) -> str:
    name = _load(root, "sample_data")[0]["filename"]
    (root / name).unlink()
    return name


def _wrong_size_image(root: Path) -> str:
    name = _load(root, "sample_data")[1]["filename"]
    Image.new("RGB", (64, 36)).save(root / name, format="JPEG")
    return name


def _truncated_image(root: Path) -> str:
    name = _load(root, "sample_data")[2]["filename"]
    data = (root / name).read_bytes()
    (root / name).write_bytes(data[: len(data) // 2])
    return name


def _missing_sidecar(root: Path) -> str:
    name = _load(root, "sample_data")[3]["filename"].replace(".jpg", "_seg.png")
    (root / name).unlink()
    return name


def _missing_bev_map(root: Path) -> str:
    name = _load(root, "bev_map")["maps"][0]["filename"]
    (root / name).unlink()
    return name


def _broken_link(root: Path) -> str:
    records = _load(root, "sample_data")
    rec = _with_next(records)
    target = rec["next"]
    rec["next"] = ""
    _save(root, "sample_data", records)
    return target


def _duplicate_token(root: Path) -> str:
    records = _load(root, "sample_annotation")
    records.append(dict(records[0]))
    _save(root, "sample_annotation", records)
    return records[0]["token"]


def _non_unit_quaternion(root: Path) -> str:
    records = _load(root, "ego_pose")
    records[0]["rotation"] = [1.0, 0.1, 0.0, 0.0]
    _save(root, "ego_pose", records)
    return records[0]["token"]


def _negative_size(root: Path) -> str:
    records = _load(root, "sample_annotation")
    records[0]["size"][1] = -4.0
    _save(root, "sample_annotation", records)
    return records[0]["token"]


def _dotdot_filename(root: Path) -> str:
    records = _load(root, "sample_data")
    records[0]["filename"] = "samples/../../outside.jpg"
    _save(root, "sample_data", records)
    return "samples/../../outside.jpg"


def _missing_table(root: Path) -> str:
    (_version_dir(root) / "instance.json").unlink()
    return "instance.json"


def _scene_missing_from_splits(root: Path) -> str:
    splits = _load(root, "splits")
    name = splits["couavs_train"].pop(0)
    _save(root, "splits", splits)
    return name


def _dangling_reference(root: Path) -> str:
    records = _load(root, "sample_annotation")
    records[0]["instance_token"] = "f" * 32
    _save(root, "sample_annotation", records)
    return "f" * 32


def _wrong_nbr_samples(root: Path) -> str:
    records = _load(root, "scene")
    records[0]["nbr_samples"] += 1
    _save(root, "scene", records)
    return records[0]["token"]


def _bad_intrinsic(root: Path) -> str:
    records = _load(root, "calibrated_sensor")
    records[0]["camera_intrinsic"][0][0] = 0.0
    _save(root, "calibrated_sensor", records)
    return records[0]["token"]


def _missing_field(root: Path) -> str:
    records = _load(root, "log")
    del records[0]["location"]
    _save(root, "log", records)
    return f"{records[0]['token']}: field 'location' missing"


def _ego_timestamp(root: Path) -> str:
    records = _load(root, "sample_data")
    poses = _load(root, "ego_pose")
    (pose,) = [p for p in poses if p["token"] == records[0]["ego_pose_token"]]
    pose["timestamp"] += 1
    _save(root, "ego_pose", poses)
    return records[0]["token"]


def _box_out_of_view(root: Path) -> str:
    records = _load(root, "sample_annotation")
    records[0]["translation"] = [1e5, 1e5, 0.0]
    _save(root, "sample_annotation", records)
    return records[0]["token"]


def _nan_size(root: Path) -> str:
    records = _load(root, "sample_annotation")
    records[1]["size"][0] = float("nan")
    _save(root, "sample_annotation", records)  # json writes the NaN literal, which json reads
    return f"{records[1]['token']}: size [nan"


def _non_3x3_intrinsic(root: Path) -> str:
    records = _load(root, "calibrated_sensor")
    records[1]["camera_intrinsic"] = [row + [0.0] for row in records[1]["camera_intrinsic"]]
    _save(root, "calibrated_sensor", records)
    return f"{records[1]['token']}: camera_intrinsic"


def _absolute_filename(root: Path) -> str:
    records = _load(root, "sample_data")
    records[4]["filename"] = "/etc/hostname"
    _save(root, "sample_data", records)
    return "'/etc/hostname' is not relative to DATAROOT"


def _symlink_out_of_dataroot(root: Path) -> str:
    name = _load(root, "sample_data")[5]["filename"]
    outside = root.parent / "elsewhere.jpg"
    (root / name).rename(outside)
    (root / name).symlink_to(outside)
    return f"{name}: resolves to {outside.resolve()}, outside DATAROOT"


def _dangling_ego_pose(root: Path) -> str:
    records = _load(root, "sample_data")
    records[6]["ego_pose_token"] = "e" * 32
    _save(root, "sample_data", records)
    return f"{records[6]['token']}: ego_pose_token '{'e' * 32}' is not in ego_pose.json"


def _duplicate_token_of_another_record(root: Path) -> str:
    records = _load(root, "ego_pose")
    records[1]["token"] = records[0]["token"]
    _save(root, "ego_pose", records)
    return f"ego_pose.json: token {records[0]['token']} appears 2 times"


def _truncated_sidecar(root: Path) -> str:
    name = _load(root, "sample_data")[7]["filename"].replace(".jpg", "_depth.png")
    data = (root / name).read_bytes()
    (root / name).write_bytes(data[:-20])
    return f"{name}: truncated"


def _malformed_table(root: Path) -> str:
    (_version_dir(root) / "visibility.json").write_text("[{")
    return "visibility.json: does not parse"


CORRUPTIONS: dict[str, Callable[[Path], str]] = {
    "delete image": _delete_image,
    "wrong-size image": _wrong_size_image,
    "truncated image": _truncated_image,
    "missing sidecar": _missing_sidecar,
    "missing BEV map": _missing_bev_map,
    "broken prev/next link": _broken_link,
    "duplicate token": _duplicate_token,
    "non-unit quaternion": _non_unit_quaternion,
    "negative size": _negative_size,
    "'..' in a file name": _dotdot_filename,
    "missing table": _missing_table,
    "scene missing from splits": _scene_missing_from_splits,
    "dangling reference": _dangling_reference,
    "wrong nbr_samples": _wrong_nbr_samples,
    "zero focal length": _bad_intrinsic,
    "box outside every camera": _box_out_of_view,
    "missing field": _missing_field,
    "ego_pose timestamp": _ego_timestamp,
    "NaN size": _nan_size,
    "non-3x3 intrinsics": _non_3x3_intrinsic,
    "absolute file name": _absolute_filename,
    "symlink out of DATAROOT": _symlink_out_of_dataroot,
    "dangling ego_pose token": _dangling_ego_pose,
    "two records, one token": _duplicate_token_of_another_record,
    "truncated depth PNG": _truncated_sidecar,
    "malformed table": _malformed_table,
}


@pytest.mark.parametrize("corruption", list(CORRUPTIONS))
def test_planted_corruption_is_named(tiny_copy: Path, corruption: str):
    needle = CORRUPTIONS[corruption](tiny_copy)
    report = validate.validate(tiny_copy)
    assert not report.ok
    assert any(needle in p for p in report.problems), report.format()
    assert all("\n" not in p for p in report.problems)


@pytest.mark.parametrize("table", [*validate.TABLES, "image_annotations"])
def test_missing_table_is_reported_once_as_the_root_cause(tiny_copy: Path, table: str):
    (_version_dir(tiny_copy) / f"{table}.json").unlink()
    report = validate.validate(tiny_copy)
    assert report.problems == [f"{table}.json: missing"], report.format()
    needing = [c.name for c in validate.CHECKS if table in c.needs]
    assert list(report.skipped) == needing
    assert all(report.skipped[name] == [f"{table}.json"] for name in needing)
    if needing:
        assert "not checked until the broken tables are fixed" in report.format()
