"""Where one training step's time goes, by stage (``torch.profiler``).

    python benchmarks/profile_step.py DATAROOT [--steps 3] [--warmup 1] [--threads 2]
                                      [--method where2comm] [--rounds 3] [--budget 1.0]
                                      [--set model.grid.m_per_cell=2 ...] [--trace OUT.json]

``model.training.train.train_step`` of the run config the ``--set`` overrides make, at a fixed
number of rounds and budget (by default the curriculum's largest: ``train.max_rounds`` rounds at
the full budget), on one decoded sample of every agent. The stages are ``torch.profiler``
``record_function`` ranges: the encoder's, decoder's, fusion's and loss's modules get theirs
from forward hooks, the warps and the selection and packing of messages label themselves
(:data:`model.encoding.warp.WARP_LABEL`, :data:`model.communication.messages.PACKING_LABEL`),
the optimiser's from its step hooks, and backward is the autograd engine's work. A stage's time
excludes the stages nested in it (a decoder inside the fusion counts as decoder); "other" is the
rest of the step (pose arithmetic, gradient clipping, the schedule, Python).

Every timed step runs once under the profiler and once without it, interleaved, so the table's
profiled total can be compared with the plain step time of the same minutes (on a shared machine
the wall time is only as good as its idleness).
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import torch
from torch import nn
from torch.autograd.profiler import record_function

from devkit.torch_dataset import CollabDetectionDataset, collate
from model.communication.messages import PACKING_LABEL
from model.config import resolve_run_config
from model.encoding.warp import WARP_LABEL
from model.heads.decoder import REGRESSION_CHANNELS
from model.methods.registry import plan_for_budget
from model.runtime.data import EncoderFeatures, dataset_config
from model.training.train import TrainState, build_state, train_step

STEP_LABEL = "step"
BACKWARD = "backward"
OPTIMISER = "optimiser"
OTHER = "other"
#: The autograd engine's ranges: each node of the backward graph.
ENGINE_PREFIX = "autograd::engine::evaluate_function"
#: Stages in the order of a step, with the detector submodules (dotted paths) that are them.
MODULE_STAGES = (
    ("image encoder", ("encoder.image_backbone",)),
    ("lifting to BEV", ("encoder.lifting",)),
    ("BEV backbone", ("encoder.bev_backbone",)),
    (PACKING_LABEL, ("smoothing",)),
    (WARP_LABEL, ()),
    ("fusion", ("fusion",)),
    ("decoder", ("head", "head.heatmap", *(f"head.regression.{r}" for r in REGRESSION_CHANNELS))),
)
LOSS = "loss"
STAGES = (*(name for name, _ in MODULE_STAGES), LOSS, OPTIMISER)


# --------------------------------------------------------------------------- labels
def _range_hooks(label: str) -> tuple[Callable[..., None], Callable[..., None]]:
    """(enter, leave) hooks that open and close a ``record_function`` range named ``label``."""
    ranges: list[record_function] = []

    def enter(*_: Any) -> None:
        ranges.append(record_function(label))
        ranges[-1].__enter__()

    def leave(*_: Any) -> None:
        ranges.pop().__exit__(None, None, None)

    return enter, leave


def _label_module(module: nn.Module, label: str) -> None:
    """A ``record_function`` range named ``label`` around every call of ``module``."""
    enter, leave = _range_hooks(label)
    module.register_forward_pre_hook(enter)
    module.register_forward_hook(leave)


def label_stages(state: TrainState) -> None:
    """Forward hooks on the detector's stage modules and the loss, step hooks on the optimiser."""
    present = dict(state.objective.detector.named_modules())
    for label, paths in MODULE_STAGES:
        for path in paths:
            if path in present:
                _label_module(present[path], label)
    _label_module(state.objective.criterion, LOSS)
    enter, leave = _range_hooks(OPTIMISER)
    state.optimizer.register_step_pre_hook(enter)
    state.optimizer.register_step_post_hook(leave)


# --------------------------------------------------------------------------- attribution
def _label(event: Any) -> str | None:
    """The stage a range stands for (the step's own range stands for ``other``), or None."""
    if event.name in STAGES:
        return event.name
    if event.name == STEP_LABEL:
        return OTHER
    if event.name.startswith(ENGINE_PREFIX):
        return BACKWARD
    return None


def _outer(event: Any) -> Any:
    """The nearest labelled range around ``event`` (None outside every one)."""
    parent = event.cpu_parent
    while parent is not None and _label(parent) is None:
        parent = parent.cpu_parent
    return parent


def _duration_ms(event: Any) -> float:
    return (event.time_range.end - event.time_range.start) / 1e3


def stage_times(events: list[Any]) -> dict[str, dict[str, float]]:
    """Exclusive forward and backward milliseconds of every stage (and ``other``) in the
    profiled events, and the step's ``total``.

    A labelled range's time is its own less that of the labelled ranges nested in it. A node of
    the backward graph counts as the backward of the stage whose forward op made it (the
    autograd sequence number ties the two); nodes of no stage's op (gradient accumulation)
    count as ``other``'s backward.
    """
    times = {stage: {"forward": 0.0, "backward": 0.0} for stage in (*STAGES, OTHER)}
    made_by: dict[tuple[int, int], str] = {}  # (thread, sequence number) -> forward stage
    for event in events:
        if event.sequence_nr >= 0 and not event.name.startswith(ENGINE_PREFIX):
            outer = _outer(event)
            if outer is not None and _label(outer) != BACKWARD:
                made_by.setdefault((event.thread, event.sequence_nr), _label(outer))
    total = 0.0
    for event in events:
        label = _label(event)
        if label is None:
            continue
        outer = _outer(event)
        if label == BACKWARD:
            if outer is not None and _label(outer) == BACKWARD:
                continue  # a node run inside another node's range: counted there
            stage = made_by.get((event.fwd_thread, event.sequence_nr), OTHER)
            times[stage]["backward"] += _duration_ms(event)
        else:
            times[label]["forward"] += _duration_ms(event)
        if outer is not None:
            times[_label(outer)]["forward"] -= _duration_ms(event)
        if event.name == STEP_LABEL:
            total += _duration_ms(event)
    return times | {"total": {"forward": total, "backward": 0.0}}


# --------------------------------------------------------------------------- the run
@contextmanager
def _threads(count: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def profile(args: argparse.Namespace) -> tuple[list[dict[str, float]], list[float], str]:
    """Per-step stage times under the profiler, plain step seconds, and a description."""
    cfg = resolve_run_config(overrides=args.overrides)
    cfg = replace(cfg, model=replace(cfg.model, method=args.method))
    dataset = CollabDetectionDataset(args.data, None, dataset_config(cfg))
    batches = [collate([dataset[i % len(dataset)]]) for i in range(4)]
    device = torch.device("cpu")
    state = build_state(cfg, device, EncoderFeatures())
    label_stages(state)
    state.objective.train()
    rounds = args.rounds or cfg.train.max_rounds
    plan = plan_for_budget(state.objective.detector, args.budget, rounds)
    profiled: list[dict[str, float]] = []
    plain: list[float] = []
    cycle = itertools.cycle(batches)
    for _ in range(args.warmup):
        train_step(state, state.objective, next(cycle), cfg, device, plan)
    for _ in range(args.steps):
        start = time.perf_counter()
        train_step(state, state.objective, next(cycle), cfg, device, plan)
        plain.append(time.perf_counter() - start)
        cpu = [torch.profiler.ProfilerActivity.CPU]
        with torch.profiler.profile(activities=cpu) as prof, record_function(STEP_LABEL):
            train_step(state, state.objective, next(cycle), cfg, device, plan)
        profiled.append(stage_times(list(prof.events())))
    if args.trace is not None:
        prof.export_chrome_trace(str(args.trace))
    grid = cfg.model.grid
    enc = cfg.model.encoder
    agents = int(batches[0]["images"].shape[1])
    cells = "/".join(str(c) for c in plan.cells_per_round)
    described = (
        f"{args.method}, {rounds} rounds at budget {args.budget:g} (cells/round {cells}); "
        f"{agents} agents × {batches[0]['images'].shape[2]} cameras at "
        f"{enc.image_size[0]}×{enc.image_size[1]}, grid {grid.range_m:g}×"
        f"{grid.width_m or grid.range_m:g} m at {grid.m_per_cell:g} m, D = {enc.bev_channels}; "
        f"{args.threads} threads, {os.cpu_count()} CPUs, torch {torch.__version__}; "
        f"{args.steps} profiled + {args.steps} plain steps after {args.warmup} warm-up; "
        f"1-min load average {os.getloadavg()[0]:.1f}"
    )
    return profiled, plain, described


def markdown(profiled: list[dict[str, dict[str, float]]], plain: list[float]) -> str:
    """The stage table: median ms per step forward, backward and both, and the share of the
    profiled step (medians of each column over the steps)."""
    total = statistics.median(p["total"]["forward"] for p in profiled)

    def median(stage: str, part: str | None) -> float:
        parts = ("forward", "backward") if part is None else (part,)
        return statistics.median(sum(p[stage][x] for x in parts) for p in profiled)

    lines = [
        "| stage | forward ms | backward ms | both ms | share of step |",
        "|---|---:|---:|---:|---:|",
    ]
    for stage in (*STAGES, OTHER):
        both = median(stage, None)
        lines.append(
            f"| {stage} | {median(stage, 'forward'):.0f} | {median(stage, 'backward'):.0f} "
            f"| {both:.0f} | {both / total:.0%} |"
        )
    backward = statistics.median(sum(s["backward"] for s in p.values()) for p in profiled)
    lines.append(f"| **profiled step** (backward {backward:.0f}) | | | {total:.0f} | 100% |")
    lines.append(
        f"| plain step, no profiler (median; min) | | | {1e3 * statistics.median(plain):.0f}; "
        f"{1e3 * min(plain):.0f} | |"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", help="DATAROOT of a generated dataset")
    parser.add_argument("--steps", type=int, default=3, help="profiled steps (and plain ones)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps first")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--method", default="where2comm", help="model.method to profile")
    parser.add_argument("--rounds", type=int, default=0, help="rounds (0: train.max_rounds)")
    parser.add_argument("--budget", type=float, default=1.0, help="budget fraction")
    parser.add_argument("--trace", default=None, help="write the last step's Chrome trace here")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="run-config override (repeatable)",
    )
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0 or args.threads < 1 or not 0 <= args.budget <= 1:
        parser.error("--steps and --threads must be >= 1, --warmup >= 0, --budget in [0, 1]")
    resolve_run_config(overrides=args.overrides)  # a bad key fails here, before any work
    with _threads(args.threads):
        profiled, plain, described = profile(args)
    print(f"{described}\n")
    print(markdown(profiled, plain))
    return 0


if __name__ == "__main__":
    sys.exit(main())
