"""The one registry of collaborative detectors (docs/architecture.md, "How to add a method").

Each method is declared once, as a :class:`MethodSpec`: how ``cpuav train --method`` builds it,
what it sends and how its bytes are counted, whether it trains, what it fuses, whether
``cpuav explain`` can draw it, and how tables and plots name and draw it. Every caller reads
these capabilities; none asks a detector for its class. The communication plan of a budget
(:func:`plan_for_budget`) lives here too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from torch import nn

from coperception_uavs.core.errors import ConfigError
from model.communication.messages import budget_to_cells, round_shares, split_cells
from model.config import SELECTIONS, ModelConfig
from model.encoding.inputs import CommPlan
from model.methods.baselines import FULL_MAP_BASELINES
from model.methods.early_fusion import EarlyFusion
from model.methods.late_fusion import LateFusion
from model.methods.where2comm import Where2comm

#: What a method exchanges: nothing, its boxes, whole feature maps, selected cells, or images
#: (the early-fusion ceiling, :mod:`model.methods.early_fusion`).
SENDS = ("nothing", "boxes", "full maps", "selected cells", "images")
#: Where a method combines what it received: nowhere, in BEV features, in decoded boxes, or in
#: the raw images lifted into the ego's grid.
FUSES = ("nothing", "features", "boxes", "images")


@dataclass(frozen=True)
class PlotStyle:
    """How plots draw a method: a matplotlib colour and marker."""

    color: str
    marker: str


@dataclass(frozen=True)
class MethodSpec:
    """One registered detector and what it can do.

    - ``title``: its name in tables and plots (the paper's Table 3); ``style``: how plots draw it.
    - ``sends``: one of :data:`SENDS`; ``bytes``: how its bytes are counted, in words (the
      accounting itself is :mod:`model.communication.messages`, one function per kind).
    - ``fuses``: one of :data:`FUSES`; ``trains_collaboration``: whether training teaches its
      collaboration (late fusion trains a single-agent detector and fuses boxes after it).
    - ``explainable``: ``cpuav explain`` draws its confidence, request and message maps.
    - ``shareable_features``: F⁽⁰⁾ depends on an agent's own images only, so a frozen-encoder
      cache and one encoding per evaluation sweep are exact (early fusion lifts every agent's
      images into each ego's grid: its features depend on the other agents' poses).
    """

    name: str
    title: str
    style: PlotStyle
    sends: str
    bytes: str
    fuses: str
    trains_collaboration: bool
    explainable: bool
    shareable_features: bool
    build: Callable[[ModelConfig], nn.Module]

    def __post_init__(self) -> None:
        if self.sends not in SENDS or self.fuses not in FUSES:
            raise ValueError(f"method {self.name}: sends {self.sends!r}, fuses {self.fuses!r}")

    @property
    def budgeted(self) -> bool:
        """Only a method that sends selected cells is swept over budgets, rounds and the
        Gaussian filter (the others have no budget)."""
        return self.sends == "selected cells"


_FULL_MAP_BYTES = "every cell of the BEV map, D float32 values each, on every directed edge"


def _full_map(name: str, title: str, color: str, marker: str) -> MethodSpec:
    return MethodSpec(
        name=name,
        title=title,
        style=PlotStyle(color, marker),
        sends="full maps",
        bytes=_FULL_MAP_BYTES,
        fuses="features",
        trains_collaboration=True,
        explainable=False,
        shareable_features=True,
        build=FULL_MAP_BASELINES[name],
    )


#: Every method, in the row order of the paper's Table 3.
METHODS: dict[str, MethodSpec] = {
    spec.name: spec
    for spec in (
        MethodSpec(
            name="no_collab",
            title="No Collaboration",
            style=PlotStyle("black", "D"),
            sends="nothing",
            bytes="nothing is sent",
            fuses="nothing",
            trains_collaboration=False,
            explainable=False,
            shareable_features=True,
            build=lambda c: Where2comm(c, collaborative=False),
        ),
        MethodSpec(
            name="late_fusion",
            title="Late Fusion",
            style=PlotStyle("tab:green", "^"),
            sends="boxes",
            bytes="each detected box as float32 values, on every directed edge",
            fuses="boxes",
            trains_collaboration=False,
            explainable=False,
            shareable_features=True,
            build=LateFusion,
        ),
        _full_map("when2com", "When2com", "tab:orange", "s"),
        _full_map("v2vnet", "V2VNet", "tab:purple", "s"),
        _full_map("v2xvit", "V2X-ViT", "tab:brown", "s"),
        _full_map("disconet", "DiscoNet", "tab:pink", "s"),
        MethodSpec(
            name="where2comm",
            title="Where2comm",
            style=PlotStyle("tab:red", "o"),
            sends="selected cells",
            bytes="the selected cells' D float32 values (the paper's bytes); honest: plus their "
            "indices and the confidence map each message carries",
            fuses="features",
            trains_collaboration=True,
            explainable=True,
            shareable_features=True,
            build=lambda c: Where2comm(c, collaborative=True),
        ),
        MethodSpec(
            name="early_fusion",
            title="Early Fusion",
            style=PlotStyle("tab:blue", "P"),
            sends="images",
            bytes="every camera image as 8-bit RGB with its calibration and pose",
            fuses="images",
            trains_collaboration=True,
            explainable=False,
            shareable_features=False,
            build=EarlyFusion,
        ),
    )
}


def method(name: str) -> MethodSpec:
    """The registered method ``name``; a :class:`ConfigError` on ``model.method`` otherwise."""
    if name not in METHODS:
        raise ConfigError("model.method", f"unknown value {name!r}; allowed: {', '.join(METHODS)}")
    return METHODS[name]


def spec_of(detector: nn.Module) -> MethodSpec:
    """The registry entry of a built detector (every detector carries its ``cfg.method``)."""
    return method(detector.cfg.method)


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

    ``selection`` ``"topk"``, ``"threshold"`` (cells whose smoothed score exceeds
    ``threshold``, capped by those cells) or ``"receiver_topk"`` (the cells are each receiver's,
    over all its senders); None takes the detector's ``model.comm.selection`` and
    ``model.comm.threshold`` (so training selects as its config says).
    """
    comm = detector.cfg.comm
    selection = comm.selection if selection is None else selection
    if selection not in SELECTIONS:
        raise ConfigError("model.comm.selection", f"unknown value {selection!r}")
    if selection == "threshold":
        threshold = comm.threshold if threshold is None else threshold
    else:
        threshold = None
    total = budget_to_cells(budget, detector.num_cells)
    cells = split_cells(total, round_shares(rounds))
    return CommPlan(cells, threshold, per_receiver=selection == "receiver_topk")
