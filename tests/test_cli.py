"""``cpuav`` / ``python -m coperception_uavs`` end to end through subprocesses: exit codes, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

CPUAV = Path(sys.executable).with_name("cpuav")
ENTRY_POINTS = {"module": [sys.executable, "-m", "coperception_uavs"], "script": [str(CPUAV)]}


def run(*args: str, entry: str = "module", timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*ENTRY_POINTS[entry], *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize("entry", list(ENTRY_POINTS))
def test_help(entry: str):
    if entry == "script" and not CPUAV.exists():
        pytest.skip("cpuav console script not installed in this environment")
    result = run("--help", entry=entry)
    assert result.returncode == 0
    for command in ("generate", "validate", "render", "stats", "preview", "demo"):
        assert command in result.stdout


def test_the_parser_imports_no_model_renderer_or_devkit():
    """`cpuav --help` and the argument checks answer at once: building every command's parser
    imports neither torch, MuJoCo nor the nuscenes-devkit (each costs seconds on this machine)."""
    code = (
        "import sys; from coperception_uavs import cli; cli.build_parser(); "
        "print(sorted(m for m in ('torch', 'mujoco', 'nuscenes', 'matplotlib') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def _bad_yaml(tmp_path: Path) -> list[str]:
    path = tmp_path / "bad.yaml"
    path.write_text("dataset: [unclosed\n  swarm: {\n")
    return ["generate", "--config", str(path), "--out", str(tmp_path / "out")]


BAD_INPUTS = {
    "unknown preset": lambda tmp: ["generate", "--preset", "enormous", "--out", str(tmp / "out")],
    "negative workers": lambda tmp: ["generate", "--workers", "-1", "--out", str(tmp / "out")],
    "malformed YAML": _bad_yaml,
    "unknown --set key": lambda tmp: [
        "generate",
        "--set",
        "swarm.no_such_key=3",
        "--out",
        str(tmp / "out"),
    ],
    "validate a non-dataset": lambda tmp: ["validate", str(tmp)],
    "stats of a non-dataset": lambda tmp: ["stats", str(tmp / "nowhere")],
    "unknown command": lambda tmp: ["frobnicate"],
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_line_and_exit_2(case: str, tmp_path: Path):
    result = run(*BAD_INPUTS[case](tmp_path))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "out").exists()


def test_validate_stats_render_on_the_tiny_dataset(tiny_dataset: Path, tmp_path: Path):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    result = run("validate", str(tiny_dataset))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "OK" in result.stdout
    result = run("stats", str(tiny_dataset), "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["flights"] == 3
    result = run("render", str(tiny_dataset), "--scene", "flight-0000", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert any(line.endswith(".mp4") for line in result.stdout.splitlines())
    for bad in (
        ["--scene", "nope", "--out", str(tmp_path)],
        ["--scene", "flight-0000", "--out", str(a_file)],
    ):
        result = run("render", str(tiny_dataset), *bad)
        assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, (
            result.stderr
        )


def test_validate_a_corrupted_dataset_exits_1(tiny_copy: Path):
    (version_dir,) = [p for p in tiny_copy.iterdir() if (p / "scene.json").is_file()]
    name = json.loads((version_dir / "sample_data.json").read_text())[0]["filename"]
    (tiny_copy / name).unlink()
    result = run("validate", str(tiny_copy))
    assert result.returncode == 1
    assert name in result.stdout


def test_a_swarm_the_town_has_no_room_for_is_one_line_with_two_workers(tmp_path: Path):
    out = tmp_path / "out"
    result = run(
        "generate",
        "--preset",
        "tiny",
        "--set",
        "swarm.clearance_m=45",
        "--set",
        "town.extent_m=200",
        "--workers",
        "2",
        "--out",
        str(out),
    )
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("config error: swarm.clearance_m:") and "flight-0000" in line
    assert not out.exists()
