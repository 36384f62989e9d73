"""Sweeps between keyframes (``dataset.sweeps_per_sample``) against the official nuscenes-devkit:
unannotated camera frames chained between the keyframes, an ego pose at each, validated."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from PIL import Image

from tests.conftest import TINY_OVERRIDES, TINY_SEED

matplotlib.use("Agg")

from nuscenes.nuscenes import NuScenes  # noqa: E402

from coperception_uavs.core import config  # noqa: E402
from devkit import export_layout, stats  # noqa: E402
from devkit.validate import validate  # noqa: E402
from generator.run import pipeline  # noqa: E402
from generator.scene.flight import plan_swarm  # noqa: E402

SWEEPS = 2
SAMPLES = 3
ONE_FLIGHT = (*TINY_OVERRIDES, f"dataset.samples_per_flight={SAMPLES}", "dataset.max_flights=1")


def _config(sweeps: int) -> config.GenerationConfig:
    return config.resolve("tiny", overrides=(*ONE_FLIGHT, f"dataset.sweeps_per_sample={sweeps}"))


@pytest.fixture(scope="module")
def roots(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """The same one-flight dataset without sweeps and with two sweeps per sample."""
    out = {}
    for sweeps in (0, SWEEPS):
        out[sweeps] = tmp_path_factory.mktemp(f"sweeps{sweeps}") / "dataroot"
        pipeline.generate(_config(sweeps), seed=TINY_SEED, out=out[sweeps])
    return out


@pytest.fixture(scope="module")
def nusc(roots: dict[int, Path]) -> NuScenes:
    return NuScenes(_config(SWEEPS).dataset.version, str(roots[SWEEPS]), verbose=False)


def _table(root: Path, name: str) -> list[dict]:
    return json.loads((root / _config(0).dataset.version / f"{name}.json").read_text())


def test_every_camera_chains_keyframes_and_sweeps_in_time(nusc: NuScenes) -> None:
    cfg = _config(SWEEPS)
    channels = 5 * cfg.swarm.num_uavs
    frames = SAMPLES + (SAMPLES - 1) * SWEEPS
    assert len(nusc.sample_data) == frames * channels
    flight = plan_swarm(cfg, TINY_SEED, config.flight_plan(cfg)[0])
    start = nusc.sample[0]["timestamp"]
    step_us = cfg.dataset.sample_interval_s * 1e6 / (SWEEPS + 1)
    for channel, first in nusc.sample[0]["data"].items():
        chain, token = [], first
        while token:
            chain.append(nusc.get("sample_data", token))
            token = chain[-1]["next"]
        assert [sd["is_key_frame"] for sd in chain] == [True, False, False] * (SAMPLES - 1) + [True]
        assert [sd["prev"] for sd in chain] == [""] + [sd["token"] for sd in chain[:-1]]
        np.testing.assert_allclose(
            [sd["timestamp"] - start for sd in chain], np.arange(frames) * step_us, atol=1
        )
        uav = int(channel.rsplit("_", 1)[1])
        for k, sd in enumerate(chain):
            ego = nusc.get("ego_pose", sd["ego_pose_token"])
            assert ego["timestamp"] == sd["timestamp"]
            positions, rotations = flight.poses(k * step_us / 1e6)
            np.testing.assert_allclose(ego["translation"], positions[uav], atol=1e-6)
            np.testing.assert_allclose(ego["rotation"], rotations[uav], atol=1e-6)
            # a sweep belongs to the nearer keyframe (the later one at a tie)
            owner = round(k / (SWEEPS + 1) + 1e-9)
            assert sd["sample_token"] == nusc.sample[owner]["token"]
            assert sd["filename"].startswith("samples/" if sd["is_key_frame"] else "sweeps/")


def test_samples_hold_keyframes_only_and_sweeps_carry_no_annotations(
    nusc: NuScenes, roots: dict[int, Path]
) -> None:
    sweeps = {sd["token"] for sd in nusc.sample_data if not sd["is_key_frame"]}
    assert len(sweeps) == (SAMPLES - 1) * SWEEPS * 5 * _config(SWEEPS).swarm.num_uavs
    for sample in nusc.sample:
        assert not sweeps & set(sample["data"].values())
    on_images = {r["sample_data_token"] for r in _table(roots[SWEEPS], "image_annotations")}
    assert on_images and not sweeps & on_images
    assert len(nusc.sample_annotation) == len(_table(roots[0], "sample_annotation"))


def test_sweeps_are_pictures_without_sidecars(nusc: NuScenes, roots: dict[int, Path]) -> None:
    cfg = _config(SWEEPS)
    for sd in nusc.sample_data:
        if not sd["is_key_frame"]:
            path = roots[SWEEPS] / sd["filename"]
            with Image.open(path) as image:
                assert (image.format, image.size) == ("JPEG", (cfg.rig.width, cfg.rig.height))
            assert not list(path.parent.glob(path.stem + "_*"))


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_sweeps_change_no_keyframe(roots: dict[int, Path]) -> None:
    """Keyframe records, annotations and pictures are those of the run without sweeps."""
    for name in ("sample", "sample_annotation", "image_annotations", "bev_map", "instance"):
        assert _table(roots[SWEEPS], name) == _table(roots[0], name)
    plain = {sd["token"]: sd for sd in _table(roots[0], "sample_data")}
    with_sweeps = {sd["token"]: sd for sd in _table(roots[SWEEPS], "sample_data")}
    for token, sd in plain.items():
        chained = with_sweeps[token]
        assert {k: v for k, v in chained.items() if k not in ("prev", "next")} == {
            k: v for k, v in sd.items() if k not in ("prev", "next")
        }
    for picture in (roots[0] / "samples").rglob("*"):
        if picture.is_file():
            twin = roots[SWEEPS] / picture.relative_to(roots[0])
            assert _digest(twin) == _digest(picture), picture.name


def test_the_cop_uavs_export_holds_the_keyframes_alone(roots: dict[int, Path], tmp_path) -> None:
    """The public loaders read keyframes only: the export of a dataset with sweeps is that of
    the same dataset without them."""
    exported = {}
    for sweeps, root in roots.items():
        exported[sweeps] = tmp_path / f"export{sweeps}"
        export_layout.export(root, exported[sweeps], "cop-uavs")
    (version,) = (p.name for p in exported[0].iterdir() if p.name.startswith("v1.0"))
    for table in sorted((exported[0] / version).glob("*.json")):
        if table.name == "export.json":  # names its source folder
            continue
        twin = exported[SWEEPS] / version / table.name
        assert json.loads(twin.read_text()) == json.loads(table.read_text()), table.name
    assert not (exported[SWEEPS] / "sweeps").exists()


def test_stats_count_the_sweeps_as_images_without_boxes(roots: dict[int, Path]) -> None:
    plain, with_sweeps = stats.compute(roots[0]), stats.compute(roots[SWEEPS])
    sweeps = (SAMPLES - 1) * SWEEPS * 5 * _config(SWEEPS).swarm.num_uavs
    assert with_sweeps["images"] == plain["images"] + sweeps
    assert with_sweeps["boxes_per_image"] == plain["boxes_per_image"]
    assert with_sweeps["boxes"] == plain["boxes"]


def test_a_merge_carries_the_sweeps(roots: dict[int, Path], tmp_path) -> None:
    merged = tmp_path / "merged"
    pipeline.merge([roots[SWEEPS]], merged)
    assert _tree(merged) == _tree(roots[SWEEPS])


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): _digest(p) for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_dataset_with_sweeps_validates(roots: dict[int, Path]) -> None:
    report = validate(roots[SWEEPS])
    assert report.ok, report.format()


def test_validate_refuses_a_sweep_with_an_annotation(roots: dict[int, Path], tmp_path) -> None:
    root = tmp_path / "copy"
    shutil.copytree(roots[SWEEPS], root)
    path = root / _config(0).dataset.version / "image_annotations.json"
    records = json.loads(path.read_text())
    sweep = next(sd for sd in _table(root, "sample_data") if not sd["is_key_frame"])
    records[0].update(sample_data_token=sweep["token"], filename=sweep["filename"])
    path.write_text(json.dumps(records))
    report = validate(root)
    assert not report.ok and "annotates a sweep" in report.format()


def test_negative_sweeps_are_one_config_error(tmp_path: Path) -> None:
    out = tmp_path / "out"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "coperception_uavs",
            "generate",
            "--preset",
            "tiny",
            "--set",
            "dataset.sweeps_per_sample=-1",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert "dataset.sweeps_per_sample" in line and "must be in [0, 99]" in line
    assert not out.exists()
