"""End-to-end generation: determinism, resume after kill -9, shards + merge, refusals.

Faults (many kills, a full disk, identities) are in test_faults.py.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from coperception_uavs.core import schema, threads
from coperception_uavs.core.errors import DatasetError
from generator.export import layout
from generator.export import nuscenes_writer as writer
from generator.run import capture, identity, pipeline
from tests.conftest import TINY_OVERRIDES, TINY_SEED, tiny_config


def tree_digest(root: Path) -> dict[str, str]:
    """relative path -> sha256 of every file under ``root``."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _cli(*args: str) -> list[str]:
    sets = [x for o in TINY_OVERRIDES for x in ("--set", o)]
    return [
        sys.executable,
        "-m",
        "coperception_uavs",
        *args,
        "--preset",
        "tiny",
        *sets,
        "--seed",
        str(TINY_SEED),
    ]


def test_dataset_layout(tiny_dataset: Path) -> None:
    cfg = tiny_config()
    version = tiny_dataset / cfg.dataset.version
    for table in (
        *schema.NUSCENES_TABLES,
        "image_annotations",
        "bev_map",
        "splits",
        "semantic",
        "uav",
        "generation",
    ):
        assert (version / f"{table}.json").is_file(), table
    n_images = 3 * 3 * 2 * 5
    assert len(list((tiny_dataset / "samples").rglob("*.jpg"))) == n_images
    for kind in ("seg", "inst", "depth"):
        assert len(list((tiny_dataset / "samples").rglob(f"*_{kind}.png"))) == n_images
    assert len(list((tiny_dataset / "bev").rglob("*.png"))) == 3 * 3 * 2
    assert {p.name for p in (tiny_dataset / "maps").iterdir()} == {"downtown.png", "suburb.png"}
    assert not list(tiny_dataset.rglob("*.partial"))


def test_regeneration_is_byte_identical(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "again"
    reports: list[tuple[int, int]] = []
    pipeline.generate(
        tiny_config(), seed=TINY_SEED, out=out, workers=2, on_progress=lambda *r: reports.append(r)
    )
    assert tree_digest(out) == tree_digest(tiny_dataset)
    n_images = 3 * 3 * 2 * 5  # flights x samples x UAVs x cameras
    assert reports[-1] == (n_images, n_images)
    assert [done for done, _ in reports] == sorted(done for done, _ in reports)


def test_kill_and_resume_equals_uninterrupted_run(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cli("generate", "--out", str(out)), stderr=subprocess.DEVNULL)
    first = layout.fragment_path(out, pipeline.config.flight_plan(tiny_config())[0])
    deadline = time.monotonic() + 120
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / tiny_config().dataset.version / "scene.json").exists()  # tables come last
    refused = subprocess.run(_cli("generate", "--out", str(out)), capture_output=True, text=True)
    assert refused.returncode == 2 and "--resume" in refused.stderr
    done = subprocess.run(_cli("generate", "--out", str(out), "--resume"), capture_output=True)
    assert done.returncode == 0, done.stderr
    assert tree_digest(out) == tree_digest(tiny_dataset)


def test_shards_merge_to_the_single_run(tiny_dataset: Path, tmp_path: Path) -> None:
    cfg = tiny_config()
    parts = [tmp_path / f"part{i}" for i in range(2)]
    for i, part in enumerate(parts):
        pipeline.generate(cfg, seed=TINY_SEED, out=part, shard=(i, 2))
    scenes = [layout.fragment_path(parts[0], f).exists() for f in pipeline.config.flight_plan(cfg)]
    assert scenes == [True, False, True]
    merged = tmp_path / "merged"
    pipeline.merge(parts, merged)
    assert tree_digest(merged) == tree_digest(tiny_dataset)
    with pytest.raises(DatasetError, match="lack"):
        pipeline.merge(parts[:1], tmp_path / "incomplete")


def _fake_part(root: Path, ident: dict) -> Path:
    (root / layout.WORK_DIR).mkdir(parents=True)
    pipeline.io.write_json(root / layout.WORK_DIR / pipeline.RUN_FILE, ident)
    return root


def test_merge_refuses_parts_of_different_seeds(tmp_path: Path) -> None:
    cfg = tiny_config()
    a = _fake_part(tmp_path / "a", identity.run_identity(cfg, 1))
    b = _fake_part(tmp_path / "b", identity.run_identity(cfg, 2))
    with pytest.raises(DatasetError, match="different identities .seed was 1, now 2.; refusing"):
        pipeline.merge([a, b], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_merge_refuses_parts_rendered_by_another_gl_renderer(tmp_path: Path) -> None:
    ident = identity.run_identity(tiny_config(), TINY_SEED)
    a = _fake_part(tmp_path / "a", ident)
    b = _fake_part(tmp_path / "b", {**ident, "gl_renderer": "NVIDIA H100/PCIe/SSE2"})
    with pytest.raises(DatasetError) as refused:
        pipeline.merge([a, b], tmp_path / "out")
    assert f"GL renderer was {ident['gl_renderer']!r}, now 'NVIDIA H100/PCIe/SSE2'" in str(
        refused.value
    )
    assert "seed" not in str(refused.value) and "config" not in str(refused.value)


def _parts_of(tiny: Path, tmp_path: Path) -> list[Path]:
    """The two shard parts of the tiny dataset, cut from a copy of it (flights 0, 2 | 1)."""
    plan = pipeline.config.flight_plan(tiny_config())
    parts = []
    for i in range(2):
        part = tmp_path / f"part{i}"
        shutil.copytree(tiny, part)
        for spec in plan:
            if spec.index % 2 != i:
                layout.fragment_path(part, spec).unlink()
        parts.append(part)
    return parts


def test_a_failed_merge_leaves_nothing_under_the_final_name(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    parts, out = _parts_of(tiny_dataset, tmp_path), tmp_path / "merged"
    real = writer.write_tables
    written: list[Path] = []

    def write_then_die(root, *args):
        written.append(real(root, *args))  # every table written, then the merge dies
        raise KeyboardInterrupt

    monkeypatch.setattr(writer, "write_tables", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        pipeline.merge(parts, out)
    assert written and not written[0].is_relative_to(out)  # assembled beside, not under, out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["part0", "part1"]
    monkeypatch.undo()
    pipeline.merge(parts, out)
    assert tree_digest(out) == tree_digest(tiny_dataset)


def test_merge_removes_what_a_killed_merge_left(tiny_dataset: Path, tmp_path: Path) -> None:
    parts, out = _parts_of(tiny_dataset, tmp_path), tmp_path / "merged"
    leftover = tmp_path / ".merged.merging"
    (leftover / "samples").mkdir(parents=True)
    (leftover / "samples" / "half.jpg").write_bytes(b"half")
    out.mkdir()  # an empty directory is a fine target
    pipeline.merge(parts, out)
    assert not leftover.exists()
    assert tree_digest(out) == tree_digest(tiny_dataset)


def test_refuses_a_foreign_non_empty_directory(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        pipeline.generate(tiny_config(), seed=TINY_SEED, out=tmp_path)


def test_refuses_a_swarm_the_town_cannot_hold_before_any_work(tmp_path: Path) -> None:
    out = tmp_path / "big"
    big = ("--set", "swarm.num_uavs=16", "--set", "swarm.spacing_m=100")
    done = subprocess.run(
        [*_cli("generate", "--out", str(out)), *big], capture_output=True, text=True
    )
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert "swarm.num_uavs" in line and "holds at most" in line and "flight-0000" in line
    assert not out.exists()


def test_refuses_a_dataset_of_another_seed(tiny_dataset: Path) -> None:
    with pytest.raises(DatasetError, match="another identity .seed was 7, now 8.; resume"):
        pipeline.generate(tiny_config(), seed=TINY_SEED + 1, out=tiny_dataset, resume=True)


def test_refuses_to_resume_under_another_code_revision_or_renderer(
    tiny_dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    recorded = pipeline.io.read_json(tiny_dataset / layout.WORK_DIR / pipeline.RUN_FILE)
    here = identity.environment()
    assert {k: recorded[k] for k in here} == here
    monkeypatch.setattr(
        identity, "environment", lambda: {**here, "code_revision": "0" * 40, "gl_renderer": "x"}
    )
    with pytest.raises(DatasetError) as refused:
        pipeline.generate(tiny_config(), seed=TINY_SEED, out=tiny_dataset, resume=True)
    message = str(refused.value)
    assert f"code revision was {here['code_revision']!r}, now '{'0' * 40}'" in message
    assert f"GL renderer was {here['gl_renderer']!r}, now 'x'" in message
    assert "seed" not in message and "MuJoCo" not in message and "\n" not in message


def test_a_start_killed_before_run_json_is_taken_for_an_empty_directory(tmp_path: Path) -> None:
    out = tmp_path / "out"
    (out / layout.WORK_DIR).mkdir(parents=True)
    (out / layout.WORK_DIR / ".run.json.abc.partial").write_text("{")
    (out / layout.WORK_DIR / pipeline.SHARD_FILE).write_text('{"shard": null}')
    ident = identity.run_identity(tiny_config(), TINY_SEED)
    pipeline._prepare_root(out, ident, resume=True, shard=None)
    assert pipeline.io.read_json(out / layout.WORK_DIR / pipeline.RUN_FILE) == ident
    assert sorted(p.name for p in (out / layout.WORK_DIR).iterdir()) == ["run.json", "shard.json"]
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / layout.WORK_DIR).mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        pipeline._prepare_root(tmp_path / "mine", ident, resume=True, shard=None)


def test_the_capture_helpers_run_at_the_lowest_priority(tmp_path: Path) -> None:
    """Annotation, encoding and writes must not hold up the renderer's threads (Linux)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("per-thread nice values are Linux's")
    background = capture._Background(tmp_path)
    try:
        nice = background.compute(
            lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        ).result()
        background.write("a/b.bin", lambda: b"bytes")
        background.drain()
    finally:
        background.close()
    assert nice == threads.HELPER_NICE
    assert (tmp_path / "a" / "b.bin").read_bytes() == b"bytes"
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) != threads.HELPER_NICE


def test_a_sample_starts_once_only_the_one_before_it_is_pending(tmp_path: Path) -> None:
    """At most ``samples_in_flight`` samples' helper work is pending: starting a third sample
    waits for the first sample's work, and not for the second's."""
    first, second = threading.Event(), threading.Event()
    background = capture._Background(tmp_path, threads=2, samples_in_flight=2)
    try:
        background.start_sample()
        background.compute(first.wait)
        background.start_sample()
        pending = background.compute(second.wait)
        starter = threading.Thread(target=background.start_sample)
        starter.start()
        starter.join(0.5)
        assert starter.is_alive()  # the first sample's work is still pending
        first.set()
        starter.join(10)
        assert not starter.is_alive() and not pending.done()
    finally:
        first.set()
        second.set()
        background.close()


class _CountingFrame:
    """Stands in for a RawFrame: records the thread that finishes it."""

    def __init__(self, value: int) -> None:
        self.value = value

    def finish(self) -> tuple[int, str]:
        return self.value, threading.current_thread().name


def test_frames_are_finished_on_the_render_thread_when_the_helpers_lag(tmp_path: Path) -> None:
    """Beyond ``finish_backlog`` frames waiting for the helpers the caller finishes the next one
    itself; once the helpers catch up they take frames again."""
    release = threading.Event()
    background = capture._Background(tmp_path, threads=1, finish_backlog=2)
    try:
        background.compute(release.wait)  # the only helper is busy: frames queue behind it
        queued = [background.finish(_CountingFrame(i)) for i in range(2)]
        inline = background.finish(_CountingFrame(2))
        assert inline.done() and not any(f.done() for f in queued)
        assert inline.result() == (2, threading.current_thread().name)
        release.set()
        assert [f.result()[0] for f in queued] == [0, 1]
        assert all(f.result()[1].startswith("cpuav-write") for f in queued)
        assert background.finish(_CountingFrame(3)).result()[1].startswith("cpuav-write")
    finally:
        release.set()
        background.close()
