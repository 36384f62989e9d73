"""Typed, frozen model and training configs, validated in one place.

They use the generation configs' machinery (:func:`coperception_uavs.core.config_io.build_dataclass`): a
YAML file with the sections ``model`` and ``train``, then ``--set train.max_rounds=2``
overrides; every error is a :class:`ConfigError` naming its key. The defaults train on a 2-core
CPU: 112×200 images, the default BEV rectangle (``schema.DETECTION_GRID_*``) and 64 feature
channels.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coperception_uavs.core import schema
from coperception_uavs.core.config_io import (
    config_from_dict,
    layered,
    require,
    to_dict,
)
from coperception_uavs.core.geometry import Grid

LIFTINGS = ("ground", "depth")
#: Selection rules (``model.comm.selection``): a budget per message, a score threshold capped by
#: it, or a budget per receiver over all its senders (``communication.select_messages``).
SELECTIONS = ("topk", "threshold", "receiver_topk")
#: Budgets (fractions of the H·W cells per message) of the default sweep, log-spaced from
#: 0.1 % to all (``model.scoring.evaluation``), and what the training mix covers (``model.training.objective``).
DEFAULT_BUDGETS = (0.001, 0.003, 0.01, 0.03, 0.1, 0.2, 0.5, 1.0)
#: Which settings an evaluation writes as nuScenes detection results (``model.scoring.evaluation``).
PREDICTIONS = ("default", "all", "none")
#: The message budget ``cpuav explain`` shows by default (``model.scoring.explain``).
EXPLAIN_BUDGET = 0.05
#: Where every neighbour's per-head attention logit offset starts (the fair start: a neighbour's
#: share starts at about e^-8 of the ego's; ``model.fusion.attention``).
NEIGHBOUR_LOGIT_INIT = -8.0


@dataclass(frozen=True)
class GridConfig:
    """The BEV rectangle every agent detects in (its own UAV-aligned frame), and its cell size:
    ``range_m`` forward (x, the rows), ``width_m`` lateral (y, the columns; 0 = ``range_m``,
    a square)."""

    range_m: float = schema.DETECTION_GRID_RANGE_M
    m_per_cell: float = schema.DETECTION_GRID_M_PER_CELL
    width_m: float = schema.DETECTION_GRID_WIDTH_M

    def __post_init__(self) -> None:
        require(8 <= self.range_m <= 400, "model.grid.range_m", "must be in [8, 400]")
        require(
            self.width_m == 0 or 8 <= self.width_m <= 400,
            "model.grid.width_m",
            "must be 0 (square) or in [8, 400]",
        )
        require(0.1 <= self.m_per_cell <= 4, "model.grid.m_per_cell", "must be in [0.1, 4]")
        for key, extent in (("range_m", self.range_m), ("width_m", self.width_m or self.range_m)):
            cells = extent / self.m_per_cell
            require(
                abs(cells - round(cells)) < 1e-6 and round(cells) % 8 == 0,
                "model.grid.m_per_cell",
                f"{key} / m_per_cell must be a whole multiple of 8 cells",
            )

    def grid(self) -> Grid:
        return Grid(self.range_m, self.m_per_cell, width_m=self.width_m)


@dataclass(frozen=True)
class EncoderConfig:
    """Image backbone and camera → BEV lifting (``ground`` plane warp or ``depth`` bins)."""

    image_size: tuple[int, int] = (112, 200)
    image_channels: tuple[int, ...] = (16, 32, 64)
    bev_channels: int = 64
    bev_blocks: int = 2
    lifting: str = "ground"
    depth_bins: int = 24
    depth_range_m: tuple[float, float] = (5.0, 200.0)
    height_bins_m: tuple[float, ...] = (0.5, 1.5, 2.5)

    def __post_init__(self) -> None:
        h, w = self.image_size
        require(16 <= h <= 900 and 16 <= w <= 1600, "model.encoder.image_size", "(H, W) in 16..")
        require(
            len(self.image_channels) >= 2 and all(c > 0 for c in self.image_channels),
            "model.encoder.image_channels",
            "needs >= 2 positive stage widths",
        )
        require(8 <= self.bev_channels <= 512, "model.encoder.bev_channels", "in [8, 512]")
        require(self.bev_channels % 2 == 0, "model.encoder.bev_channels", "must be even (SPE)")
        require(0 <= self.bev_blocks <= 16, "model.encoder.bev_blocks", "must be in [0, 16]")
        require(
            self.lifting in LIFTINGS,
            "model.encoder.lifting",
            f"unknown value {self.lifting!r}; allowed: {', '.join(LIFTINGS)}",
        )
        require(2 <= self.depth_bins <= 128, "model.encoder.depth_bins", "in [2, 128]")
        lo, hi = self.depth_range_m
        require(0 < lo < hi, "model.encoder.depth_range_m", "must be [near, far], 0 < near < far")
        require(len(self.height_bins_m) > 0, "model.encoder.height_bins_m", "must not be empty")


@dataclass(frozen=True)
class CommConfig:
    """How Where2comm selects what it sends: the Gaussian filter on the score map before
    selection, and the selection rule, ``topk`` (the budget's best cells in each message),
    ``threshold`` (cells whose score exceeds ``threshold``, capped by the budget's cells) or
    ``receiver_topk`` (the budget's cells per receiver, the best over all its senders, so a
    receiver's bytes stay the same as the swarm grows). Training and
    evaluation both select by it (``cpuav evaluate --selection/--threshold`` override it).

    Budgets and rounds are not model settings: training draws them from its curriculum
    (``train.max_rounds``, ``train.curriculum_fraction``), evaluation sweeps them
    (``cpuav evaluate --budgets/--rounds``).
    """

    smoothing: bool = True
    kernel_size: int = 5
    sigma: float = 1.0
    selection: str = "topk"
    threshold: float = 0.01

    def __post_init__(self) -> None:
        require(
            self.kernel_size >= 1 and self.kernel_size % 2 == 1,
            "model.comm.kernel_size",
            "must be a positive odd integer",
        )
        require(self.sigma > 0, "model.comm.sigma", "must be > 0")
        require(
            self.selection in SELECTIONS,
            "model.comm.selection",
            f"unknown value {self.selection!r}; allowed: {', '.join(SELECTIONS)}",
        )
        require(0 <= self.threshold <= 1, "model.comm.threshold", "must be in [0, 1]")


@dataclass(frozen=True)
class FusionConfig:
    """Confidence-aware multi-head attention fusion and its ablation switches (paper Table 2)."""

    heads: int = 4
    ffn_dim: int = 128
    use_mha: bool = True
    use_spe: bool = True
    use_scm: bool = True
    #: The fair start: every neighbour's attention logit starts offset by this (a learnt
    #: per-head trust; 0 is Eq. 3 exactly). docs/model.md, "Fair start".
    neighbour_logit_init: float = NEIGHBOUR_LOGIT_INIT

    def __post_init__(self) -> None:
        require(1 <= self.heads <= 16, "model.fusion.heads", "must be in [1, 16]")
        require(self.ffn_dim >= 1, "model.fusion.ffn_dim", "must be >= 1")
        require(
            -30.0 <= self.neighbour_logit_init <= 0.0,
            "model.fusion.neighbour_logit_init",
            "must be in [-30, 0]",
        )


@dataclass(frozen=True)
class HeadConfig:
    """CenterNet head width and post-processing."""

    head_channels: int = 64
    max_detections: int = 100
    score_threshold: float = 0.1
    nms_iou: float = 0.1

    def __post_init__(self) -> None:
        require(self.head_channels >= 1, "model.head.head_channels", "must be >= 1")
        require(self.max_detections >= 1, "model.head.max_detections", "must be >= 1")
        require(0 <= self.score_threshold < 1, "model.head.score_threshold", "in [0, 1)")
        require(0 < self.nms_iou <= 1, "model.head.nms_iou", "must be in (0, 1]")


@dataclass(frozen=True)
class ModelConfig:
    """The whole detector: method, classes, BEV grid and every part."""

    method: str = "where2comm"
    classes: tuple[str, ...] = schema.DETECTION_CLASSES
    grid: GridConfig = field(default_factory=GridConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    head: HeadConfig = field(default_factory=HeadConfig)

    def __post_init__(self) -> None:
        # model.method is checked against the registry, model.methods.registry, which builds it.
        require(
            len(self.classes) > 0 and len(set(self.classes)) == len(self.classes),
            "model.classes",
            "must be a non-empty list of distinct names",
        )
        for name in self.classes:
            require(
                name in schema.DETECTION_CLASSES,
                "model.classes",
                f"unknown class {name!r}; allowed: {', '.join(schema.DETECTION_CLASSES)}",
            )


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation, curriculum, data loading and checkpointing.

    Curriculum (paper Sec. 4.4): for the first ``curriculum_fraction`` of the steps the budget
    grows linearly from 0 to all cells and the number of rounds from 1 to ``max_rounds``; after
    that the steps cycle through the evaluated settings (``model.training.objective.SLOTS``):
    half of them 1 round at the full budget, a quarter 1 round at <= 1/100 of it, the rest the
    other budgets and more rounds, so that one model serves every bandwidth of the sweep and
    the headline settings get the most steps.

    ``frozen_encoder``: a checkpoint whose encoder and head start the run and whose encoder stays
    fixed ("" = train end to end); ``init_from``: a checkpoint whose weights start the run in the
    same way (encoder, head and, where the fusion config agrees, the single-agent fusion block:
    :func:`model.runtime.checkpoint.load_backbone`) and then all train end to end; ``cache_features``: compute that encoder's features once per
    sample instead of at every step (the same losses and gradients, see ``model.runtime.data``).
    """

    steps: int = 300
    batch_size: int = 1
    lr: float = 2e-3
    #: The peak rate of the fair start's trust offsets (``CollaborativeDetector.
    #: trust_parameters``, on the same warm-up and cosine, no weight decay): AdamW moves a
    #: parameter by about its rate per step, so at ``lr`` a logit at -8 cannot reach the ego's
    #: weight in a fine-tuning's hundred steps (at 5e-4 it moved by 0.02: docs/model.md).
    trust_lr: float = 0.3
    weight_decay: float = 1e-4
    warmup_steps: int = 20
    grad_clip: float = 10.0
    curriculum_fraction: float = 0.3
    max_rounds: int = 3
    single_loss_weight: float = 1.0
    log_every: int = 5
    checkpoint_every: int = 50
    workers: int = 0
    seed: int = 0
    split: str = "train"
    loc_noise_std_m: float = 0.0
    loc_noise_std_deg: float = 0.0
    max_agents: int = 0
    shuffle_agents: bool = True
    frozen_encoder: str = ""
    init_from: str = ""
    cache_features: bool = False
    #: The share of training samples in which one agent, drawn at random, is blind (its own
    #: features 0, as ``cpuav evaluate --blind-ego``), so its loss trains the collaboration.
    blind_ego_share: float = 0.0
    #: Train only on the boxes that some camera of the sample's agents sees (at least one
    #: visible pixel): a box nobody sees cannot be detected, only hallucinated. Evaluation
    #: keeps every box (``devkit.torch_dataset.CollabDatasetConfig.min_seen_pixels``).
    seen_targets_only: bool = True
    #: A run (or checkpoint) of ``early_fusion`` whose fused F⁽⁰⁾ teaches the run's fused maps
    #: (DiscoNet's knowledge distillation: ``model.training.distill``), weighted by
    #: ``distill_weight``; "" = none.
    distill_from: str = ""
    distill_weight: float = 1.0
    #: Latency-robust training, as V2X-ViT trains: in every training sample one ego, drawn at
    #: random, detects from its own frame at t while each other agent's message is made from
    #: its frame and pose Δ_j before, Δ_j drawn per agent from these (ms; 0 = fresh); () = off.
    #: The data needs frames Δ apart (sweeps, or a sample interval equal to Δ): the samples
    #: without a frame at every Δ are left out (``CollabDatasetConfig.latency_choices_ms``).
    latency_ms: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        require(self.steps >= 1, "train.steps", "must be >= 1")
        require(0 <= self.blind_ego_share <= 1, "train.blind_ego_share", "must be in [0, 1]")
        require(1 <= self.batch_size <= 64, "train.batch_size", "must be in [1, 64]")
        require(0 < self.lr <= 1, "train.lr", "must be in (0, 1]")
        require(0 < self.trust_lr <= 1, "train.trust_lr", "must be in (0, 1]")
        require(self.weight_decay >= 0, "train.weight_decay", "must be >= 0")
        require(self.warmup_steps >= 0, "train.warmup_steps", "must be >= 0")
        require(self.grad_clip > 0, "train.grad_clip", "must be > 0")
        require(0 <= self.curriculum_fraction <= 1, "train.curriculum_fraction", "in [0, 1]")
        require(1 <= self.max_rounds <= 5, "train.max_rounds", "must be in [1, 5]")
        require(self.single_loss_weight >= 0, "train.single_loss_weight", "must be >= 0")
        require(self.log_every >= 1, "train.log_every", "must be >= 1")
        require(self.checkpoint_every >= 1, "train.checkpoint_every", "must be >= 1")
        require(0 <= self.workers <= 64, "train.workers", "must be in [0, 64]")
        require(self.seed >= 0, "train.seed", "must be >= 0")
        require(self.loc_noise_std_m >= 0, "train.loc_noise_std_m", "must be >= 0")
        require(self.loc_noise_std_deg >= 0, "train.loc_noise_std_deg", "must be >= 0")
        require(self.max_agents >= 0, "train.max_agents", "must be >= 0 (0 = every agent)")
        require(
            bool(self.frozen_encoder) or not self.cache_features,
            "train.cache_features",
            "needs train.frozen_encoder (features of a trained encoder can be cached)",
        )
        require(self.distill_weight >= 0, "train.distill_weight", "must be >= 0")
        require(all(d >= 0 for d in self.latency_ms), "train.latency_ms", "every Δ must be >= 0")
        require(
            not (self.latency_ms and self.cache_features),
            "train.latency_ms",
            "the neighbours' earlier frames need the encoder: not with train.cache_features",
        )
        require(
            not (self.distill_from and self.cache_features),
            "train.distill_from",
            "the teacher reads the images: not with train.cache_features",
        )
        require(
            not (self.frozen_encoder and self.init_from),
            "train.init_from",
            "give train.frozen_encoder or train.init_from, not both",
        )


@dataclass(frozen=True)
class RunConfig:
    """What a training run is: the model and how it is trained (one YAML, two sections)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def run_config_from_dict(data: Mapping[str, Any] | None) -> RunConfig:
    """A :class:`RunConfig` from a (partial) nested mapping; missing keys take their defaults."""
    return config_from_dict(RunConfig, data)


def resolve_run_config(
    config_path: str | Path | None = None,
    overrides: Iterable[str] = (),
    base: Mapping[str, Any] | None = None,
) -> RunConfig:
    """``base`` (e.g. CLI flags), then the YAML file, then ``--set`` overrides, in that order."""
    return run_config_from_dict(layered(base or {}, config_path, overrides))


def run_config_to_dict(cfg: RunConfig) -> dict[str, Any]:
    """Plain nested dict form (YAML, checkpoints); :func:`run_config_from_dict` inverts it."""
    return to_dict(cfg)
