"""``cpuav train`` survives faults like generation does: a ``kill -9`` then ``--resume`` ends
bit-identical to an uninterrupted run; bad input ends in one line and exit 2 (never a
traceback, never a half-written checkpoint under its final name)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import torch

from coperception_uavs import cli
from coperception_uavs.core.io import TMP_SUFFIX, write_json
from model.config import run_config_to_dict
from model.runtime import checkpoint
from model.training import train
from tests.model.conftest import small_run_config

ROOT = Path(__file__).resolve().parents[2]


def _config(tmp_path: Path, **train_options: object) -> Path:
    path = tmp_path / "small.yaml"  # JSON is YAML
    write_json(path, run_config_to_dict(small_run_config(**train_options)))
    return path


def _cpuav_train(
    capsys: pytest.CaptureFixture[str], data: Path, out: Path, *extra: str
) -> tuple[int, list[str]]:
    """``cpuav train`` in this process: exit status and the lines on stderr but the bar's."""
    code = cli.main(["train", "--data", str(data), "--out", str(out), "--device", "cpu", *extra])
    lines = capsys.readouterr().err.strip().splitlines()
    return code, [line for line in lines if not line.startswith("train:")]


def _nothing_half_written(run_dir: Path) -> None:
    assert not list(run_dir.rglob(f"*{TMP_SUFFIX}"))
    if (run_dir / checkpoint.LATEST).exists():
        checkpoint.load(run_dir)


def _metrics(run_dir: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / train.METRICS).read_text().splitlines()]
    return [{k: v for k, v in row.items() if k != "samples_per_s"} for row in rows]


def test_kill_9_then_resume_is_bit_identical(
    tiny_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = _config(tmp_path, steps=6)
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    assert _cpuav_train(capsys, tiny_dataset, straight, "--config", str(config))[0] == 0
    command = [
        sys.executable,
        "-m",
        "coperception_uavs",
        "train",
        "--data",
        str(tiny_dataset),
        "--out",
        str(killed),
        "--device",
        "cpu",
        "--config",
        str(config),
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    metrics = killed / train.METRICS
    while process.poll() is None and not (
        metrics.exists() and metrics.read_text().count("\n") >= 3
    ):
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)  # mid-run: step 3 is logged, its checkpoint is step 2
    process.wait(timeout=60)
    assert process.returncode == -signal.SIGKILL, process.stderr.read().decode()
    assert checkpoint.load(killed).step in (2, 4)  # whole, whenever the kill came
    code, err = _cpuav_train(capsys, tiny_dataset, killed, "--resume")
    assert code == 0, err
    _nothing_half_written(killed)
    a, b = checkpoint.load(straight), checkpoint.load(killed)
    assert a.step == b.step == 6
    for key in a.model:
        assert torch.equal(a.model[key], b.model[key]), key
    assert _metrics(straight) == _metrics(killed)


def test_a_foreign_or_truncated_checkpoint_is_one_line(
    tiny_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("hello, this is not a checkpoint\n")
    code, err = _cpuav_train(capsys, tiny_dataset, tmp_path / "a", "--frozen-encoder", str(text))
    assert code == 2 and len(err) == 1 and "notes.txt: not a checkpoint (a text file)" in err[0]
    config = _config(tmp_path, steps=2)
    run = tmp_path / "run"
    assert _cpuav_train(capsys, tiny_dataset, run, "--config", str(config))[0] == 0
    payload = (run / checkpoint.LATEST).read_bytes()
    (run / checkpoint.LATEST).write_bytes(payload[: len(payload) // 2])
    code, err = _cpuav_train(capsys, tiny_dataset, run, "--resume", "--steps", "4")
    assert code == 2 and len(err) == 1 and "a truncated checkpoint (" in err[0]


@pytest.mark.parametrize(("fault", "workers"), [("missing", 0), ("truncated", 1)])
def test_a_bad_image_met_mid_training_is_named(
    tiny_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], fault: str, workers: int
) -> None:
    image = sorted((tiny_copy / "samples").rglob("flight-0001__CAM_BACK_id_1__*.jpg"))[-1]
    if fault == "missing":
        image.unlink()
    else:
        image.write_bytes(image.read_bytes()[: image.stat().st_size // 2])
    config = _config(tmp_path, steps=4, workers=workers)
    run = tmp_path / "run"
    code, err = _cpuav_train(capsys, tiny_copy, run, "--config", str(config))
    assert code == 2 and len(err) == 1, err
    assert image.name in err[0] and ("truncated" in err[0]) == (fault == "truncated")
    _nothing_half_written(run)


def test_an_empty_split_is_one_line(
    tiny_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    splits = next(tiny_copy.glob("*/splits.json"))
    names = json.loads(splits.read_text())
    splits.write_text(json.dumps({**names, "couavs_train": []}))
    code, err = _cpuav_train(
        capsys, tiny_copy, tmp_path / "run", "--config", str(_config(tmp_path))
    )
    assert code == 2 and len(err) == 1 and "has no samples" in err[0]


def test_data_annotated_short_of_the_grid_is_one_line(
    tiny_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    generation = next(tiny_copy.glob("*/generation.json"))
    record = json.loads(generation.read_text())
    record["config"]["annotation"]["range_m"] = 10.0  # the 32 m test grid reaches 22.6 m
    generation.write_text(json.dumps(record))
    code, err = _cpuav_train(
        capsys, tiny_copy, tmp_path / "run", "--config", str(_config(tmp_path))
    )
    assert code == 2 and len(err) == 1
    assert "within 10 m of a UAV" in err[0] and "reaches 22.6 m" in err[0]


def test_run_directory_faults_are_one_line_before_any_work(
    tiny_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    nowhere = tmp_path / "nowhere"
    code, err = _cpuav_train(capsys, tiny_dataset, nowhere, "--resume")
    assert code == 2 and len(err) == 1 and "nothing to resume" in err[0]
    assert not nowhere.exists()
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    code, err = _cpuav_train(capsys, tmp_path / "no-data", blocker / "run")  # out checked first
    assert code == 2 and len(err) == 1 and err[0].startswith(f"--out {blocker / 'run'}: cannot")


def test_resume_with_another_config_names_the_keys(
    tiny_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    config = _config(tmp_path, steps=1)
    assert _cpuav_train(capsys, tiny_dataset, run, "--config", str(config))[0] == 0
    changed = ["--set", "train.lr=0.01", "--set", "model.head.head_channels=8", "--steps", "3"]
    code, err = _cpuav_train(
        capsys, tiny_dataset, run, "--resume", "--config", str(config), *changed
    )
    assert code == 2 and len(err) == 1
    assert err[0].endswith("model.head.head_channels, train.lr differ")
    code, err = _cpuav_train(capsys, tiny_dataset, run, "--resume", "--steps", "2")  # steps may
    assert code == 0 and checkpoint.load(run).step == 2


def test_metrics_mirror_to_tensorboard(tiny_dataset: Path, tmp_path: Path) -> None:
    pytest.importorskip("tensorboard", reason="the optional extra tensorboard is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    summary = train.train(
        tiny_dataset, tmp_path / "run", small_run_config(steps=3), device="cpu", tensorboard=True
    )
    events = EventAccumulator(str(summary.run_dir / train.TENSORBOARD))
    events.Reload()
    logged = _metrics(summary.run_dir)
    assert [(e.step, pytest.approx(e.value)) for e in events.Scalars("loss")] == [
        (row["step"], row["loss"]) for row in logged
    ]
    assert {"loss", "heatmap", "lr", "samples_per_s"} <= set(events.Tags()["scalars"])


def _broken_tables(tmp_path: Path) -> Path:
    root = tmp_path / "broken"
    (root / "v1.0").mkdir(parents=True)
    (root / "v1.0" / "scene.json").write_text("[{")
    return root


#: Data roots a run fails on before its first step.
BAD_DATA = {
    "missing": lambda tmp_path: tmp_path / "nowhere",
    "empty": lambda tmp_path: Path(tempfile.mkdtemp(dir=tmp_path)),
    "broken": _broken_tables,
}


@pytest.mark.parametrize("data", list(BAD_DATA))
def test_a_run_that_fails_on_its_data_leaves_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], data: str
) -> None:
    runs = tmp_path / "runs"
    config = _config(tmp_path)
    code, err = _cpuav_train(
        capsys, BAD_DATA[data](tmp_path), runs / "run", "--config", str(config)
    )
    assert code == 2 and len(err) == 1, err
    assert not runs.exists()


def test_a_run_that_fails_before_its_first_checkpoint_leaves_nothing_to_resume(
    tiny_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for image in (tiny_copy / "samples").rglob("*__CAM_BACK_id_*.jpg"):  # the first batch's too
        image.write_bytes(image.read_bytes()[:100])
    config = _config(tmp_path, steps=4, checkpoint_every=4)
    fresh, kept = tmp_path / "fresh", tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine\n")
    for run in (fresh, kept):
        code, err = _cpuav_train(capsys, tiny_copy, run, "--config", str(config))
        assert code == 2 and len(err) == 1 and "truncated" in err[0], err
    assert not fresh.exists()
    assert [p.name for p in kept.iterdir()] == ["notes.txt"]
    code, err = _cpuav_train(capsys, tiny_copy, fresh, "--resume")
    assert code == 2 and len(err) == 1 and "nothing to resume" in err[0]
