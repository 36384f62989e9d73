"""DiscoNet's knowledge distillation (Li et al., NeurIPS 2021, Sec. 3.3): an early-fusion
teacher, trained before and frozen, gives every ego the map fused from the whole swarm's
cameras; the student's fused map (the one its head decodes) learns to match it, per cell, by
the KL divergence of their channel distributions (softmax over the D channels), as the
original's ``KLDivLoss(log_softmax(student), softmax(teacher))``. The teacher gets no gradient.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from coperception_uavs.core.errors import UserError
from model.config import RunConfig
from model.encoding.inputs import batch_inputs
from model.methods.detector import CollaborativeDetector, CollabOutput
from model.methods.registry import build_detector
from model.runtime import checkpoint

#: The method a teacher must be (the one that sees every camera of the swarm).
TEACHER_METHOD = "early_fusion"


def feature_kd_loss(student: Tensor, teacher: Tensor) -> Tensor:
    """KL(teacher ‖ student) of the channel softmax at every cell of [A, D, S, S] maps, summed
    over the channels and averaged over the agents and cells."""
    log_student = F.log_softmax(student, dim=1)
    log_teacher = F.log_softmax(teacher.detach(), dim=1)
    return (log_teacher.exp() * (log_teacher - log_student)).sum(dim=1).mean()


class Distillation:
    """A frozen early-fusion ``teacher`` on the run's device and the weight of its loss."""

    def __init__(self, teacher: CollaborativeDetector, weight: float):
        self.teacher = teacher.eval().requires_grad_(False)
        self.weight = weight

    def loss(
        self, output: CollabOutput, batch: dict[str, Any], index: int, device: torch.device
    ) -> Tensor:
        """The weighted KD loss of sample ``index``: its last round's fused map against the
        teacher's F⁽⁰⁾ on the sample's images and (noisy) poses."""
        student = output.rounds[-1].features if output.rounds else None
        if student is None:
            raise UserError("train.distill_from: this method keeps no fused map to distil into")
        with torch.no_grad():
            teacher = self.teacher.encode(batch_inputs(batch)[index].to(device))
        return self.weight * feature_kd_loss(student, teacher)


def distillation_of(cfg: RunConfig, device: torch.device) -> Distillation | None:
    """The run's teacher (``train.distill_from``), or None where it has none."""
    path = cfg.train.distill_from
    return load_distillation(path, cfg, device) if path else None


def load_distillation(path: str | Path, cfg: RunConfig, device: torch.device) -> Distillation:
    """The teacher of ``train.distill_from`` = ``path``: an early-fusion checkpoint whose grid,
    encoder and classes are the run's (its maps must line up with the student's)."""
    ckpt = checkpoint.load(path)
    model = ckpt.config.model
    if model.method != TEACHER_METHOD:
        raise UserError(
            f"train.distill_from {ckpt.path}: a teacher must be an {TEACHER_METHOD} run, "
            f"not {model.method}"
        )
    if (model.grid, model.encoder.bev_channels, model.classes) != (
        cfg.model.grid,
        cfg.model.encoder.bev_channels,
        cfg.model.classes,
    ):
        raise UserError(
            f"train.distill_from {ckpt.path}: its grid, channels or classes differ from this run's"
        )
    teacher = build_detector(model)
    teacher.load_state_dict(ckpt.model)
    return Distillation(teacher.to(device), cfg.train.distill_weight)
