"""The registry of collaborative detectors ``cpuav train --method`` can build, and the
communication plan of a budget."""

from __future__ import annotations

import math
from collections.abc import Callable

from torch import nn

from coperception_uavs.errors import ConfigError
from model.baselines import FULL_MAP_BASELINES
from model.communication import round_shares, split_cells
from model.config import ModelConfig
from model.early_fusion import EarlyFusion
from model.inputs import CommPlan
from model.late_fusion import LateFusion
from model.where2comm import Where2comm

#: method name → constructor from the model config (baselines: ``model.baselines``,
#: ``model.late_fusion``; the early-fusion ceiling: ``model.early_fusion``).
DETECTORS: dict[str, Callable[[ModelConfig], nn.Module]] = {
    "where2comm": lambda cfg: Where2comm(cfg, collaborative=True),
    "no_collab": lambda cfg: Where2comm(cfg, collaborative=False),
    "late_fusion": LateFusion,
    **FULL_MAP_BASELINES,
    "early_fusion": EarlyFusion,
}


def build_detector(cfg: ModelConfig) -> nn.Module:
    """A fresh detector of ``cfg.method``."""
    if cfg.method not in DETECTORS:
        raise ConfigError(
            "model.method",
            f"{cfg.method!r} is not implemented yet; available: {', '.join(DETECTORS)}",
        )
    return DETECTORS[cfg.method](cfg)


def plan_for_budget(
    detector: nn.Module, budget: float, rounds: int, threshold: float | None = None
) -> CommPlan:
    """Cells per message in each round for a total ``budget`` (a fraction of the H·W cells),
    split over the rounds by the paper's shares (20/80 %, 20/60/20 %, ...)."""
    total = math.floor(budget * detector.num_cells + 1e-9)
    return CommPlan(split_cells(total, round_shares(rounds)), threshold)
