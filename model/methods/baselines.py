"""The paper's full-map baselines (Table 3) on the shared encoder and decoder.

Every baseline builds the same :class:`~model.encoding.encoder.CameraBevEncoder` and
:class:`~model.heads.decoder.CenterNetHead` as :class:`~model.methods.where2comm.Where2comm` (same submodule
names, so their weights are interchangeable) and differs only in its collaboration module:

- ``when2com`` (Liu et al., CVPR 2020): handshake of compact queries and local keys, an agent-level
  softmax, a sparse graph (inference) and a weighted sum of whole warped maps;
- ``v2vnet`` (Wang et al., ECCV 2020): message passing over whole maps, mean aggregation over the
  neighbours and a ConvGRU update, ``iterations`` times;
- ``disconet`` (Li et al., NeurIPS 2021): per-cell edge weights from 1×1 convs over (ego,
  neighbour) pairs, softmax over the agents;
- ``v2xvit`` (Xu et al., ECCV 2022): per-cell self-attention across the agents' tokens.

Late fusion (boxes, not maps) is :mod:`model.methods.late_fusion`. These baselines have no budget:
they take a :class:`~model.encoding.inputs.CommPlan` for a uniform interface and ignore it. A neighbour's
map reaches the ego through the relative pose of the *noisy* poses (:mod:`model.encoding.warp`); cells
outside a neighbour's square count as not received. ``docs/baselines.md`` has the details.

Fair start (:class:`FullMapDetector`): every baseline also holds the single-agent fusion block
of ``no_collab`` (``fusion``, the same :class:`~model.fusion.attention.ConfidenceAwareFusion` on the ego
alone) and reads its collaboration module's map through that same block, as ``no_collab`` reads
its own map: fused = (1 − s) · fusion(F_i) + s · fusion(baseline(F)) per cell, the share
s = σ(β + u · [own, fusion(baseline(F))]) with β starting at
:data:`~model.config.NEIGHBOUR_LOGIT_INIT` (−8, as Where2comm's neighbour logits). Every
collaboration module starts as a per-cell convex combination of the warped maps of the agents
covering the cell (When2com's and DiscoNet's weights renormalised over them; V2VNet's messages
and GRU candidate and V2X-ViT's residual the maps themselves, their learnt corrections starting
at :data:`CORRECTION_INIT` of their default scale), so what s lets in is already a feature map
the carried head reads. Loaded from a trained ``no_collab``
(:func:`model.runtime.checkpoint.load_backbone`) a baseline starts at ``no_collab``'s outputs to
about e^-8, and, s being small but never 0 and no factor exactly 0, every parameter of the
collaboration path gets a gradient from the first step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor, nn

from coperception_uavs.core.geometry import Grid
from model.communication.messages import confidence_map, full_map_stats
from model.config import ModelConfig
from model.encoding.encoder import conv_bn_relu
from model.encoding.inputs import CommPlan
from model.encoding.warp import bev_relative_transforms, sensor_distances, warp_to_ego
from model.fusion.attention import ConfidenceAwareFusion, build_fusion, ego_first, received_cells
from model.methods.detector import (
    CollaborativeDetector,
    CollabOutput,
    RoundOutput,
    receiving_pairs,
)

#: When2com's handshake sizes (its code's query_size / key_size): the query travels, the key
#: stays with its agent, so only the query is compact.
WHEN2COM_QUERY_DIM = 32
WHEN2COM_KEY_DIM = 1024
#: Side of the pooled map the handshake codes are computed from.
WHEN2COM_POOL = 4
#: V2VNet's message-passing iterations.
V2VNET_ITERATIONS = 2
#: DiscoNet's edge-weight network (its PixelWeightedFusionSoftmax: 1×1 convs 128, 32, 8 → 1).
DISCONET_HIDDEN = (128, 32, 8)
#: V2X-ViT's encoder layers (the original stacks 3 blocks of 256 channels).
V2XVIT_LAYERS = 2
#: The fair start's scale of a collaboration module's learnt corrections: their last layer's
#: default initial weights times this, so the module starts close to a convex combination of the
#: warped maps and no weight is exactly 0 (every earlier layer still gets a gradient).
CORRECTION_INIT = 0.01


# --------------------------------------------------------------------------- shared parts
def _eye(count: int, device: torch.device) -> Tensor:
    return torch.eye(count, dtype=torch.bool, device=device)


def _small_correction(layer: nn.Conv2d | nn.Linear) -> nn.Conv2d | nn.Linear:
    """``layer`` with its default initial weights scaled by :data:`CORRECTION_INIT`, bias 0."""
    with torch.no_grad():
        layer.weight.mul_(CORRECTION_INIT)
        if layer.bias is not None:
            layer.bias.zero_()
    return layer


class Fused(NamedTuple):
    """What a collaboration module returns: ``features`` [A, D, S, S] fused in each ego's grid;
    ``attention`` [A, heads or 1, A, S, S] the weights it applied (index 0 = the ego); ``graph``
    bool [A(sender), A(receiver)] the edges whose whole map was used; ``control_floats`` the
    float32 values of handshake on every directed edge; ``paper_maps`` how many maps per edge
    the paper's convention counts (V2VNet: one per message-passing iteration)."""

    features: Tensor
    attention: Tensor
    graph: Tensor
    control_floats: int = 0
    paper_maps: int = 1


class FullMapDetector(CollaborativeDetector):
    """A baseline that exchanges whole BEV maps once: the shared encoder and head, the
    single-agent fusion block ``fusion`` (``no_collab``'s, on the ego alone) and one
    collaboration module ``collab`` (``collab(features [A, D, H, W], transforms [A, A, 3, 3])
    → Fused``, transforms from :func:`model.encoding.warp.bev_relative_transforms`) whose map,
    read by ``fusion``, takes over cells by :meth:`blend` (the fair start). A module's
    ``forward(features, transforms, receivers=None)`` fuses for the egos ``receivers`` [R]
    alone where given (its ``features`` and ``attention`` then have R rows; ``graph`` stays
    [A, A], the edges each agent would use)."""

    def __init__(self, cfg: ModelConfig, collab: nn.Module):
        super().__init__(cfg)
        self.fusion: ConfidenceAwareFusion = build_fusion(cfg)
        self.collab = collab
        self.collab_share = nn.Conv2d(2 * self.channels, 1, 1)
        nn.init.constant_(self.collab_share.bias, cfg.fusion.neighbour_logit_init)

    def trust_parameters(self) -> list[nn.Parameter]:
        return [self.collab_share.bias]

    def blend(self, own: Tensor, collaborative: Tensor) -> Tensor:
        """[A, D, H, W]: (1 − s) · own + s · collaborative per cell, the share
        s = σ(β + u · [own, collaborative]) from the 1×1 conv ``collab_share`` (u, β); both maps
        come out of the single-agent block."""
        share = torch.sigmoid(self.collab_share(torch.cat([own, collaborative], dim=1)))
        return own + share * (collaborative - own)

    def single_agent(
        self,
        maps: Tensor,
        confidence: Tensor,
        ego2global: Tensor,
        egos: Tensor | None = None,
    ) -> Tensor:
        """``no_collab``'s fused map of each of ``maps`` [M·R, D, H, W] in the grids of the R
        ``egos`` (default all A; M maps per ego, stacked ego-major blocks): its fusion block on
        each map alone, with the ego's confidence (of ``confidence`` [A, 1, H, W]) and sensor
        distances."""
        distance = ego_first(sensor_distances(ego2global, self.grid)).to(maps.dtype)[:, :1]
        if egos is not None:
            confidence, distance = confidence[egos], distance[egos]
        repeats = len(maps) // len(confidence)
        received = maps.new_ones(maps.shape[0], 1, 1, *maps.shape[-2:])
        return self.fusion(
            maps[:, None],
            received,
            confidence.repeat(repeats, 1, 1, 1)[:, None],
            distance.repeat(repeats, 1, 1, 1),
        ).fused

    def collaborate(
        self,
        features: Tensor,
        ego2global: Tensor,
        plan: CommPlan,
        receivers: Tensor | None = None,
    ) -> CollabOutput:
        """Single-agent maps from F⁽⁰⁾ and one round of full-map fusion (``plan`` is ignored),
        for ``receivers`` only where given (:meth:`CollaborativeDetector.collaborate`)."""
        output = CollabOutput(self.head, features, receivers=receivers)
        confidence = confidence_map(output.single_logits)  # [A, 1, H, W]
        fused = self.collab(features, bev_relative_transforms(ego2global), receivers)
        own_maps = features if receivers is None else features[receivers]
        own, collaborative = self.single_agent(
            torch.cat([own_maps, fused.features]), confidence, ego2global, receivers
        ).chunk(2)
        mixed = self.blend(own, collaborative)
        a, (h, w) = features.shape[0], self.grid.shape
        masks = fused.graph.to(features.dtype)[:, :, None, None, None].expand(a, a, 1, h, w)
        comm = full_map_stats(
            fused.graph, self.channels, h * w, fused.control_floats, fused.paper_maps
        )
        output.rounds.append(
            RoundOutput(
                self.head(mixed),
                confidence.detach(),
                masks,
                fused.graph,
                fused.attention,
                comm,
                features=mixed,
            )
        )
        return output


def _rows(receivers: Tensor | None, count: int, device: torch.device) -> Tensor:
    """The egos [R] a module fuses for: ``receivers``, or every agent."""
    return torch.arange(count, device=device) if receivers is None else receivers


def _warped_rows(
    features: Tensor, transforms: Tensor, grid: Grid, receivers: Tensor | None
) -> tuple[Tensor, Tensor]:
    """Every agent's map in each receiver's grid, ego first: (warped [R, A, D, S, S], covered
    bool [R, A, 1, S, S]), for every agent where ``receivers`` is None."""
    only = receiving_pairs(receivers, features.shape[0], features.device)
    rows = _rows(receivers, features.shape[0], features.device)
    warped = warp_to_ego(features, transforms, grid, only)[rows]
    covered = received_cells(transforms, grid, features, only)[rows]
    return ego_first(warped, receivers), ego_first(covered, receivers)


# --------------------------------------------------------------------------- When2com
class When2comFusion(nn.Module):
    """When2com's handshake and weighted sum of whole maps.

    Each agent codes its own map (two stride-2 convs, average pooling) into a query q (sent) and
    a key k (kept). Receiver i broadcasts q_i; every agent j answers with its matching score
    s_ij = (W q_i)·k_j / sqrt(key_dim) (general attention); a_ij = softmax_j(s_ij) over all
    agents, i included. Training uses every a_ij (dense, as the original); in eval mode an edge
    j → i is kept only when a_ij > ``threshold`` (default 1/A, "activated"), the ego always (the
    paper's activated graph selects whom to fuse, it does not shrink the ego's map). The kept
    weights are renormalised per cell over the agents whose square covers it (as DiscoNet's
    softmax; the original sums warped zeros there): F_i' = Σ_kept a_ij c_ij warp(F_j → i) /
    Σ_kept a_ij c_ij, c_ij = 1 where j covers the cell. With no neighbour kept F_i' = F_i, the
    single-agent path.
    """

    def __init__(
        self,
        channels: int,
        grid: Grid,
        query_dim: int = WHEN2COM_QUERY_DIM,
        key_dim: int = WHEN2COM_KEY_DIM,
        threshold: float | None = None,
    ):
        super().__init__()
        if min(query_dim, key_dim) < 1:
            raise ValueError(f"query_dim and key_dim must be >= 1, got {query_dim}, {key_dim}")
        if threshold is not None and not 0 <= threshold < 1:
            raise ValueError(f"threshold must be in [0, 1), got {threshold}")
        self.grid = grid
        self.query_dim = query_dim
        self.key_dim = key_dim
        self.threshold = threshold
        self.trunk = nn.Sequential(
            conv_bn_relu(channels, channels, 3, 2),
            conv_bn_relu(channels, channels, 3, 2),
            nn.AdaptiveAvgPool2d(WHEN2COM_POOL),
            nn.Flatten(),
        )
        code = channels * WHEN2COM_POOL**2
        self.query = nn.Linear(code, query_dim)
        self.key = nn.Linear(code, key_dim, bias=False)  # a key bias cancels in the softmax
        self.match = nn.Linear(query_dim, key_dim, bias=False)  # W of q^T W k

    def matching(self, features: Tensor) -> Tensor:
        """a [A(receiver i), A(source j)]: softmax over j of the matching scores s_ij."""
        code = self.trunk(features)  # [A, code]
        scores = self.match(self.query(code)) @ self.key(code).T  # [A, A]
        return torch.softmax(scores / math.sqrt(self.key_dim), dim=1)

    def forward(
        self, features: Tensor, transforms: Tensor, receivers: Tensor | None = None
    ) -> Fused:
        a = features.shape[0]
        weights = self.matching(features)  # [A, A]
        kept = torch.ones_like(weights, dtype=torch.bool)
        if not self.training:
            threshold = 1.0 / a if self.threshold is None else self.threshold
            kept = (weights > threshold) | _eye(a, features.device)
        warped, covered = _warped_rows(features, transforms, self.grid, receivers)
        activated = (weights * kept)[_rows(receivers, a, features.device)]  # [R, A]
        coef = ego_first(activated, receivers)[:, :, None, None, None] * covered.to(weights.dtype)
        coef = coef / coef.sum(dim=1, keepdim=True)  # the ego covers every cell of its grid
        fused = (coef * warped).sum(dim=1)  # [R, D, S, S]
        attention = coef.transpose(1, 2)  # [R, 1, A, S, S]
        # q_j to every agent, its score back: query_dim + 1 floats on each directed edge
        return Fused(fused, attention, kept.T, self.query_dim + 1)


# --------------------------------------------------------------------------- V2VNet
class ConvGRUCell(nn.Module):
    """Convolutional GRU whose candidate is its input plus a learnt correction:
    z, r = σ(conv([x, h])); ĥ = x + tanh(conv([x, r ⊙ h])); h' = (1 − z) ⊙ h + z ⊙ ĥ
    (``forward(inputs [N, C, S, S], state [N, C, S, S]) → h'``). The standard cell's candidate
    is tanh(conv(·)) alone; with the correction starting at :data:`CORRECTION_INIT` this one
    starts as a per-channel convex mix of its state and its input (the fair start)."""

    def __init__(self, channels: int, kernel_size: int = 3):
        super().__init__()
        pad = kernel_size // 2
        self.gates = nn.Conv2d(2 * channels, 2 * channels, kernel_size, padding=pad)
        self.candidate = _small_correction(
            nn.Conv2d(2 * channels, channels, kernel_size, padding=pad)
        )

    def forward(self, inputs: Tensor, state: Tensor) -> Tensor:
        update, reset = torch.sigmoid(self.gates(torch.cat([inputs, state], 1))).chunk(2, dim=1)
        candidate = inputs + torch.tanh(self.candidate(torch.cat([inputs, reset * state], 1)))
        return state + update * (candidate - state)


class V2VNetFusion(nn.Module):
    """V2VNet's spatially aware graph message passing over whole maps.

    Node states h_i⁽⁰⁾ = F_i, each in its own grid. Per iteration, every directed edge j → i
    computes m_j→i = warp(h_j → i) + CNN([warp(h_j → i), h_i]) (the warped state and a learnt
    correction, which starts small: the fair start); node i averages its messages per cell over
    the neighbours whose square covers the cell and updates h_i by a ConvGRU there (where no
    neighbour covers a cell, nothing arrived and h_i stays). The final state is the fused map:
    the carried single-agent block and the shared head are the output network. Every agent
    receives every F_j once and can run the whole graph itself, so all agents' states are
    computed once and shared here.
    """

    def __init__(self, channels: int, grid: Grid, iterations: int = V2VNET_ITERATIONS):
        super().__init__()
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        self.grid = grid
        self.iterations = iterations
        self.message = _small_correction(nn.Conv2d(2 * channels, channels, 3, padding=1))
        self.update = ConvGRUCell(channels)

    def forward(
        self, features: Tensor, transforms: Tensor, receivers: Tensor | None = None
    ) -> Fused:
        a = features.shape[0]
        eye = _eye(a, features.device)
        covered = received_cells(transforms, self.grid, features) & ~eye[:, :, None, None, None]
        neighbour = covered.to(features.dtype)  # [A(ego), A(source), 1, S, S]
        count = neighbour.sum(dim=1, keepdim=True)  # [A, 1, 1, S, S]
        share = neighbour / count.clamp(min=1)
        reached = (count[:, 0] > 0).to(features.dtype)  # [A, 1, S, S]
        only = receiving_pairs(receivers, a, features.device)
        state = features
        for iteration in range(self.iterations):
            # the last iteration updates the receivers alone: nothing reads the others' states
            last = iteration + 1 == self.iterations and only is not None
            edges = ~eye & only if last else ~eye
            ego, source = torch.nonzero(edges, as_tuple=True)  # [P] directed edges source → ego
            warped = warp_to_ego(state, transforms, self.grid, edges if last else None)
            warped = warped[ego, source]  # [P, D, S, S]
            messages = warped + self.message(torch.cat([warped, state[ego]], 1))
            mean = torch.zeros_like(state).index_add(0, ego, messages * share[ego, source])
            rows = receivers if last else slice(None)
            old = state[rows]
            state = old + reached[rows] * (self.update(mean[rows], old) - old)
        rows = _rows(receivers, a, features.device)
        weights = torch.where(eye[:, :, None, None, None], 1.0, share).to(features.dtype)
        attention = ego_first(weights[rows], receivers).transpose(1, 2)  # [R, 1, A, S, S]
        return Fused(state, attention, torch.ones_like(eye), 0, self.iterations)


# --------------------------------------------------------------------------- DiscoNet
class DiscoNetFusion(nn.Module):
    """DiscoNet's per-cell edge weights (its distillation from an early-fusion teacher is not
    used): w_ij = 1×1-conv net([F_i, warp(F_j → i)]) for every j, the ego's pair (F_i, F_i)
    included; softmax over the agents that cover the cell; F_i' = Σ_j w_ij · warp(F_j → i)."""

    def __init__(self, channels: int, grid: Grid, hidden: tuple[int, ...] = DISCONET_HIDDEN):
        super().__init__()
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden must be non-empty positive widths, got {hidden}")
        self.grid = grid
        widths = (2 * channels, *hidden)
        self.edge = nn.Sequential(
            *(
                conv_bn_relu(c_in, c_out, kernel=1)
                for c_in, c_out in zip(widths[:-1], hidden, strict=True)
            ),
            nn.Conv2d(hidden[-1], 1, 1, bias=False),  # a bias cancels in the softmax
        )

    def forward(
        self, features: Tensor, transforms: Tensor, receivers: Tensor | None = None
    ) -> Fused:
        a = features.shape[0]
        warped, covered = _warped_rows(features, transforms, self.grid, receivers)
        own = features if receivers is None else features[receivers]
        pairs = torch.cat([own[:, None].expand_as(warped), warped], dim=2)
        logits = self.edge(pairs.flatten(0, 1)).unflatten(0, warped.shape[:2])  # [R, A, 1, S, S]
        weights = torch.softmax(logits.masked_fill(~covered, float("-inf")), dim=1)
        fused = (weights * warped).sum(dim=1)  # [R, D, S, S]
        graph = torch.ones(a, a, dtype=torch.bool, device=features.device)
        return Fused(fused, weights.transpose(1, 2), graph)


# --------------------------------------------------------------------------- V2X-ViT
class AgentAttentionLayer(nn.Module):
    """One pre-norm transformer layer over the agent tokens of each cell, whose residual is the
    attention-weighted sum of the tokens (Eq. 3's per-cell sum over the agents, as in
    Where2comm's block): a_ij = softmax_j(q(LN x_i)·k(LN x_j)) per head over the unpadded
    tokens, x_i ← Σ_j a_ij ⊙ x_j + W_o Σ_j a_ij v(LN x_j) (head h's weights scale head h's
    channel slice of the tokens), then x + FFN(LN(x)). The original's residual is x_i itself.
    W_o and the FFN's last layer start at :data:`CORRECTION_INIT` of their default scale (the
    fair start), so the layer starts as a convex combination of the tokens.
    ``forward(x [L, N, D], padding bool [L, N]) → (x, weights [L, h, N, N])``."""

    def __init__(self, channels: int, heads: int, ffn_dim: int):
        super().__init__()
        if heads < 1 or channels % heads:
            raise ValueError(f"heads ({heads}) must divide channels ({channels})")
        self.heads = heads
        self.norm_attention = nn.LayerNorm(channels)
        self.attention = nn.MultiheadAttention(channels, heads, batch_first=True)
        _small_correction(self.attention.out_proj)
        self.norm_ffn = nn.LayerNorm(channels)
        self.ffn = nn.Sequential(
            nn.Linear(channels, ffn_dim),
            nn.GELU(),
            _small_correction(nn.Linear(ffn_dim, channels)),
        )

    def forward(self, x: Tensor, padding: Tensor) -> tuple[Tensor, Tensor]:
        y = self.norm_attention(x)
        attended, weights = self.attention(
            y, y, y, key_padding_mask=padding, need_weights=True, average_attn_weights=False
        )
        length, count, channels = x.shape
        by_head = x.reshape(length, count, self.heads, channels // self.heads)
        tokens = torch.einsum("lhij,ljhc->lihc", weights, by_head).reshape_as(x)
        x = tokens + attended
        return x + self.ffn(self.norm_ffn(x)), weights


class V2XViTFusion(nn.Module):
    """V2X-ViT's per-cell multi-agent self-attention over whole maps: at every cell of the ego's
    grid, the tokens of the ego and of the neighbours covering the cell attend to each other
    through ``layers`` transformer layers; the ego's token is the fused feature (the original
    layer-norms it; here the carried single-agent block reads it, as it reads the ego's own
    map). All agents are UAVs, so the original's agent-type-specific projections are one set."""

    def __init__(
        self,
        channels: int,
        grid: Grid,
        *,
        heads: int,
        ffn_dim: int,
        layers: int = V2XVIT_LAYERS,
    ):
        super().__init__()
        if layers < 1:
            raise ValueError(f"layers must be >= 1, got {layers}")
        self.grid = grid
        self.heads = heads
        self.layers = nn.ModuleList(
            AgentAttentionLayer(channels, heads, ffn_dim) for _ in range(layers)
        )

    def forward(
        self, features: Tensor, transforms: Tensor, receivers: Tensor | None = None
    ) -> Fused:
        a, d, (h, w) = features.shape[0], features.shape[1], features.shape[-2:]
        warped, covered = _warped_rows(features, transforms, self.grid, receivers)
        r = len(warped)
        x = warped.permute(0, 3, 4, 1, 2).reshape(r * h * w, a, d)  # [L, N, D] per cell
        padding = ~covered[:, :, 0].permute(0, 2, 3, 1).reshape(r * h * w, a)  # [L, N]
        for layer in self.layers:
            x, weights = layer(x, padding)
        fused = x[:, 0].reshape(r, h, w, d).permute(0, 3, 1, 2)  # [R, D, S, S]
        attention = weights[:, :, 0].reshape(r, h, w, self.heads, a).permute(0, 3, 4, 1, 2)
        graph = torch.ones(a, a, dtype=torch.bool, device=features.device)
        return Fused(fused.contiguous(), attention, graph)


# --------------------------------------------------------------------------- registry
def _when2com(cfg: ModelConfig) -> FullMapDetector:
    return FullMapDetector(cfg, When2comFusion(cfg.encoder.bev_channels, cfg.grid.grid()))


def _v2vnet(cfg: ModelConfig) -> FullMapDetector:
    return FullMapDetector(cfg, V2VNetFusion(cfg.encoder.bev_channels, cfg.grid.grid()))


def _disconet(cfg: ModelConfig) -> FullMapDetector:
    return FullMapDetector(cfg, DiscoNetFusion(cfg.encoder.bev_channels, cfg.grid.grid()))


def _v2xvit(cfg: ModelConfig) -> FullMapDetector:
    fusion = V2XViTFusion(
        cfg.encoder.bev_channels,
        cfg.grid.grid(),
        heads=cfg.fusion.heads,
        ffn_dim=cfg.fusion.ffn_dim,
    )
    return FullMapDetector(cfg, fusion)


#: The full-map baselines by method name (the registry, ``model.methods.registry.METHODS``, lists them).
FULL_MAP_BASELINES: dict[str, Callable[[ModelConfig], nn.Module]] = {
    "when2com": _when2com,
    "v2vnet": _v2vnet,
    "disconet": _disconet,
    "v2xvit": _v2xvit,
}
