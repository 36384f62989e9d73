"""What every collaborative detector shares: the camera → BEV encoder, the CenterNet head,
and the output types. A detector is ``encode`` (each agent's F⁽⁰⁾ from its cameras) followed
by ``collaborate`` (communication and fusion on those features), so that a frozen encoder's
features can be cached and only the collaboration trained (``model.runtime.data.CachedFeatures``).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from model.communication.messages import CommStats
from model.config import ModelConfig
from model.encoding.encoder import CameraBevEncoder
from model.encoding.inputs import AgentInputs, CommPlan
from model.heads.decoder import CenterNetHead, DetectionMaps


@dataclass
class RoundOutput:
    """One round of Algorithm 1 for every agent as ego (A agents, S cells per side).

    ``maps``: detections from F⁽ᵏ⁺¹⁾; ``confidence`` [A, 1, S, S] C_i⁽ᵏ⁾ in each agent's own grid;
    ``masks`` [A(sender), A(receiver), 1, S, S] M_i→j (diagonal ones: the ego is never masked);
    ``graph`` bool [A, A] A_ij; ``attention`` [A, heads, A, S, S] (index 0 = the ego itself);
    ``comm`` the bytes on every directed edge; ``features`` [A, D, S, S] the fused map the head
    decoded, where a method keeps it (the full-map baselines: what distillation teaches).
    """

    maps: DetectionMaps
    confidence: Tensor
    masks: Tensor
    graph: Tensor
    attention: Tensor
    comm: list[CommStats]
    features: Tensor | None = None


@dataclass
class CollabOutput:
    """What a collaborative detector returns for one sample: the single-agent detections from
    F⁽⁰⁾ (``features``, decoded by ``head`` when first read) and one :class:`RoundOutput` per
    communication round."""

    head: CenterNetHead
    features: Tensor  # F⁽⁰⁾ [A, D, S, S]
    rounds: list[RoundOutput] = field(default_factory=list)
    #: The egos [R] whose last round was computed (``collaborate(..., receivers=)``); None: all.
    receivers: Tensor | None = None
    _logits: Tensor | None = field(default=None, repr=False)
    _single: DetectionMaps | None = field(default=None, repr=False)
    # the autograd modes at construction, in which a later read decodes F⁽⁰⁾
    _grad_enabled: bool = field(default_factory=torch.is_grad_enabled, repr=False)
    _inference: bool = field(default_factory=torch.is_inference_mode_enabled, repr=False)

    @property
    def single_logits(self) -> Tensor:
        """[A, C, S, S] the class logits of F⁽⁰⁾ (the confidence of a first round), computed
        once; the regression branches run only if :attr:`single` is read."""
        if self._logits is None:
            with self._construction_modes():
                self._logits = self.head.class_logits(self.features)
        return self._logits

    @property
    def single(self) -> DetectionMaps:
        """The single-agent maps from F⁽⁰⁾ (the training loss reads them; scoring, only the
        class logits), computed once on first use, as if at construction."""
        if self._single is None:
            logits = self.single_logits
            with self._construction_modes():
                self._single = DetectionMaps(logits, **self.head.regression_maps(self.features))
        return self._single

    def _construction_modes(self) -> contextlib.ExitStack:
        stack = contextlib.ExitStack()
        stack.enter_context(torch.inference_mode(self._inference))
        stack.enter_context(torch.set_grad_enabled(self._grad_enabled))
        return stack

    @property
    def final(self) -> DetectionMaps:
        """The detections after the last round (the single-agent ones if none ran), of the
        ``receivers`` only where they are named."""
        if self.rounds:
            return self.rounds[-1].maps
        if self.receivers is None:
            return self.single
        return DetectionMaps(*(maps[self.receivers] for maps in self.single))

    @property
    def comm(self) -> list[CommStats]:
        return [s for r in self.rounds for s in r.comm]

    def loss_terms(self, single_weight: float) -> list[tuple[DetectionMaps, float]]:
        """(maps, weight) pairs the training loss sums: every round, plus the single output."""
        terms = [(r.maps, 1.0) for r in self.rounds]
        if single_weight > 0 or not terms:
            terms.append((self.single, single_weight if terms else 1.0))
        return terms


def build_encoder(cfg: ModelConfig) -> CameraBevEncoder:
    """The camera → BEV encoder of ``cfg`` (the same for every method)."""
    enc = cfg.encoder
    return CameraBevEncoder(
        cfg.grid.grid(),
        image_channels=enc.image_channels,
        bev_channels=enc.bev_channels,
        bev_blocks=enc.bev_blocks,
        lifting=enc.lifting,
        depth_bins=enc.depth_bins,
        depth_range_m=enc.depth_range_m,
        height_bins_m=enc.height_bins_m,
    )


def build_head(cfg: ModelConfig) -> CenterNetHead:
    """The CenterNet decoder of ``cfg`` (the same for every method)."""
    return CenterNetHead(cfg.encoder.bev_channels, len(cfg.classes), cfg.head.head_channels)


class CollaborativeDetector(nn.Module):
    """The shared encoder and head; subclasses implement :meth:`collaborate`."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.grid = cfg.grid.grid()
        self.encoder = build_encoder(cfg)
        self.head = build_head(cfg)

    @property
    def channels(self) -> int:
        """D, the channels of F_i (what one cell of a message carries)."""
        return self.cfg.encoder.bev_channels

    @property
    def num_cells(self) -> int:
        """H·W of one BEV map."""
        return self.grid.num_cells

    def trust_parameters(self) -> list[nn.Parameter]:
        """The fair start's trust offsets: the learnable logits that hold a neighbour's weight
        at about e^-8 of the ego's at step 0 (none where no neighbour's features are fused).
        They train at their own rate ``train.trust_lr`` (docs/model.md)."""
        return []

    def encode(self, inputs: AgentInputs) -> Tensor:
        """F⁽⁰⁾ [A, D, S, S]: every agent's cameras in its own BEV grid."""
        return self.encoder(inputs.images, inputs.intrinsics, inputs.cam2ego, inputs.ego2global)

    def collaborate(
        self,
        features: Tensor,
        ego2global: Tensor,
        plan: CommPlan,
        receivers: Tensor | None = None,
    ) -> CollabOutput:
        """Detections of every agent as ego from F⁽⁰⁾ [A, D, S, S] and the (noisy) poses.

        ``receivers`` [R] (int64 agent indices), if given, are the only egos whose last round
        is fused and decoded (its maps, attention and fused features have R rows, in that
        order): a pass in which one ego is blind or hears stale messages needs that ego alone.
        Every agent still selects and sends as it would; earlier rounds are computed for all."""
        raise NotImplementedError

    def forward(self, inputs: AgentInputs, plan: CommPlan) -> CollabOutput:
        return self.collaborate(self.encode(inputs), inputs.ego2global, plan)


def receiving_pairs(receivers: Tensor | None, count: int, device: torch.device) -> Tensor | None:
    """bool [A(receiver), A(sender)]: the pairs whose receiver is one of ``receivers`` (None
    when every agent receives), for ``active`` of :func:`model.encoding.warp.warp_pairs`."""
    if receivers is None:
        return None
    rows = torch.zeros(count, dtype=torch.bool, device=device)
    rows[receivers] = True
    return rows[:, None].expand(count, count)
