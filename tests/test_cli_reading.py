"""``cpuav validate | stats | render`` and ``cpuav --version``: versions, help texts, exit codes.

In-process through :func:`coperception_uavs.cli.main`; tests/test_cli.py runs the entry points.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

import coperception_uavs
from coperception_uavs import cli

READERS = ("validate", "stats", "render", "preview")


def test_version_prints_the_package_version(capsys: pytest.CaptureFixture[str]):
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"cpuav {coperception_uavs.__version__}\n"


def _subparser(name: str) -> argparse.ArgumentParser:
    (sub,) = [a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices[name]


@pytest.mark.parametrize("command", READERS)
def test_readers_take_version_and_document_every_option(command: str):
    parser = _subparser(command)
    options = {o for a in parser._actions for o in a.option_strings}
    assert "--version" in options
    undocumented = [a.dest for a in parser._actions if not a.help]
    assert undocumented == []


@pytest.fixture()
def two_versions(tiny_copy: Path) -> tuple[Path, str]:
    """The tiny dataset holding a second version, ``v1.0-second``, a copy of its tables."""
    (version,) = [p.parent.name for p in tiny_copy.glob("*/scene.json")]
    second = tiny_copy / "v1.0-second"
    second.mkdir()
    for table in (tiny_copy / version).glob("*.json"):
        (second / table.name).write_bytes(table.read_bytes())
    return tiny_copy, version


def test_readers_need_version_when_dataroot_holds_several(
    two_versions: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    root, version = two_versions
    render = ["--scene", "flight-0000", "--out", str(tmp_path / "render")]
    preview = ["--out", str(tmp_path / "preview")]
    tails = {"validate": [], "stats": ["--json"], "render": render, "preview": preview}
    for command in READERS:
        capsys.readouterr()
        assert cli.main([command, str(root), *tails[command]]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "several versions" in err[0] and "--version" in err[0]
    assert cli.main(["validate", str(root), "--version", "v1.0-second"]) == 0
    assert "(v1.0-second): OK" in capsys.readouterr().out
    assert cli.main(["stats", str(root), "--json", "--version", version]) == 0
    assert json.loads(capsys.readouterr().out)["version"] == version
    assert cli.main(["render", str(root), *render, "--version", "v1.0-second"]) == 0
    assert any(line.endswith(".mp4") for line in capsys.readouterr().out.splitlines())
    assert cli.main(["preview", str(root), *preview, "--version", "v1.0-second"]) == 0
    assert all(Path(line).is_file() for line in capsys.readouterr().out.splitlines())


def test_preview_of_a_config_refuses_a_version(capsys: pytest.CaptureFixture[str], tmp_path: Path):
    assert cli.main(["preview", "--out", str(tmp_path), "--version", "v1.0-tiny"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--version" in err[0] and "DATAROOT" in err[0]
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["render", "preview"])
def test_a_truncated_picture_is_named_in_one_line(
    tiny_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
):
    """libjpeg draws a truncated JPEG with a grey band and a warning naming no file: the readers
    refuse it instead, naming the file (validate's check, devkit.images)."""
    image = sorted((tiny_copy / "samples").rglob("flight-0000__CAM_BACK_id_1__*.jpg"))[0]
    image.write_bytes(image.read_bytes()[: image.stat().st_size // 2])
    tail = ["--scene", "flight-0000"] if command == "render" else []
    assert cli.main([command, str(tiny_copy), *tail, "--out", str(tmp_path / "out")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert str(image) in line and "truncated" in line
