"""``cpuav validate`` on every layout the project reads: it detects the layout (or takes
``--layout``, checked against the data), passes on what the project writes (our dataset, its
``cop-uavs`` export, the UAV3D-layout fixture) and still finds planted faults in each, in the
layout's own frames and with its own required files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from coperception_uavs.cli import main
from devkit import validate

SOURCES = {"couavs": "tiny_dataset", "cop-uavs": "cop_uavs_copy", "uav3d": "uav3d_copy"}


@pytest.mark.parametrize("layout", list(SOURCES))
def test_validate_passes_on_every_layout_the_project_writes(
    layout: str, request: pytest.FixtureRequest, capsys: pytest.CaptureFixture
) -> None:
    root = request.getfixturevalue(SOURCES[layout])
    assert main(["validate", str(root)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].endswith(f"): OK (layout {layout})")
    assert "not checked" not in out  # no check skipped for a table the layout has not
    assert main(["validate", str(root), "--layout", layout]) == 0


def test_a_named_layout_that_the_data_contradict_stops_validate_in_one_line(
    cop_uavs_copy: Path, capsys: pytest.CaptureFixture
) -> None:
    assert main(["validate", str(cop_uavs_copy), "--layout", "couavs"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "detected cop-uavs" in err


def _copy(root: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A private copy of a dataset and its version folder."""
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    return copy, validate.find_version_dir(copy)


def _edit(table: Path, edit) -> dict:
    records = json.loads(table.read_text())
    changed = edit(records)
    table.write_text(json.dumps(records))
    return changed


@pytest.mark.parametrize("layout", list(SOURCES))
def test_a_box_moved_out_of_every_camera_is_found_in_every_layout(
    layout: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    """The projection check composes each layout's frames: a box moved 5 km away is found."""
    copy, version = _copy(request.getfixturevalue(SOURCES[layout]), tmp_path)

    def move(records: list[dict]) -> dict:
        records[0]["translation"][0] += 5000.0
        return records[0]

    moved = _edit(version / "sample_annotation.json", move)
    report = validate.validate(copy)
    assert report.layout == layout
    assert report.problems == [
        f"sample_annotation.json: {moved['token']}: box projects into no camera of sample "
        f"{moved['sample_token']}"
    ]


def test_the_cop_uavs_loader_files_are_required_and_its_split_names_checked(
    cop_uavs_copy: Path, tmp_path: Path
) -> None:
    copy, version = _copy(cop_uavs_copy, tmp_path)
    first = json.loads((version / "sample_data.json").read_text())[0]
    seg = first["filename"].rsplit(".", 1)[0] + "_seg.png"
    (copy / seg).unlink()
    splits = json.loads((version / "splits.json").read_text())
    (version / "splits.json").write_text(json.dumps({**splits, "couavs_val": []}))
    assert validate.validate(copy).problems == [
        "splits.json: unknown split 'couavs_val'",
        f"{seg}: missing (sample_data {first['token']})",
    ]
    (version / "splits.json").unlink()
    assert "splits.json: missing" in validate.validate(copy).problems
