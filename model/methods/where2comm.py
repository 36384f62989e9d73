"""Where2comm (Hu et al., NeurIPS 2022, Algorithm 1): composition only.

Per sample of A agents: every agent encodes its five cameras into F_i⁽⁰⁾ in its own BEV grid;
then, per round k, the decoder's class head gives the spatial confidence C_i (the generator,
parameters shared), the previous round's request maps R_j = 1 − C_j are warped into each
sender's grid, each sender selects its top cells (``communication.select_messages``) and packs
a :class:`~model.communication.messages.Message` per edge (Z_i→j = M_i→j ⊙ F_i at those cells, with its
confidence there, and its whole confidence map only where a next round selects by it; only cells that land inside the receiver's square are selected, round 0
included: receiver-aware selection); the receiver unpacks what arrived, carries it into its grid (by the relative
pose from the *noisy* poses; each sent cell with its value intact: ``encoding.warp.transport_pairs``) and fuses it with confidence-aware attention into
F_i⁽ᵏ⁺¹⁾, which the decoder turns into that round's detections. ``no_collab`` is the same
network that never sends anything.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.communication.messages import (
    GaussianSmoothing,
    Message,
    communication_graph,
    confidence_map,
    pack_messages,
    received_confidence,
    request_map,
    select_messages,
    unpack_messages,
)
from model.config import ModelConfig
from model.encoding.inputs import CommPlan
from model.encoding.warp import (
    bev_relative_transforms,
    sensor_distances,
    transport_pairs,
    warp_pairs,
)
from model.fusion.attention import ConfidenceAwareFusion, build_fusion, ego_first, received_cells
from model.methods.detector import (
    CollaborativeDetector,
    CollabOutput,
    RoundOutput,
    receiving_pairs,
)


class Where2comm(CollaborativeDetector):
    """The multi-round confidence-aware collaborative detector (``no_collab`` when
    ``collaborative`` is False: the same network with a zero budget)."""

    def __init__(self, cfg: ModelConfig, collaborative: bool = True):
        super().__init__(cfg)
        self.collaborative = collaborative
        comm = cfg.comm
        self.smoothing = GaussianSmoothing(comm.kernel_size, comm.sigma, comm.smoothing)
        self.fusion: ConfidenceAwareFusion = build_fusion(cfg)

    def trust_parameters(self) -> list[nn.Parameter]:
        return [self.fusion.neighbour_logit] if self.collaborative else []

    def collaborate(
        self,
        features: Tensor,
        ego2global: Tensor,
        plan: CommPlan,
        receivers: Tensor | None = None,
    ) -> CollabOutput:
        """Algorithm 1 on F⁽⁰⁾ [A, D, S, S] with the (noisy) poses ego2global [A, 4, 4]; the
        last round fused for ``receivers`` only where given (:meth:`CollaborativeDetector.collaborate`)."""
        if not self.collaborative:
            plan = CommPlan.silent(plan.rounds)
        output = CollabOutput(self.head, features, receivers=receivers)
        transforms = bev_relative_transforms(ego2global)  # [A, A, 3, 3] j's BEV → i's
        distance = ego_first(sensor_distances(ego2global, self.grid)).to(features.dtype)
        off_diagonal = ~torch.eye(len(features), dtype=torch.bool, device=features.device)
        # Receiver-aware selection: [sender i, receiver j] the cells of i's grid in j's square.
        landing = received_cells(transforms, self.grid, features) if self.collaborative else None
        requests = None  # R_j⁽ᵏ⁻¹⁾ warped into each sender i's grid [A(i), A(j), 1, S, S]
        for k, cells in enumerate(plan.cells_per_round):
            # C_i from the class logits the decoder gave F⁽ᵏ⁾ (the single maps, then the
            # previous round's): the class branch runs once per feature map.
            logits = output.rounds[-1].maps.heatmap if output.rounds else output.single_logits
            confidence = confidence_map(logits)  # [A, 1, S, S]
            masks = select_messages(
                confidence.detach(),
                requests,
                self.smoothing,
                cells,
                plan.threshold,
                landing,
                plan.per_receiver,
            )  # [A(i), A(j), 1, H, W]
            graph = communication_graph(masks, k)
            sent = masks * graph[:, :, None, None, None].to(masks.dtype)
            edges = off_diagonal & (sent.flatten(2).amax(dim=2) > 0)  # [A(i), A(j)]
            # The dense confidence map travels only where a next round selects by it.
            requested = k + 1 < plan.rounds and plan.cells_per_round[k + 1] > 0
            messages = pack_messages(sent, features, confidence, k, edges, requested)
            egos = receivers if k + 1 == plan.rounds else None
            fused, attention = self._fuse(
                features, confidence, messages, transforms, distance, egos
            )
            if requested:
                # Next round every sender selects by its receivers' requests: a receiver that
                # sent it no message this round sends its confidence map alone.
                missing = off_diagonal & ~edges  # j → i carried nothing
                silent = torch.zeros_like(sent)
                messages += pack_messages(silent, features, confidence.detach(), k, missing, True)
                requests = self._requests(messages, confidence.detach(), transforms)
            output.rounds.append(
                RoundOutput(
                    self.head(fused),
                    confidence,
                    masks,
                    graph,
                    attention,
                    [m.stats() for m in messages],
                )
            )
            features = fused
        return output

    def _requests(self, messages: list[Message], own: Tensor, transforms: Tensor) -> Tensor:
        """[A(i), A(j), 1, S, S]: R_j = 1 − C_j from the confidence map receiver j attached to
        its message to sender i, warped into i's grid (the diagonal: i's own)."""
        held = received_confidence(messages, own).detach()  # [A(i), A(j), 1, S, S]
        return warp_pairs(request_map(held), transforms, self.grid)

    def _fuse(
        self,
        features: Tensor,
        confidence: Tensor,
        messages: list[Message],
        transforms: Tensor,
        distance: Tensor,
        egos: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Unpack, warp and fuse one round: F⁽ᵏ⁺¹⁾ [A, D, S, S] and the attention weights
        (of the ``egos`` [R] alone where given: [R, D, S, S])."""
        d, count = self.channels, len(features)
        only = receiving_pairs(egos, count, features.device)
        arrived = [
            m for m in messages if m.num_cells > 0 and (only is None or bool(only[m.receiver, 0]))
        ]
        payload = unpack_messages(arrived, features, confidence)  # [A(j), A(i), D + 2, S, S]
        # Only the pairs that sent something are resampled (none at all without collaboration).
        active = torch.zeros(count, count, dtype=torch.bool, device=features.device)
        active[[m.receiver for m in arrived], [m.sender for m in arrived]] = True
        # Sparse transport: each sent cell arrives with its own feature and confidence.
        carried = torch.cat([payload[:, :, :d], payload[:, :, d + 1 :]], dim=2)
        values, arrived = transport_pairs(
            carried, payload[:, :, d : d + 1], transforms, self.grid, active
        )
        if egos is not None:
            values, arrived, distance = values[egos], arrived[egos], distance[egos]
        values = ego_first(values, egos)
        received = ego_first(arrived.to(features.dtype), egos)
        fused = self.fusion(values[:, :, :d], received, values[:, :, d:], distance)
        return fused.fused, fused.attention
