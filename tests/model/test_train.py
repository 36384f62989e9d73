"""model.training.train and model.training.objective: curriculum, exact resume, divergence, DDP, metrics, progress
reports and the command line."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from coperception_uavs import cli
from model.config import DEFAULT_BUDGETS, TrainConfig
from model.runtime import checkpoint
from model.training import objective, train
from tests.model.conftest import small_run_config


class Interrupted(Exception):
    pass


def _train(
    data: Path,
    run_dir: Path,
    steps: int,
    resume: bool = False,
    stop_at: int | None = None,
    reports: list | None = None,
    **options,
):
    cfg = small_run_config(steps=steps, **options)

    def on_step(report: train.StepReport) -> None:
        if reports is not None:
            reports.append(report)
        if report.step == stop_at and report.loss is not None:  # right after that checkpoint
            raise Interrupted

    return train.train(data, run_dir, cfg, device="cpu", resume=resume, on_step=on_step)


def _metrics(run_dir: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / train.METRICS).read_text().splitlines()]
    for row in rows:
        row.pop("samples_per_s")
    return rows


def test_curriculum_grows_then_samples() -> None:
    cfg = TrainConfig(steps=100, curriculum_fraction=0.3, max_rounds=3)
    warm = [objective.curriculum(s, cfg) for s in range(30)]
    budgets = [b for _, b in warm]
    assert budgets == sorted(budgets) and budgets[-1] == 1.0
    assert [r for r, _ in warm] == sorted(r for r, _ in warm) and warm[-1][0] == 3
    later = [objective.curriculum(s, cfg) for s in range(30, 100)]
    assert {r for r, _ in later} == {1, 2, 3}
    partial = [b for _, b in later if b < 1.0]
    assert len(set(partial)) == len(partial)  # random, and a pure function of the step
    assert later == [objective.curriculum(s, cfg) for s in range(30, 100)]


def test_the_headline_settings_get_their_exact_share_of_the_steps() -> None:
    # The benchmark's fine-tuning: 100 steps, 3 rounds, a 30-step warm phase (9 of its steps
    # at 1 round, none at the full budget or <= 1/100 of it). The 70 later steps are 8 whole
    # cycles of the 8 slots and 6 more: 4 * 8 + 3 full-budget slots, 2 * 8 + 2 low ones,
    # 8 multi-round ones. Before the slots it was 8 / 9 / 67 %.
    cfg = TrainConfig(steps=100, curriculum_fraction=0.3, max_rounds=3)
    assert objective.step_shares(cfg) == {"full": 0.35, "low": 0.18, "rounds": 0.29}
    one_round = TrainConfig(steps=100, curriculum_fraction=0.3, max_rounds=1)
    # warm: 30 steps at 1 round, the last at the full budget; the rounds slots train 1 round
    assert objective.step_shares(one_round) == {"full": 0.36, "low": 0.18, "rounds": 0.0}


def test_the_training_mix_covers_every_evaluated_budget() -> None:
    cfg = TrainConfig(steps=4000, curriculum_fraction=0.0, max_rounds=3, seed=3)
    draws = [objective.curriculum(s, cfg) for s in range(cfg.steps)]
    budgets = np.array([b for _, b in draws])
    rounds = np.array([r for r, _ in draws])
    low = min(DEFAULT_BUDGETS)
    assert budgets.min() >= low and budgets.max() == 1.0
    decades = np.floor(np.log10(budgets[budgets < 1.0]) - np.log10(low)).astype(int)
    assert set(decades.tolist()) == {0, 1, 2}  # 0.001-0.01, 0.01-0.1, 0.1-1 all trained
    one = rounds == 1
    assert (one & (budgets == 1.0)).mean() == 0.5 and (one & (budgets <= 0.01)).mean() == 0.25
    assert set(rounds.tolist()) == {1, 2, 3} and (rounds > 1).mean() == 1 / 8


def test_lr_warms_up_then_decays() -> None:
    cfg = TrainConfig(steps=50, warmup_steps=5)
    factors = [objective.lr_factor(s, cfg) for s in range(50)]
    assert factors[:5] == [0.2, 0.4, 0.6, 0.8, 1.0]
    assert all(a >= b for a, b in zip(factors[4:], factors[5:], strict=False))


def test_resume_equals_an_uninterrupted_run(tiny_dataset: Path, tmp_path: Path) -> None:
    straight = _train(tiny_dataset, tmp_path / "straight", steps=4)
    with pytest.raises(Interrupted):
        _train(tiny_dataset, tmp_path / "resumed", steps=4, stop_at=2)
    assert checkpoint.load(tmp_path / "resumed").step == 2
    reports: list[train.StepReport] = []
    resumed = _train(tiny_dataset, tmp_path / "resumed", steps=4, resume=True, reports=reports)
    assert (straight.steps, resumed.steps, resumed.last_step) == (4, 2, 4)  # steps trained now
    assert "trained 2 steps (now at step 4)" in str(resumed)
    # the progress reports: the start (no loss yet) and then every step, each counted once
    assert [(r.step, r.loss is None) for r in reports] == [(2, True), (3, False), (4, False)]
    a, b = checkpoint.load(straight.run_dir), checkpoint.load(resumed.run_dir)
    assert a.step == b.step == 4
    assert a.model.keys() == b.model.keys()
    for key in a.model:
        assert torch.equal(a.model[key], b.model[key]), key
    assert _metrics(straight.run_dir) == _metrics(resumed.run_dir)
    assert (resumed.run_dir / train.LOSS_PLOT).stat().st_size > 0


def test_refuses_to_overwrite_a_run(tiny_dataset: Path, tmp_path: Path) -> None:
    _train(tiny_dataset, tmp_path / "run", steps=1)
    with pytest.raises(train.TrainingError, match="--resume"):
        _train(tiny_dataset, tmp_path / "run", steps=2)


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    forward = objective.TrainingObjective.forward
    calls = {"n": 0}

    def poisoned(self, batch, plans, blind=None, late=None):
        loss, parts = forward(self, batch, plans, blind, late)
        calls["n"] += 1
        return (loss * float("nan") if calls["n"] == 3 else loss), parts

    monkeypatch.setattr(objective.TrainingObjective, "forward", poisoned)
    with pytest.raises(train.TrainingError, match="non-finite at step 3"):
        _train(tiny_dataset, tmp_path / "run", steps=5)
    assert checkpoint.load(tmp_path / "run").step == 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, data: str, out: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world)
    )
    torch.set_num_threads(1)
    summary = _train(Path(data), Path(out) / "run", steps=2, batch_size=1)
    params = torch.cat([p.detach().flatten() for p in summary.detector.parameters()])
    torch.save(params, Path(out) / f"rank{rank}.pt")


def test_two_ddp_processes_keep_identical_parameters(tiny_dataset: Path, tmp_path: Path) -> None:
    mp.spawn(_ddp_worker, args=(2, _free_port(), str(tiny_dataset), str(tmp_path)), nprocs=2)
    first, second = (torch.load(tmp_path / f"rank{r}.pt") for r in range(2))
    assert torch.equal(first, second)
    before = checkpoint.load(tmp_path / "run").model
    assert checkpoint.load(tmp_path / "run").step == 2
    assert any(v.dtype.is_floating_point for v in before.values())


def test_cli_train_reports_bad_input_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    code = cli.main(
        ["train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--set", "model.x=1"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "model.x" in err[0]


def test_the_step_bar_counts_the_first_step_from_the_start(capsys: pytest.CaptureFixture) -> None:
    from coperception_uavs.cli.args import StepBar

    with StepBar("train") as bar:
        bar.update(train.StepReport(step=3, total_steps=6, loss=None, samples_per_s=0.0))
        opened = bar.bar.start_t
        assert (bar.bar.n, bar.bar.total) == (3, 6)  # open before step 4 is taken
        for step in (4, 5):
            bar.update(train.StepReport(step=step, total_steps=6, loss=0.5, samples_per_s=1.0))
        assert bar.bar.n == 5 and bar.bar.start_t == opened
        assert bar.bar.format_dict["initial"] == 3  # the rate (hence the ETA) counts 2 steps
    assert "5/6" in capsys.readouterr().err


def test_a_bare_dataset_fits_a_bare_model(tiny_dataset: Path) -> None:
    from devkit.torch_dataset import CollabDetectionDataset
    from model.config import ModelConfig

    item = CollabDetectionDataset(tiny_dataset, "train").without_images(0)
    shape = ModelConfig().grid.grid().shape
    assert item["heatmap"].shape[-2:] == shape == (96, 176)
