"""The one registry of collaborative detectors: what ``cpuav train --method`` builds, what the
evaluator sweeps and how tables name them; and the communication plan of a budget."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from torch import nn

from coperception_uavs.core.errors import ConfigError
from model.communication.messages import budget_to_cells, round_shares, split_cells
from model.config import ModelConfig
from model.encoding.inputs import CommPlan
from model.methods.baselines import FULL_MAP_BASELINES
from model.methods.early_fusion import EarlyFusion
from model.methods.late_fusion import LateFusion
from model.methods.where2comm import Where2comm

#: What a method exchanges: nothing, its boxes, whole feature maps, selected cells, or images
#: (the early-fusion ceiling, :mod:`model.methods.early_fusion`).
SENDS = ("nothing", "boxes", "full maps", "selected cells", "images")


@dataclass(frozen=True)
class Method:
    """One registered detector. ``title``: its name in tables and plots (the paper's Table 3);
    ``sends``: one of :data:`SENDS`; only a method that sends selected cells is swept over
    budgets, rounds and the Gaussian filter (the others have no budget)."""

    name: str
    title: str
    sends: str
    build: Callable[[ModelConfig], nn.Module]

    @property
    def budgeted(self) -> bool:
        return self.sends == "selected cells"


def _registry(*methods: Method) -> dict[str, Method]:
    return {m.name: m for m in methods}


#: Every method, in the row order of the paper's Table 3 (``model.config.METHOD_NAMES``).
METHODS: dict[str, Method] = _registry(
    Method("no_collab", "No Collaboration", "nothing", lambda c: Where2comm(c, False)),
    Method("late_fusion", "Late Fusion", "boxes", LateFusion),
    Method("when2com", "When2com", "full maps", FULL_MAP_BASELINES["when2com"]),
    Method("v2vnet", "V2VNet", "full maps", FULL_MAP_BASELINES["v2vnet"]),
    Method("v2xvit", "V2X-ViT", "full maps", FULL_MAP_BASELINES["v2xvit"]),
    Method("disconet", "DiscoNet", "full maps", FULL_MAP_BASELINES["disconet"]),
    Method("where2comm", "Where2comm", "selected cells", lambda c: Where2comm(c, True)),
    Method("early_fusion", "Early Fusion", "images", EarlyFusion),
)


def method(name: str) -> Method:
    """The registered method ``name``; a :class:`ConfigError` on ``model.method`` otherwise."""
    if name not in METHODS:
        raise ConfigError("model.method", f"unknown value {name!r}; allowed: {', '.join(METHODS)}")
    return METHODS[name]


def build_detector(cfg: ModelConfig) -> nn.Module:
    """A fresh detector of ``cfg.method``."""
    return method(cfg.method).build(cfg)


def plan_for_budget(
    detector: nn.Module,
    budget: float,
    rounds: int,
    selection: str | None = None,
    threshold: float | None = None,
) -> CommPlan:
    """Cells per message in each round for a total ``budget`` (a fraction of the H·W cells),
    split over the rounds by the paper's shares (20/80 %, 20/60/20 %, ...).

    ``selection`` ``"topk"`` or ``"threshold"`` (cells whose smoothed score exceeds
    ``threshold``, capped by those cells); None takes the detector's ``model.comm.selection``
    and ``model.comm.threshold`` (so training selects as its config says).
    """
    comm = detector.cfg.comm
    selection = comm.selection if selection is None else selection
    if selection == "threshold":
        threshold = comm.threshold if threshold is None else threshold
    elif selection == "topk":
        threshold = None
    else:
        raise ConfigError("model.comm.selection", f"unknown value {selection!r}")
    total = budget_to_cells(budget, detector.num_cells)
    return CommPlan(split_cells(total, round_shares(rounds)), threshold)
