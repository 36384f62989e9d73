"""Training: ``cpuav train``, or ``torchrun --nproc_per_node=N -m coperception_uavs train ...``.

AdamW, cosine schedule with linear warm-up, gradient clipping, bf16 autocast on CUDA, and the
paper's curriculum (``model.training.objective``). A run directory holds ``config.json``,
``metrics.jsonl`` (one JSON object per logged step; mirrored to ``tensorboard/`` on request),
``loss.png`` and ``checkpoint.pt`` (the latest, written atomically every ``checkpoint_every``
steps and at the end). ``--resume`` continues exactly where the run stopped, even after a
``kill -9``: every random draw is a pure function of (seed, step) or is restored from the
checkpoint, so a resumed CPU run equals an uninterrupted one bit for bit.

With ``train.frozen_encoder`` the run starts from that checkpoint's encoder and head and keeps
the encoder fixed; ``train.cache_features`` then computes its features once per sample (a
feature source of ``model.runtime.data``, the same step and losses); ``train.init_from`` starts
from those weights end to end; ``train.latency_ms`` trains with late messages (``latency_egos``).

Multi-process: under ``torchrun`` each rank takes every WORLD_SIZE-th sample of the epoch's
permutation (gloo on CPU, NCCL on CUDA); gradients are averaged by DDP, only rank 0 writes.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset, Sampler

from coperception_uavs.core.errors import UserError
from coperception_uavs.core.io import atomic_path, remove_partials, write_text
from devkit.torch_dataset import CollabDetectionDataset, collate
from model.config import RunConfig, TrainConfig, run_config_to_dict
from model.encoding.inputs import CommPlan
from model.methods.registry import build_detector, plan_for_budget
from model.runtime import checkpoint
from model.runtime.data import FeatureSource, dataset_config, feature_source, resolve_device
from model.training.distill import distillation_of
from model.training.objective import (
    TrainingObjective,
    blind_agents,
    curriculum,
    epoch_order,
    latency_egos,
    lr_factor,
)
from model.training.progress import StepRate

log = logging.getLogger(__name__)

RUN_CONFIG = "config.json"
METRICS = "metrics.jsonl"
LOSS_PLOT = "loss.png"
TENSORBOARD = "tensorboard"
#: Config keys a resumed run may change: they do not change what is computed.
RESUMABLE_KEYS = ("train.steps", "train.workers", "train.cache_features")


class TrainingError(UserError):
    """Training cannot go on (a non-finite loss, a run directory or data that does not fit)."""


# --------------------------------------------------------------------------- data
class EpochSampler(Sampler[int]):
    """Deterministic shuffling: epoch e's order is :func:`epoch_order`; rank r of W takes
    positions r, r+W, ...; ``skip`` drops the first indices (resuming mid-epoch)."""

    def __init__(self, size: int, seed: int, epoch: int, rank: int, world: int, skip: int = 0):
        self.size, self.seed, self.epoch = size, seed, epoch
        self.rank, self.world, self.skip = rank, world, skip

    def _order(self) -> list[int]:
        return epoch_order(self.size, self.seed, self.epoch)[self.rank :: self.world].tolist()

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
        try:
            yield from loader
        except UserError as e:  # from a worker, its message wrapped in a traceback's text
            raise TrainingError(_last_line(str(e))) from None
        epoch, offset = epoch + 1, 0


def _last_line(message: str) -> str:
    """The error itself out of a DataLoader worker's re-raised message."""
    last = message.strip().splitlines()[-1]
    head, sep, tail = last.partition(": ")
    return tail if sep and "Error" in head and " " not in head else last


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


def build_state(cfg: RunConfig, device: torch.device, source: FeatureSource) -> TrainState:
    """A fresh detector of ``cfg`` with its objective, AdamW (over what trains) and schedule."""
    torch.manual_seed(cfg.train.seed)
    distillation = distillation_of(cfg, device)
    objective = TrainingObjective(
        build_detector(cfg.model), cfg.train.single_loss_weight, source, distillation
    ).to(device)
    groups = objective.param_groups(cfg.train.trust_lr)
    optimizer = torch.optim.AdamW(groups, lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)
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


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def config_differences(a: RunConfig, b: RunConfig) -> list[str]:
    """The dotted keys whose values differ between two run configs."""
    flat_a, flat_b = _flat(run_config_to_dict(a)), _flat(run_config_to_dict(b))
    return [k for k in sorted(flat_a.keys() | flat_b.keys()) if flat_a.get(k) != flat_b.get(k)]


def _restore(run_dir: Path, cfg: RunConfig, state: TrainState) -> None:
    ckpt = checkpoint.load(run_dir)
    differ = [k for k in config_differences(ckpt.config, cfg) if k not in RESUMABLE_KEYS]
    if differ:
        raise TrainingError(
            f"{run_dir}: --resume with another config than the run's: {', '.join(differ)} differ"
        )
    state.objective.detector.load_state_dict(ckpt.model)
    state.optimizer.load_state_dict(ckpt.training["optimizer"])
    state.scheduler.load_state_dict(ckpt.training["scheduler"])
    _set_rng_states(ckpt.training.get("rng", {}))
    state.step = ckpt.step


def starting_checkpoint(cfg: RunConfig) -> checkpoint.Checkpoint:
    """The checkpoint the run starts from (``train.frozen_encoder`` or ``train.init_from``),
    whose encoder and head must fit this run's model."""
    flag = "--frozen-encoder" if cfg.train.frozen_encoder else "train.init_from"
    ckpt = checkpoint.load(cfg.train.frozen_encoder or cfg.train.init_from)
    shared = ("model.classes", "model.grid", "model.encoder", "model.head.head_channels")
    differ = [k for k in config_differences(ckpt.config, cfg) if k.startswith(shared)]
    if differ:
        raise TrainingError(
            f"{flag} {ckpt.path}: its model differs from this run's in {', '.join(differ)}"
        )
    return ckpt


# --------------------------------------------------------------------------- metrics
class MetricsLog:
    """``metrics.jsonl`` (appended line by line), mirrored to TensorBoard when asked."""

    def __init__(self, run_dir: Path, start_step: int, tensorboard: bool):
        self.path = run_dir / METRICS
        _trim_metrics(self.path, start_step)
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise TrainingError(
                    "--tensorboard needs the tensorboard package: "
                    "pip install 'coperception-uavs[tensorboard]'"
                ) from None
            self.writer = SummaryWriter(str(run_dir / TENSORBOARD), purge_step=start_step + 1)

    def write(self, row: dict[str, float]) -> None:
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")
        if self.writer is not None:
            for key, value in row.items():
                if key != "step":
                    self.writer.add_scalar(key, value, row["step"])

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _trim_metrics(path: Path, last_step: int) -> None:
    """Drop logged lines past the checkpoint a resumed run restarts from (and a line torn by a
    kill)."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= last_step:
                kept.append(line)
        except (ValueError, KeyError, TypeError):
            continue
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
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


# --------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class StepReport:
    """What a progress callback sees: once before the first step of this session (``loss`` is
    None, ``step`` the step it starts from), then after each step."""

    step: int
    total_steps: int
    loss: float | None
    samples_per_s: float
    steps_per_s: float | None = None  # a :class:`StepRate`'s: None until a second step ended
    eta_s: float | None = None


@dataclass(frozen=True)
class TrainSummary:
    run_dir: Path
    checkpoint: Path
    loss_plot: Path
    steps: int  # trained by this call (a resumed run counts only its own)
    last_step: int
    first_loss: float | None
    last_loss: float | None
    seconds: float
    detector: nn.Module  # the trained detector (this rank's copy)

    def __str__(self) -> str:
        losses = ""
        if self.first_loss is not None and self.last_loss is not None:
            losses = f", loss {self.first_loss:.3f} -> {self.last_loss:.3f}"
        return (
            f"trained {self.steps} step{'' if self.steps == 1 else 's'} (now at step "
            f"{self.last_step}) in {self.seconds:.0f} s"
            f"{losses}\ncheckpoint: {self.checkpoint}\nloss plot: {self.loss_plot}"
        )


def _distributed(device: torch.device) -> tuple[int, int, bool]:
    """(rank, world size, whether this call started the process group) under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return 0, 1, False
    started = not dist.is_initialized()
    if started:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return dist.get_rank(), world, started


def train_step(
    state: TrainState,
    model: nn.Module,
    batch: dict[str, Any],
    cfg: RunConfig,
    device: torch.device,
    plan: CommPlan | None = None,
) -> tuple[float, dict[str, float]]:
    """One optimisation step: the loss and its parts. ``model`` is ``state.objective`` or its
    DDP wrapper; ``plan`` defaults to the curriculum's rounds and budget at this step."""
    if plan is None:
        rounds, budget = curriculum(state.step, cfg.train)
        plan = plan_for_budget(state.objective.detector, budget, rounds)
    plans, agents = [plan] * len(batch["sample_token"]), [len(p) for p in batch["ego2global"]]
    blind, late = (draw(state.step, cfg.train, agents) for draw in (blind_agents, latency_egos))
    state.optimizer.zero_grad(set_to_none=True)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda"):
        loss, parts = model(batch, plans, blind, late)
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


def check_run_dir(run_dir: Path, resume: bool) -> None:
    """Refuse a run directory that does not fit before any work: a run to resume that is not
    there, a finished one not to be overwritten, or a place that cannot be written."""
    if resume and not run_dir.is_dir():
        raise TrainingError(f"--resume: {run_dir} does not exist (nothing to resume)")
    if run_dir.joinpath(checkpoint.LATEST).exists() and not resume:
        raise TrainingError(f"{run_dir} already holds a run; pass --resume or another --out")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with atomic_path(run_dir / ".write-test") as probe:
            probe.write_bytes(b"")
        (run_dir / ".write-test").unlink()
        remove_partials(run_dir)  # what a killed run's atomic writes left
    except OSError as e:
        raise TrainingError(f"--out {run_dir}: cannot write there ({e.strerror or e})") from None


def train(
    data: str | Path,
    run_dir: str | Path,
    cfg: RunConfig,
    *,
    device: str = "auto",
    version: str | None = None,
    layout: str | None = None,
    resume: bool = False,
    features: FeatureSource | None = None,
    tensorboard: bool = False,
    on_step: Callable[[StepReport], None] | None = None,
) -> TrainSummary:
    """Train ``cfg.model`` on ``data`` up to ``cfg.train.steps`` steps in total.

    ``features`` overrides the feature source ``cfg.train`` asks for (e.g. one
    :class:`~model.runtime.data.CachedFeatures` shared by several runs on one frozen encoder).
    """
    run_dir = Path(run_dir)
    torch_device = resolve_device(device)
    rank, world, own_group = _distributed(torch_device)
    if rank == 0:
        check_run_dir(run_dir, resume)
    source = features if features is not None else feature_source(cfg.train)
    if source.frozen != bool(cfg.train.frozen_encoder):
        raise TrainingError("a frozen feature source needs train.frozen_encoder, and only it")
    resuming = resume and run_dir.joinpath(checkpoint.LATEST).exists()
    starts_from = cfg.train.frozen_encoder or cfg.train.init_from
    backbone = starting_checkpoint(cfg) if starts_from and not resuming else None
    dataset = CollabDetectionDataset(
        data, cfg.train.split, dataset_config(cfg), version=version, layout=layout
    )
    if len(dataset) < cfg.train.batch_size * world:
        raise TrainingError(
            f"split {cfg.train.split!r} has {len(dataset)} samples, fewer than one batch"
        )
    state = build_state(cfg, torch_device, source)
    if resuming:
        _restore(run_dir, cfg, state)
    elif backbone is not None:
        checkpoint.load_backbone(state.objective.detector, backbone)
    items = source.dataset(dataset, state.objective.detector, torch_device)
    model: nn.Module = state.objective
    if world > 1:
        # every trainable parameter gets a gradient in every forward, whatever the method, the
        # rounds and the budget (tests/model/test_train.py): no search for unused ones
        model = nn.parallel.DistributedDataParallel(model)
    metrics = None
    if rank == 0:
        write_text(run_dir / RUN_CONFIG, json.dumps(run_config_to_dict(cfg), indent=1) + "\n")
        metrics = MetricsLog(run_dir, state.step, tensorboard)
    try:
        losses, seconds = _loop(state, model, items, cfg, torch_device, run_dir, metrics, on_step)
    finally:
        if metrics is not None:
            metrics.close()
    if rank == 0:
        if not run_dir.joinpath(checkpoint.LATEST).exists():
            _save(run_dir, cfg, state)
        plot_losses(run_dir / METRICS, run_dir / LOSS_PLOT)
    if world > 1:
        dist.barrier()
    if own_group:
        dist.destroy_process_group()
    return TrainSummary(
        run_dir,
        run_dir / checkpoint.LATEST,
        run_dir / LOSS_PLOT,
        len(losses),
        state.step,
        losses[0] if losses else None,
        losses[-1] if losses else None,
        seconds,
        state.objective.detector,
    )


def _loop(
    state: TrainState,
    model: nn.Module,
    items: Dataset,
    cfg: RunConfig,
    device: torch.device,
    run_dir: Path,
    metrics: MetricsLog | None,
    on_step: Callable[[StepReport], None] | None,
) -> tuple[list[float], float]:
    """Steps up to ``cfg.train.steps``; rank 0 (``metrics`` given) logs and checkpoints. The
    losses of this session's steps and its seconds."""
    rank, world = (dist.get_rank(), dist.get_world_size()) if dist.is_initialized() else (0, 1)
    losses: list[float] = []
    started = last_time = time.perf_counter()
    progress = StepRate()
    batches = _batches(items, cfg.train, state.step, rank, world)
    if on_step is not None and metrics is not None:
        on_step(StepReport(state.step, cfg.train.steps, None, 0.0))
    model.train()
    while state.step < cfg.train.steps:
        loss, parts = train_step(state, model, next(batches), cfg, device)
        losses.append(loss)
        now = time.perf_counter()
        rate = cfg.train.batch_size * world / max(now - last_time, 1e-9)
        last_time = now
        progress.tick(now)
        if metrics is None:
            continue
        last = state.step == cfg.train.steps
        if state.step % cfg.train.log_every == 0 or last:
            row = {"step": state.step, "loss": loss, **parts}
            metrics.write(row | {"lr": state.scheduler.get_last_lr()[0], "samples_per_s": rate})
        if state.step % cfg.train.checkpoint_every == 0 or last:
            _save(run_dir, cfg, state)
        if on_step is not None:
            left = cfg.train.steps - state.step
            report = StepReport(state.step, cfg.train.steps, loss, rate)
            on_step(replace(report, steps_per_s=progress.steps_per_s, eta_s=progress.eta_s(left)))
    return losses, time.perf_counter() - started
