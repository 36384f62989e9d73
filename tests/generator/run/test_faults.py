"""Faults: runs killed at random moments, a full disk, and the run identity a resume checks."""

from __future__ import annotations

import errno
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_pipeline import tree_digest

import coperception_uavs
from coperception_uavs import cli
from coperception_uavs.core import config, io
from coperception_uavs.core.errors import DatasetError, DiskFullError
from generator.export import layout
from generator.run import identity, pipeline
from tests.conftest import TINY_OVERRIDES, TINY_SEED, tiny_config

#: A smaller run for the many-kills test: 2 flights x 2 samples of the reduced tiny preset.
SMALL_OVERRIDES = (*TINY_OVERRIDES, "dataset.samples_per_flight=2", "dataset.max_flights=2")


def _cli_args(overrides: tuple[str, ...], *args: str) -> list[str]:
    sets = [x for o in overrides for x in ("--set", o)]
    return [*args, "--preset", "tiny", *sets, "--seed", str(TINY_SEED)]


# --------------------------------------------------------------------------- killed runs
def _files(root: Path, since_ns: int = 0) -> int:
    """Files under ``root`` with their final names, last written at ``since_ns`` or later."""
    if not root.exists():
        return 0
    return sum(
        1
        for p in root.rglob("*")
        if not p.name.endswith(io.TMP_SUFFIX) and p.is_file() and p.stat().st_mtime_ns >= since_ns
    )


def _run_and_kill(args: list[str], out: Path, work: float, log: Path) -> str | None:
    """Run ``cpuav args`` and SIGKILL it once it has written ``work`` files (new or rewritten):
    a moment of its own work (rendering, encoding, a fragment, the tables), not of the clock, so
    every phase is reached however fast the machine is. Return how far it got, or ``None`` if it
    finished first."""
    start = time.time_ns()
    with open(log, "w") as output:
        proc = subprocess.Popen(
            [sys.executable, "-m", "coperception_uavs", *args],
            stdout=output,
            stderr=output,
        )
        while proc.poll() is None and _files(out, start) < work:
            time.sleep(0.01)
        if proc.poll() is not None:
            assert proc.returncode == 0, log.read_text()
            return None
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    return f"killed after {_files(out, start)} files written, {_files(out)} there"


@pytest.mark.slow
def test_ten_kills_at_random_moments_then_resume_equal_an_uninterrupted_run(
    tmp_path: Path,
) -> None:
    """``cpuav generate`` SIGKILLed 10 times, each time at a uniformly drawn point of the work
    left to it, and resumed: the final tree equals an uninterrupted run's, byte for byte."""
    rng = np.random.default_rng(2024)
    reference, out = tmp_path / "reference", tmp_path / "killed"
    args = _cli_args(SMALL_OVERRIDES, "generate", "--out", str(reference))
    assert _run_and_kill(args, reference, math.inf, tmp_path / "reference.txt") is None
    cfg = config.resolve("tiny", overrides=SMALL_OVERRIDES)
    tables = _files(reference / cfg.dataset.version)
    # the files of a flight: its pictures and its fragment
    flights = {
        spec: len(list(reference.rglob(f"{spec.name}__*"))) + 1 for spec in config.flight_plan(cfg)
    }
    kills = []
    for k, u in enumerate(rng.uniform(0.0, 1.0, size=10)):
        resume = ("--resume",) if k else ()
        args = _cli_args(SMALL_OVERRIDES, "generate", "--out", str(out), *resume)
        # a run (re)writes the flights without a fragment, then every table
        todo = sum(n for spec, n in flights.items() if not layout.fragment_path(out, spec).exists())
        kills.append(_run_and_kill(args, out, u * (todo + tables), tmp_path / f"run{k}.txt"))
    assert sum(k is not None for k in kills) >= 5, kills
    args = _cli_args(SMALL_OVERRIDES, "generate", "--out", str(out), "--resume")
    assert _run_and_kill(args, out, math.inf, tmp_path / "final.txt") is None
    assert tree_digest(out) == tree_digest(reference), kills


# --------------------------------------------------------------------------- a full disk
def _disk_with_room(room: int, only: str | None = None):
    """A ``Path.write_bytes`` for a disk with ``room`` bytes left (for files named ``only``, or
    all): the write that does not fit puts what fits into its temporary file, then fails with
    ENOSPC, as a real full disk does."""
    real = pathlib.Path.write_bytes
    left = room

    def write_bytes(path: pathlib.Path, data: bytes) -> int:
        nonlocal left
        if only is not None and not path.name.startswith(f".{only}."):
            return real(path, data)
        if len(data) > left:
            real(path, data[:left])
            left = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        left -= len(data)
        return real(path, data)

    return write_bytes


def _generate_in_process(
    root: Path, capsys: pytest.CaptureFixture, overrides=TINY_OVERRIDES
) -> tuple[int, str]:
    code = cli.main(_cli_args(overrides, "generate", "--out", str(root), "--resume"))
    return code, capsys.readouterr().err


def _assert_disk_full_line(err: str) -> Path:
    """The error is one line naming the file; return that file."""
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith("disk full: no space left to write "), line
    assert line.endswith("; free some space, then rerun with --resume"), line
    return Path(line.removeprefix("disk full: no space left to write ").split(";")[0])


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT])
def test_atomic_path_turns_a_full_disk_into_one_error_naming_the_file(
    tmp_path: Path, code: int
) -> None:
    final = tmp_path / "sub" / "table.json"
    with pytest.raises(DiskFullError) as full, io.atomic_path(final) as tmp:
        with open(tmp, "w") as f:  # a streamed table: half written, then no room
            f.write("[1, 2,")
        raise OSError(code, os.strerror(code))
    assert str(full.value) == f"disk full: no space left to write {final}"
    assert list(final.parent.iterdir()) == []  # neither the final name nor a partial file
    with pytest.raises(PermissionError), io.atomic_path(final):
        raise PermissionError(errno.EACCES, "denied")  # other errors pass through unchanged


def test_disk_full_while_writing_tables_then_resume(
    tiny_dataset: Path, tiny_copy: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    version_dir = tiny_copy / tiny_config().dataset.version
    shutil.rmtree(version_dir)  # every flight done, no table yet: the resume only writes tables
    monkeypatch.setattr(pathlib.Path, "write_bytes", _disk_with_room(100, only="generation.json"))
    code, err = _generate_in_process(tiny_copy, capsys)
    assert code == 2
    assert _assert_disk_full_line(err) == version_dir / "generation.json"
    assert not (version_dir / "generation.json").exists()
    assert not list(tiny_copy.rglob(f"*{io.TMP_SUFFIX}"))
    monkeypatch.undo()  # space again
    code, err = _generate_in_process(tiny_copy, capsys)
    assert code == 0, err
    assert tree_digest(tiny_copy) == tree_digest(tiny_dataset)


@pytest.mark.slow
def test_disk_full_while_rendering_a_flight_then_resume(
    tiny_dataset: Path, tiny_copy: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    last = pipeline.config.flight_plan(tiny_config())[-1]
    shutil.rmtree(tiny_copy / tiny_config().dataset.version)
    layout.fragment_path(tiny_copy, last).unlink()
    for picture in tiny_copy.rglob(f"{last.name}__*"):  # its images, sidecars and BEV maps
        picture.unlink()
    monkeypatch.setattr(pathlib.Path, "write_bytes", _disk_with_room(400_000))
    code, err = _generate_in_process(tiny_copy, capsys)
    assert code == 2
    named = _assert_disk_full_line(err)
    assert named.is_relative_to(tiny_copy) and named.name.startswith(f"{last.name}__")
    assert not named.exists()
    assert not layout.fragment_path(tiny_copy, last).exists()
    assert not list(tiny_copy.rglob(f"*{io.TMP_SUFFIX}"))
    monkeypatch.undo()
    code, err = _generate_in_process(tiny_copy, capsys)
    assert code == 0, err
    assert tree_digest(tiny_copy) == tree_digest(tiny_dataset)


# --------------------------------------------------------------------------- run identity
def test_identity_names_the_seed_the_config_keys_and_the_environment_that_differ() -> None:
    cfg = tiny_config()
    a = identity.run_identity(cfg, 1)
    b = {**a, "seed": 2, "config": {**a["config"], "swarm": {**a["config"]["swarm"]}}}
    b["config"]["swarm"]["num_uavs"] = 4
    b["mujoco_version"] = "9.9.9"
    assert identity.differences(a, b) == [
        "seed was 1, now 2",
        "config swarm.num_uavs was 2, now 4",
        f"MuJoCo version was {a['mujoco_version']!r}, now '9.9.9'",
    ]
    assert identity.differences(a, a) == []
    many = {**a, "config": {k: None for k in a["config"]}}
    phrases = identity.differences(a, many)
    assert len(phrases) == 4 and phrases[-1] == f"{len(a['config']) - 3} more config keys differ"
    old = {"seed": 1, "config": a["config"]}  # a run.json of before the environment was kept
    assert (
        identity.differences(old, a)[0] == f"package version was None, now {a['package_version']!r}"
    )


def test_environment_is_the_version_the_revision_mujoco_the_gl_renderer_and_encoders() -> None:
    import zlib

    import cv2
    import deflate
    import mujoco
    from OpenGL import GL

    env = identity.environment()
    assert env["package_version"] == coperception_uavs.__version__
    assert env["mujoco_version"] == mujoco.__version__
    assert env["encoders"] == (
        f"opencv {cv2.__version__}, zlib {zlib.ZLIB_RUNTIME_VERSION}, "
        f"deflate (libdeflate) {deflate.__version__}"
    )
    context = mujoco.GLContext(1, 1)
    try:
        context.make_current()
        expected = GL.glGetString(GL.GL_RENDERER).decode()
    finally:
        context.free()
    assert env["gl_renderer"].startswith(f"{expected}; ")
    root = Path(coperception_uavs.__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True)
    expected_revision = head.stdout.decode().strip() if head.returncode == 0 else None
    assert env["code_revision"] == expected_revision


def test_no_code_revision_outside_a_checkout(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(coperception_uavs, "__file__", str(tmp_path / "pkg" / "__init__.py"))
    assert identity.code_revision() is None


def test_a_run_json_of_another_identity_is_refused_at_the_cli(
    tiny_dataset: Path, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    here = identity.environment()
    monkeypatch.setattr(identity, "environment", lambda: {**here, "package_version": "0.0.1"})
    code, err = _generate_in_process(tiny_dataset, capsys)
    assert code == 2
    (line,) = err.strip().splitlines()
    assert f"package version was {coperception_uavs.__version__!r}, now '0.0.1'" in line
    with pytest.raises(DatasetError, match="another identity"):
        pipeline.generate(tiny_config(), seed=TINY_SEED, out=tiny_dataset, resume=True)
