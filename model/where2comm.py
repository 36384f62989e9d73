"""Where2comm (Hu et al., NeurIPS 2022, Algorithm 1): composition only.

Per sample of A agents: every agent encodes its five cameras into F_i⁽⁰⁾ in its own BEV grid;
then, per round k, the decoder's class head gives the spatial confidence C_i (the generator,
parameters shared), the previous round's request maps R_j = 1 − C_j are warped into each
sender's grid, each sender selects its top cells (``communication.select_messages``), sends
Z_i→j = M_i→j ⊙ F_i together with its confidence, the receiver warps what arrived into its grid
(by the relative pose from the *noisy* poses) and fuses it with confidence-aware attention into
F_i⁽ᵏ⁺¹⁾, which the decoder turns into that round's detections. ``no_collab`` is the same
network that never sends anything.
"""

from __future__ import annotations

import torch
from torch import Tensor

from model.communication import (
    GaussianSmoothing,
    communication_graph,
    confidence_map,
    edge_stats,
    request_map,
    select_messages,
)
from model.config import ModelConfig
from model.detector import CollaborativeDetector, CollabOutput, RoundOutput
from model.fusion import ConfidenceAwareFusion, ego_first
from model.inputs import CommPlan
from model.warp import bev_relative_transforms, sensor_distances, warp_pairs, warp_to_ego


class Where2comm(CollaborativeDetector):
    """The multi-round confidence-aware collaborative detector (``no_collab`` when
    ``collaborative`` is False: the same network with a zero budget)."""

    def __init__(self, cfg: ModelConfig, collaborative: bool = True):
        super().__init__(cfg)
        self.collaborative = collaborative
        comm = cfg.comm
        self.smoothing = GaussianSmoothing(comm.kernel_size, comm.sigma, comm.smoothing)
        fusion = cfg.fusion
        self.fusion = ConfidenceAwareFusion(
            cfg.encoder.bev_channels,
            heads=fusion.heads,
            ffn_dim=fusion.ffn_dim,
            use_mha=fusion.use_mha,
            use_spe=fusion.use_spe,
            use_scm=fusion.use_scm,
        )

    def collaborate(self, features: Tensor, ego2global: Tensor, plan: CommPlan) -> CollabOutput:
        """Algorithm 1 on F⁽⁰⁾ [A, D, S, S] with the (noisy) poses ego2global [A, 4, 4]."""
        if not self.collaborative:
            plan = CommPlan.silent(plan.rounds)
        output = CollabOutput(self.head(features))
        transforms = bev_relative_transforms(ego2global)  # [A, A, 3, 3] j's BEV → i's
        distance = ego_first(sensor_distances(ego2global, self.grid)).to(features.dtype)
        request = None  # R⁽ᵏ⁻¹⁾ [A, 1, S, S]
        for k, cells in enumerate(plan.cells_per_round):
            logits = output.single.heatmap if k == 0 else self.head.heatmap_logits(features)
            confidence = confidence_map(logits)  # [A, 1, S, S]
            requests = None if request is None else warp_to_ego(request, transforms, self.grid)
            budget = {"threshold": plan.threshold} if plan.threshold is not None else {}
            masks = select_messages(
                confidence.detach(), requests, self.smoothing,
                num_cells=None if budget else cells, **budget,
            )  # fmt: skip
            graph = communication_graph(masks, k)
            features, attention = self._exchange(
                features, confidence, masks, graph, transforms, distance
            )
            output.rounds.append(
                RoundOutput(
                    self.head(features),
                    confidence,
                    masks,
                    graph,
                    attention,
                    edge_stats(masks * graph[:, :, None, None, None], self.channels, k),
                )  # fmt: skip
            )
            request = request_map(confidence.detach())
        return output

    def _exchange(
        self,
        features: Tensor,
        confidence: Tensor,
        masks: Tensor,
        graph: Tensor,
        transforms: Tensor,
        distance: Tensor,
    ) -> tuple[Tensor, Tensor]:
        """Send, warp and fuse one round: F⁽ᵏ⁺¹⁾ [A, D, S, S] and the attention weights."""
        d = self.channels
        sent = masks * graph[:, :, None, None, None].to(masks.dtype)  # [A(i), A(j), 1, S, S]
        payload = torch.cat(
            [features[:, None] * sent, sent, confidence[:, None].expand_as(sent)], dim=2
        )  # [A(i), A(j), D + 2, S, S] in sender i's grid
        # Only the pairs that sent something are resampled (none at all without collaboration):
        # a silent pair's payload would arrive as zeros and its confidence is never weighed.
        active = sent.flatten(2).amax(dim=2).T > 0  # [A(receiver), A(sender)]
        arrived = ego_first(warp_pairs(payload.transpose(0, 1), transforms, self.grid, active))
        received = (arrived[:, :, d : d + 1] > 0.5).to(features.dtype)  # [A, A, 1, S, S]
        fused = self.fusion(arrived[:, :, :d], received, arrived[:, :, d + 1 :], distance)
        return fused.fused, fused.attention
