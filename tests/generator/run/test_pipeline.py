"""End-to-end generation: determinism, resume after kill -9, shards + merge, refusals."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import TINY_OVERRIDES, TINY_SEED, tiny_config

from coperception_uavs.errors import DatasetError
from generator.export import layout
from generator.export import nuscenes_writer as writer
from generator.run import pipeline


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
        *writer.NUSCENES_TABLES,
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
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen(_cli("generate", "--out", str(out)), env=env, stderr=subprocess.DEVNULL)
    first = layout.fragment_path(out, pipeline.config.flight_plan(tiny_config())[0])
    deadline = time.monotonic() + 120
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / tiny_config().dataset.version / "scene.json").exists()  # tables come last
    refused = subprocess.run(
        _cli("generate", "--out", str(out)), env=env, capture_output=True, text=True
    )
    assert refused.returncode == 2 and "--resume" in refused.stderr
    done = subprocess.run(
        _cli("generate", "--out", str(out), "--resume"), env=env, capture_output=True
    )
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


def test_merge_refuses_parts_of_different_seeds(tmp_path: Path) -> None:
    cfg = tiny_config()
    for seed, name in ((1, "a"), (2, "b")):
        (tmp_path / name / layout.WORK_DIR).mkdir(parents=True)
        pipeline.io.write_json(
            tmp_path / name / layout.WORK_DIR / pipeline.RUN_FILE, pipeline._run_identity(cfg, seed)
        )
    with pytest.raises(DatasetError, match="different configs or seeds"):
        pipeline.merge([tmp_path / "a", tmp_path / "b"], tmp_path / "out")


def test_refuses_a_foreign_non_empty_directory(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not empty"):
        pipeline.generate(tiny_config(), seed=TINY_SEED, out=tmp_path)


def test_refuses_a_dataset_of_another_seed(tiny_dataset: Path) -> None:
    with pytest.raises(DatasetError, match="another config or seed"):
        pipeline.generate(tiny_config(), seed=TINY_SEED + 1, out=tiny_dataset, resume=True)
