"""What training optimises: the detection loss of a batch (:class:`TrainingObjective`), the
paper's communication curriculum (:func:`curriculum`) and the learning-rate schedule
(:func:`lr_factor`). Every random draw here is a pure function of (seed, salt, step) so that a
resumed run draws the same.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from model.config import DEFAULT_BUDGETS, TrainConfig
from model.encoding.inputs import CommPlan, batch_targets
from model.heads.losses import DetectionLoss
from model.methods.detector import CollaborativeDetector, CollabOutput
from model.runtime.data import FeatureSource, blinded
from model.training.distill import Distillation

#: Seed salts of the run's random streams: the epoch's sample order, the curriculum's draws,
#: the blind agents.
EPOCH_SALT, CURRICULUM_SALT, BLIND_SALT, LATENCY_SALT = 7919, 104729, 1299709, 15485863
#: After the warm phase the steps cycle through these slots, one a step, so that each setting
#: gets an exact share of them: ``full`` = 1 round at the full budget (the evaluated default
#: and Table 3's top row), ``low`` = 1 round at a budget log-uniform in
#: [:data:`MIN_TRAINED_BUDGET`, :data:`LOW_BUDGET`] (the headline's <= 1/100 budgets),
#: ``any`` = 1 round at a budget log-uniform in [:data:`LOW_BUDGET`, 1] (the rest of the sweep),
#: ``rounds`` = 2..``max_rounds`` rounds (drawn) at the full budget or a log-uniform one
#: (an ``any`` slot when ``max_rounds`` is 1).
SLOTS = ("full", "low", "full", "any", "full", "low", "full", "rounds")
#: The smallest budget a log-uniform draw reaches: the smallest evaluated one.
MIN_TRAINED_BUDGET = DEFAULT_BUDGETS[0]
#: The largest budget of a ``low`` slot: 1/100 of the full map.
LOW_BUDGET = 0.01


def epoch_order(size: int, seed: int, epoch: int) -> np.ndarray:
    """The permutation of ``size`` samples that epoch ``epoch`` visits."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, EPOCH_SALT, epoch]))
    return rng.permutation(size)


def curriculum(step: int, cfg: TrainConfig) -> tuple[int, float]:
    """(rounds, budget fraction) of a training step.

    Warm phase (the first ``curriculum_fraction`` of the steps, paper Sec. 4.6): both grow
    linearly, the budget from 0 to 1 and the rounds from 1 to ``max_rounds``. Then step
    ``warm + k`` trains slot ``SLOTS[k % len(SLOTS)]`` (:data:`SLOTS`: half of these steps
    are 1 round at the full budget, a quarter 1 round at <= 1/100 of it); the budgets and rounds
    a slot leaves open are drawn from a generator seeded by (seed, step), so that a resumed run
    draws the same.
    """
    warm = int(cfg.curriculum_fraction * cfg.steps)
    if step < warm:
        progress = (step + 1) / warm
        return 1 + min(cfg.max_rounds - 1, int(progress * cfg.max_rounds)), progress
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, CURRICULUM_SALT, step]))
    slot = SLOTS[(step - warm) % len(SLOTS)]
    if slot == "full":
        return 1, 1.0
    if slot == "low":
        return 1, _log_uniform(rng, MIN_TRAINED_BUDGET, LOW_BUDGET)
    if slot == "rounds" and cfg.max_rounds > 1:
        rounds = int(rng.integers(2, cfg.max_rounds + 1))
        return rounds, 1.0 if rng.random() < 0.5 else _log_uniform(rng, MIN_TRAINED_BUDGET, 1.0)
    return 1, _log_uniform(rng, LOW_BUDGET, 1.0)


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    """A budget log-uniform in [``low``, ``high``)."""
    return float(math.exp(rng.uniform(math.log(low), math.log(high))))


def step_shares(cfg: TrainConfig) -> dict[str, float]:
    """The shares of ``cfg.steps`` that :func:`curriculum` spends on the evaluated settings:
    ``full`` (1 round, the full budget), ``low`` (1 round, <= :data:`LOW_BUDGET`) and
    ``rounds`` (more than 1 round)."""
    draws = [curriculum(step, cfg) for step in range(cfg.steps)]
    counts = {
        "full": sum(r == 1 and b == 1.0 for r, b in draws),
        "low": sum(r == 1 and b <= LOW_BUDGET for r, b in draws),
        "rounds": sum(r > 1 for r, _ in draws),
    }
    return {name: count / cfg.steps for name, count in counts.items()}


def blind_agents(step: int, cfg: TrainConfig, agents: Sequence[int]) -> list[int | None]:
    """Per sample of a step's batch (``agents``: each sample's agent count), the agent trained
    blind (:func:`model.runtime.data.blinded`) or None: each sample is blind with probability
    ``cfg.blind_ego_share``. Drawn from a generator seeded by (seed, step), as the curriculum."""
    if cfg.blind_ego_share == 0:
        return [None] * len(agents)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, BLIND_SALT, step]))
    draws = [(rng.random(), int(rng.integers(count))) for count in agents]
    return [agent if draw < cfg.blind_ego_share else None for draw, agent in draws]


def latency_egos(step: int, cfg: TrainConfig, agents: Sequence[int]) -> list[int | None]:
    """Per sample of a step's batch, the ego trained with late messages (``cfg.latency_ms``),
    drawn from a generator seeded by (seed, step); None for every sample without them."""
    if not cfg.latency_ms:
        return [None] * len(agents)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, LATENCY_SALT, step]))
    return [int(rng.integers(count)) for count in agents]


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up to 1, then cosine decay to 0 at ``cfg.steps``."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    span = max(1, cfg.steps - cfg.warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - cfg.warmup_steps) / span)))


class TrainingObjective(nn.Module):
    """Detector + loss as one module (what DDP wraps): the loss of a batch, summed over every
    round's output and every agent as ego, plus the single-agent output weighted by
    ``single_loss_weight`` (it trains the confidence generator on un-fused features).

    ``source`` gives each sample's F⁽⁰⁾ (the encoder on the images, or cached features); with a
    frozen source the encoder stays in eval mode and out of the gradients. ``distillation``
    (``train.distill_from``) adds its teacher's KD loss (part ``distill``); the teacher is no
    submodule: it is neither trained nor saved.
    """

    def __init__(
        self,
        detector: CollaborativeDetector,
        single_loss_weight: float,
        source: FeatureSource,
        distillation: Distillation | None = None,
    ):
        super().__init__()
        self.detector = detector
        self.criterion = DetectionLoss()
        self.single_loss_weight = single_loss_weight
        self.source = source
        self.distillation = distillation
        if source.frozen:
            detector.encoder.requires_grad_(False)

    def param_groups(self, trust_lr: float) -> list[dict[str, Any]]:
        """What trains, as optimiser groups: every trainable parameter at the run's rate, then
        (where the detector has any) its trust offsets
        (:meth:`CollaborativeDetector.trust_parameters`) at ``trust_lr`` without weight decay."""
        trust = self.detector.trust_parameters()
        rest = [p for p in self.parameters() if p.requires_grad and all(p is not t for t in trust)]
        groups: list[dict[str, Any]] = [{"params": rest}]
        return groups + [{"params": trust, "lr": trust_lr, "weight_decay": 0.0}] * bool(trust)

    def train(self, mode: bool = True) -> TrainingObjective:
        super().train(mode)
        if self.source.frozen:
            self.detector.encoder.eval()
        return self

    def sample_loss(
        self, output: CollabOutput, target: dict[str, torch.Tensor], ego: int | None = None
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The loss of one sample's output against its targets (every agent as ego, or only
        ``ego``)."""
        total = torch.zeros((), device=target["heatmap"].device)
        parts: dict[str, float] = {}
        only = slice(None) if ego is None else slice(ego, ego + 1)
        target = {k: v[only] for k, v in target.items()}
        for maps, weight in output.loss_terms(self.single_loss_weight):
            maps = type(maps)(*(m[only] for m in maps))
            loss = self.criterion(maps, target)
            total = total + weight * loss.total
            for name, value in loss.as_floats().items():
                if name != "total":
                    parts[name] = parts.get(name, 0.0) + weight * value
        return total, parts

    def forward(
        self,
        batch: dict[str, Any],
        plans: Sequence[CommPlan],
        blind: Sequence[int | None] | None = None,
        late: Sequence[int | None] | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """The batch's mean loss; ``blind``: per sample, the agent whose own features are 0
        (:func:`blind_agents`), or None; ``late``: the ego that alone is trained, from its
        frame at t, while every other agent sends from its earlier frame (the batch's
        ``stale_images``, :func:`latency_egos`), or None."""
        device = next(self.detector.head.parameters()).device
        targets = batch_targets(batch, device)
        blind = [None] * len(targets) if blind is None else blind
        late = [None] * len(targets) if late is None else late
        total = torch.zeros((), device=device)
        parts: dict[str, float] = {}
        for index, (target, plan, agent, ego) in enumerate(
            zip(targets, plans, blind, late, strict=True)
        ):
            features = self.source.features(self.detector, batch, index, device)
            poses = batch["ego2global"][index].to(device)
            if ego is not None:
                features, poses = self._with_late_messages(batch, index, ego, features, poses)
            if agent is not None:
                features = blinded(features, agent)
            output = self.detector.collaborate(features, poses, plan)
            loss, sample_parts = self.sample_loss(output, target, ego)
            if self.distillation is not None:
                taught = self.distillation.loss(output, batch, index, device)
                loss = loss + taught
                sample_parts["distill"] = float(taught.detach())
            total = total + loss
            for name, value in sample_parts.items():
                parts[name] = parts.get(name, 0.0) + value
        scale = 1.0 / len(targets)
        return total * scale, {k: v * scale for k, v in parts.items()}

    def _with_late_messages(
        self, batch: dict[str, Any], index: int, ego: int, features: Tensor, poses: Tensor
    ) -> tuple[Tensor, Tensor]:
        """F⁽⁰⁾ and poses of sample ``index`` with every agent but ``ego`` as it was Δ_j before
        (its features encoded from its earlier frames, its pose then)."""
        earlier = {
            **batch,
            "images": batch["stale_images"],
            "ego2global": batch["stale_ego2global"],
        }
        stale = self.source.features(self.detector, earlier, index, poses.device)
        stale_poses = batch["stale_ego2global"][index].to(poses.device)
        own = slice(ego, ego + 1)
        return (
            torch.cat([stale[:ego], features[own], stale[ego + 1 :]]),
            torch.cat([stale_poses[:ego], poses[own], stale_poses[ego + 1 :]]),
        )
