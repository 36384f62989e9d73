"""Every command checks its output path before any work: one line naming it, exit 2."""

from __future__ import annotations

import importlib
import tempfile
from pathlib import Path

import pytest

from coperception_uavs import cli

#: A folder that exists and that this process cannot write in, even as root (sysfs).
READ_ONLY = Path("/sys")


def _cannot_write(folder: Path) -> bool:
    try:
        with tempfile.TemporaryFile(dir=folder):
            return False
    except OSError:
        return True


#: command -> (its arguments before --out, the module and function that do its work).
COMMANDS = {
    "evaluate": (
        ["evaluate", "--data", "DATA", "--checkpoint", "RUN"],
        ("model.scoring.evaluation", "evaluate_checkpoints"),
    ),
    "explain": (
        ["explain", "--checkpoint", "RUN", "--data", "DATA", "--sample", "0", "--ego", "0"],
        ("model.scoring.explain", "explain"),
    ),
    "preview of a dataset": (["preview", "DATA"], ("devkit.visualize", "preview_dataset")),
    "preview of a config": (["preview"], ("generator.run.preview", "write_preview")),
    "render": (["render", "DATA", "--scene", "flight-0000"], ("devkit.visualize", "render_scene")),
    "demo": (["demo"], ("generator.run.pipeline", "generate")),
    "generate": (["generate"], ("generator.run.pipeline", "generate")),
    "merge": (["merge", "DATA"], ("generator.run.pipeline", "merge")),
    "export": (["export", "DATA", "--layout", "coco"], ("devkit.export_layout", "export")),
    "train": (["train", "--data", "DATA"], ("model.training.train", "train")),
}


@pytest.fixture()
def no_work(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Replace the work of every command by a record of its call; return the record."""
    called: list[str] = []
    targets = [work for _, work in COMMANDS.values()] + [("devkit.rerun_view", "view")]
    for module, name in targets:

        def record(*args, name=name, **kwargs):
            called.append(name)
            return None

        monkeypatch.setattr(importlib.import_module(module), name, record)
    return called


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _argv(command: str, data: Path, out: Path) -> list[str]:
    head, _ = COMMANDS[command]
    return [str(data) if a == "DATA" else a for a in head] + ["--out", str(out)]


@pytest.mark.parametrize("command", list(COMMANDS))
def test_an_output_folder_that_is_a_file_is_refused_before_any_work(
    command: str, tmp_path: Path, no_work: list[str], capsys: pytest.CaptureFixture[str]
):
    a_file = tmp_path / "a_file"
    a_file.write_text("kept\n")
    assert cli.main(_argv(command, tmp_path / "data", a_file)) == 2
    line = _one_line(capsys)
    assert line == f"--out {a_file} is a file; name a folder"
    assert no_work == [] and a_file.read_text() == "kept\n"


@pytest.mark.skipif(not _cannot_write(READ_ONLY), reason=f"{READ_ONLY} is writable here")
@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_read_only_output_folder_is_named_before_any_work(
    command: str, tmp_path: Path, no_work: list[str], capsys: pytest.CaptureFixture[str]
):
    for out in (READ_ONLY, READ_ONLY / "new" / "figures"):
        assert cli.main(_argv(command, tmp_path / "data", out)) == 2
        line = _one_line(capsys)
        assert line.startswith(f"--out {out}: cannot write in {READ_ONLY} ("), line
        assert "Errno" not in line and ".partial" not in line
    assert no_work == []


def test_view_refuses_to_overwrite_a_file_without_force(
    tmp_path: Path, no_work: list[str], capsys: pytest.CaptureFixture[str]
):
    rrd = tmp_path / "flight.rrd"
    rrd.write_text("an earlier recording\n")
    assert cli.main(["view", str(tmp_path), "--out", str(rrd)]) == 2
    assert _one_line(capsys) == f"--out {rrd} exists; pass --force to overwrite it"
    assert no_work == [] and rrd.read_text() == "an earlier recording\n"
    assert cli.main(["view", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert _one_line(capsys) == f"--out {tmp_path} is a folder; name a file"
    assert cli.main(["view", str(tmp_path), "--out", str(rrd), "--force"]) == 0
    assert no_work == ["view"]
