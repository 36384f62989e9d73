"""devkit.validate: pure checks by hand, a fresh tiny dataset passes, planted corruptions are named."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from coperception_uavs.errors import DatasetError
from devkit import validate as v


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
    assert v.image_problem(path, (200, 100), {"RGB"}) is None
    assert "size 200x100" in v.image_problem(path, (100, 200), {"RGB"})
    assert "mode" in v.image_problem(path, (200, 100), {"P"})
    assert v.image_problem(tmp_path / "none.jpg", None, None) == "missing"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    assert "truncated" in v.image_problem(path, (200, 100), {"RGB"})
    path.write_bytes(b"not an image")
    assert "decode" in v.image_problem(path, None, None)
    png = tmp_path / "x.png"
    Image.new("I;16", (8, 4)).save(png)
    assert v.image_problem(png, (8, 4), {"I;16", "I;16B", "I"}) is None


def test_not_a_dataset(tmp_path: Path):
    with pytest.raises(DatasetError, match="not a dataset"):
        v.validate(tmp_path)
    with pytest.raises(DatasetError, match="not a dataset"):
        v.validate(tmp_path / "missing")
    (tmp_path / "v1.0-x").mkdir()
    with pytest.raises(DatasetError):
        v.validate(tmp_path, version="v1.0-x")


# --------------------------------------------------------------------------- on the tiny dataset
def test_fresh_dataset_is_valid(tiny_dataset: Path):
    start = time.perf_counter()
    report = v.validate(tiny_dataset)
    took = time.perf_counter() - start
    assert report.ok, report.format()
    assert report.summary["scene"] == 3 and report.summary["sample"] == 9
    assert report.summary["files checked"] > report.summary["sample_data"]
    text = report.format()
    assert "OK" in text.splitlines()[0]
    assert took < 15.0


def _version_dir(root: Path) -> Path:
    return v.find_version_dir(root)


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
    name = splits["train"].pop(0)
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
}


@pytest.mark.parametrize("corruption", list(CORRUPTIONS))
def test_planted_corruption_is_named(tiny_copy: Path, corruption: str):
    needle = CORRUPTIONS[corruption](tiny_copy)
    report = v.validate(tiny_copy)
    assert not report.ok
    assert any(needle in p for p in report.problems), report.format()
    assert all("\n" not in p for p in report.problems)
