"""Training: ``cpuav train`` and ``torchrun --nproc_per_node=N -m model.train``.

AdamW, cosine schedule with linear warm-up, gradient clipping, bf16 autocast on CUDA, and the
paper's curriculum (:func:`curriculum`). A run directory holds ``config.yaml``,
``metrics.jsonl`` (one JSON object per logged step), ``loss.png`` and ``checkpoint.pt`` (the
latest, written atomically every ``checkpoint_every`` steps and at the end). ``--resume``
continues exactly where the run stopped: every random draw is a pure function of (seed, step)
or is restored from the checkpoint, so a resumed CPU run equals an uninterrupted one bit for bit.

Multi-process: under ``torchrun`` each rank takes every WORLD_SIZE-th sample of the epoch's
permutation (gloo on CPU, NCCL on CUDA); gradients are averaged by DDP, only rank 0 writes.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset, Sampler

from coperception_uavs.errors import UserError
from coperception_uavs.io import write_text
from devkit.torch_dataset import CollabDatasetConfig, CollabDetectionDataset, collate
from model import checkpoint
from model.config import (
    RunConfig,
    TrainConfig,
    add_train_arguments,
    config_from_args,
    run_config_to_dict,
)
from model.detector import CollabOutput
from model.inputs import CommPlan, batch_inputs, batch_targets
from model.losses import DetectionLoss
from model.methods import build_detector, plan_for_budget

log = logging.getLogger(__name__)

METRICS = "metrics.jsonl"
LOSS_PLOT = "loss.png"


class TrainingError(UserError):
    """Training cannot go on (a non-finite loss, a run directory that does not fit)."""


# --------------------------------------------------------------------------- data
def dataset_config(cfg: RunConfig) -> CollabDatasetConfig:
    """The dataset options a model needs: its image size, BEV grid and classes."""
    m, t = cfg.model, cfg.train
    return CollabDatasetConfig(
        image_size=m.encoder.image_size,
        bev_range_m=m.grid.range_m,
        bev_m_per_cell=m.grid.m_per_cell,
        classes=m.classes,
        max_agents=t.max_agents or None,
        shuffle_agents=t.shuffle_agents,
        loc_noise_std_m=t.loc_noise_std_m,
        loc_noise_std_deg=t.loc_noise_std_deg,
        seed=t.seed,
    )


class EpochSampler(Sampler[int]):
    """Deterministic shuffling: epoch e's order is a permutation seeded by (seed, e); rank r
    of W takes positions r, r+W, ...; ``skip`` drops the first indices (resuming mid-epoch)."""

    def __init__(self, size: int, seed: int, epoch: int, rank: int, world: int, skip: int = 0):
        self.size, self.seed, self.epoch = size, seed, epoch
        self.rank, self.world, self.skip = rank, world, skip

    def _order(self) -> list[int]:
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7919, self.epoch]))
        return rng.permutation(self.size)[self.rank :: self.world].tolist()

    def __iter__(self) -> Iterator[int]:
        return iter(self._order()[self.skip :])

    def __len__(self) -> int:
        return max(0, len(self._order()) - self.skip)


def _batches(
    dataset: Dataset, cfg: TrainConfig, start_step: int, rank: int, world: int
) -> Iterator[dict[str, Any]]:
    """Endless batches from ``start_step`` on; an epoch is the steps that cover the dataset."""
    per_rank = math.ceil(len(dataset) / world)
    steps_per_epoch = max(1, per_rank // cfg.batch_size)
    epoch, offset = divmod(start_step, steps_per_epoch)
    while True:
        sampler = EpochSampler(len(dataset), cfg.seed, epoch, rank, world, offset * cfg.batch_size)
        loader = DataLoader(
            dataset,
            batch_size=cfg.batch_size,
            sampler=sampler,
            collate_fn=collate,
            num_workers=cfg.workers,
            drop_last=True,
            persistent_workers=False,
        )
        yield from loader
        epoch, offset = epoch + 1, 0


# --------------------------------------------------------------------------- curriculum
def curriculum(step: int, cfg: TrainConfig) -> tuple[int, float]:
    """(rounds, budget fraction) of a training step.

    Warm phase (the first ``curriculum_fraction`` of the steps): both grow linearly, the budget
    from 0 to 1 and the rounds from 1 to ``max_rounds``. Then rounds ~ U{1..max_rounds} and the
    budget is the random-K proxy U(0, 1) of PAPER_NOTES (K = budget · H · W cells), drawn from a
    generator seeded by (seed, step) so that a resumed run draws the same.
    """
    warm = int(cfg.curriculum_fraction * cfg.steps)
    if step < warm:
        progress = (step + 1) / warm
        return 1 + min(cfg.max_rounds - 1, int(progress * cfg.max_rounds)), progress
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 104729, step]))
    return int(rng.integers(1, cfg.max_rounds + 1)), float(rng.uniform(0.0, 1.0))


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up to 1, then cosine decay to 0 at ``cfg.steps``."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    span = max(1, cfg.steps - cfg.warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - cfg.warmup_steps) / span)))


# --------------------------------------------------------------------------- objective
class TrainingObjective(nn.Module):
    """Detector + loss as one module (what DDP wraps): the loss of a batch, summed over every
    round's output and every agent as ego, plus the single-agent output weighted by
    ``single_loss_weight`` (it trains the confidence generator on un-fused features)."""

    def __init__(self, detector: nn.Module, single_loss_weight: float):
        super().__init__()
        self.detector = detector
        self.criterion = DetectionLoss()
        self.single_loss_weight = single_loss_weight

    def sample_loss(
        self, output: CollabOutput, target: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The loss of one sample's output against its targets (every agent as ego)."""
        total = torch.zeros((), device=target["heatmap"].device)
        parts: dict[str, float] = {}
        for maps, weight in output.loss_terms(self.single_loss_weight):
            loss = self.criterion(maps, target)
            total = total + weight * loss.total
            for name, value in loss.as_floats().items():
                if name != "total":
                    parts[name] = parts.get(name, 0.0) + weight * value
        return total, parts

    def forward(
        self, batch: dict[str, Any], plans: Sequence[CommPlan]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        device = next(self.parameters()).device
        inputs = [x.to(device) for x in batch_inputs(batch)]
        targets = batch_targets(batch, device)
        total = torch.zeros((), device=device)
        parts: dict[str, float] = {}
        for sample, target, plan in zip(inputs, targets, plans, strict=True):
            loss, sample_parts = self.sample_loss(self.detector(sample, plan), target)
            total = total + loss
            for name, value in sample_parts.items():
                parts[name] = parts.get(name, 0.0) + value
        scale = 1.0 / len(inputs)
        return total * scale, {k: v * scale for k, v in parts.items()}


# --------------------------------------------------------------------------- state
@dataclass
class TrainState:
    objective: TrainingObjective
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LambdaLR
    step: int = 0


def _rng_states() -> dict[str, Any]:
    """The global torch generator's state (every other draw of a run is a pure function of
    (seed, step), or comes from the dataset's per-index generators)."""
    states = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def _set_rng_states(states: dict[str, Any]) -> None:
    if "torch" in states:
        torch.set_rng_state(states["torch"])
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


def _build_state(cfg: RunConfig, device: torch.device) -> TrainState:
    torch.manual_seed(cfg.train.seed)
    detector = build_detector(cfg.model)
    objective = TrainingObjective(detector, cfg.train.single_loss_weight).to(device)
    optimizer = torch.optim.AdamW(
        objective.parameters(), lr=cfg.train.lr, weight_decay=cfg.train.weight_decay
    )
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg.train))
    return TrainState(objective, optimizer, scheduler)


def _save(run_dir: Path, cfg: RunConfig, state: TrainState) -> None:
    checkpoint.save(
        run_dir / checkpoint.LATEST,
        cfg,
        state.step,
        state.objective.detector.state_dict(),
        {
            "optimizer": state.optimizer.state_dict(),
            "scheduler": state.scheduler.state_dict(),
            "rng": _rng_states(),
        },
    )


def _restore(run_dir: Path, cfg: RunConfig, state: TrainState) -> None:
    ckpt = checkpoint.load(run_dir)
    if run_config_to_dict(replace(ckpt.config, train=cfg.train)) != run_config_to_dict(cfg):
        raise TrainingError(
            f"{run_dir}: --resume with a different model config than the run was started with"
        )
    state.objective.detector.load_state_dict(ckpt.model)
    state.optimizer.load_state_dict(ckpt.training["optimizer"])
    state.scheduler.load_state_dict(ckpt.training["scheduler"])
    _set_rng_states(ckpt.training.get("rng", {}))
    state.step = ckpt.step


# --------------------------------------------------------------------------- metrics
def _trim_metrics(path: Path, last_step: int) -> None:
    """Drop logged lines past the checkpoint a resumed run restarts from."""
    if not path.exists():
        return
    kept = [line for line in path.read_text().splitlines() if json.loads(line)["step"] <= last_step]
    write_text(path, "".join(line + "\n" for line in kept))


def plot_losses(metrics_path: Path, out: Path) -> None:
    """``loss.png``: the total loss and its parts against the step (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in metrics_path.read_text().splitlines()]
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    steps = [r["step"] for r in rows]
    for key in ("loss", "heatmap", "offset", "size", "z", "rot"):
        if key in rows[0]:
            ax.plot(steps, [r[key] for r in rows], label=key, lw=2 if key == "loss" else 1)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from coperception_uavs.io import atomic_path

    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


# --------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class StepReport:
    """What a progress callback sees after each step."""

    step: int
    total_steps: int
    loss: float
    samples_per_s: float


@dataclass(frozen=True)
class TrainSummary:
    run_dir: Path
    checkpoint: Path
    loss_plot: Path
    steps: int
    first_loss: float | None
    last_loss: float | None
    seconds: float
    detector: nn.Module  # the trained detector (this rank's copy)

    def __str__(self) -> str:
        losses = ""
        if self.first_loss is not None and self.last_loss is not None:
            losses = f", loss {self.first_loss:.3f} -> {self.last_loss:.3f}"
        return (
            f"trained {self.steps} steps in {self.seconds:.0f} s{losses}\n"
            f"checkpoint: {self.checkpoint}\nloss plot: {self.loss_plot}"
        )


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available")
    if name not in ("cpu", "cuda"):
        raise UserError(f"--device: expected auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def _distributed(device: torch.device) -> tuple[int, int]:
    """(rank, world size); starts the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return 0, 1
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return dist.get_rank(), world


def _step(
    state: TrainState,
    model: nn.Module,
    batch: dict[str, Any],
    cfg: RunConfig,
    device: torch.device,
) -> tuple[float, dict[str, float]]:
    detector = state.objective.detector
    rounds, budget = curriculum(state.step, cfg.train)
    plans = [plan_for_budget(detector, budget, rounds)] * len(batch["images"])
    state.optimizer.zero_grad(set_to_none=True)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda"):
        loss, parts = model(batch, plans)
    if not torch.isfinite(loss):
        raise TrainingError(
            f"loss became non-finite at step {state.step + 1}; the last good checkpoint is kept"
        )
    loss.backward()
    torch.nn.utils.clip_grad_norm_(state.objective.parameters(), cfg.train.grad_clip)
    state.optimizer.step()
    state.scheduler.step()
    state.step += 1
    return float(loss.detach()), parts


def train(
    data: str | Path,
    run_dir: str | Path,
    cfg: RunConfig,
    *,
    device: str = "auto",
    version: str | None = None,
    resume: bool = False,
    on_step: Callable[[StepReport], None] | None = None,
) -> TrainSummary:
    """Train ``cfg.model`` on ``data`` up to ``cfg.train.steps`` steps in total."""
    run_dir = Path(run_dir)
    torch_device = resolve_device(device)
    rank, world = _distributed(torch_device)
    if run_dir.joinpath(checkpoint.LATEST).exists() and not resume:
        raise TrainingError(f"{run_dir} already holds a run; pass --resume or another --out")
    dataset = CollabDetectionDataset(data, cfg.train.split, dataset_config(cfg), version=version)
    if len(dataset) < cfg.train.batch_size * world:
        raise TrainingError(
            f"split {cfg.train.split!r} has {len(dataset)} samples, fewer than one batch"
        )
    state = _build_state(cfg, torch_device)
    if resume and run_dir.joinpath(checkpoint.LATEST).exists():
        _restore(run_dir, cfg, state)
    model: nn.Module = state.objective
    if world > 1:
        model = nn.parallel.DistributedDataParallel(model, find_unused_parameters=True)
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_text(run_dir / "config.json", json.dumps(run_config_to_dict(cfg), indent=1) + "\n")
        _trim_metrics(run_dir / METRICS, state.step)
    losses: list[float] = []
    started, last_time = time.perf_counter(), time.perf_counter()
    batches = _batches(dataset, cfg.train, state.step, rank, world)
    model.train()
    while state.step < cfg.train.steps:
        loss, parts = _step(state, model, next(batches), cfg, torch_device)
        losses.append(loss)
        now = time.perf_counter()
        rate = cfg.train.batch_size * world / max(now - last_time, 1e-9)
        last_time = now
        if rank != 0:
            continue
        if state.step % cfg.train.log_every == 0 or state.step == cfg.train.steps:
            row = {"step": state.step, "loss": loss, **parts}
            row.update(lr=state.scheduler.get_last_lr()[0], samples_per_s=rate)
            with open(run_dir / METRICS, "a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")
        if state.step % cfg.train.checkpoint_every == 0 or state.step == cfg.train.steps:
            _save(run_dir, cfg, state)
        if on_step is not None:
            on_step(StepReport(state.step, cfg.train.steps, loss, rate))
    if rank == 0:
        if not run_dir.joinpath(checkpoint.LATEST).exists():
            _save(run_dir, cfg, state)
        plot_losses(run_dir / METRICS, run_dir / LOSS_PLOT)
    if world > 1:
        dist.barrier()
    return TrainSummary(
        run_dir,
        run_dir / checkpoint.LATEST,
        run_dir / LOSS_PLOT,
        state.step,
        losses[0] if losses else None,
        losses[-1] if losses else None,
        time.perf_counter() - started,
        state.objective.detector,
    )


# --------------------------------------------------------------------------- command line
def main(argv: Sequence[str] | None = None) -> int:
    """``torchrun --nproc_per_node=N -m model.train ARGS`` (the same ARGS as ``cpuav train``)."""
    parser = argparse.ArgumentParser(prog="python -m model.train")
    add_train_arguments(parser)
    args = parser.parse_args(argv)
    rank = int(os.environ.get("RANK", "0"))
    bar = None

    def report(r: StepReport) -> None:
        nonlocal bar
        if rank != 0:
            return
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=r.total_steps, initial=r.step - 1, unit="step")
        bar.n = r.step
        bar.set_postfix(loss=f"{r.loss:.3f}", samples_s=f"{r.samples_per_s:.2f}")
        bar.refresh()

    try:
        summary = train(
            args.data, args.out, config_from_args(args), device=args.device,
            version=args.version, resume=args.resume, on_step=report,
        )  # fmt: skip
    except UserError as e:
        print(str(e), file=sys.stderr)
        return 2
    finally:
        if bar is not None:
            bar.close()
    if rank == 0:
        print(summary)
    if dist.is_initialized():
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
