"""Where2comm's spatial confidence-aware message fusion (paper Sec. 4.4, Eq. 3, Table 2).

Eq. 3 gives the weights W_j→i; the unnumbered equation after it, F_i^(k+1) = FFN(Σ_j W_j→i ⊙
Z_j→i), is called "the fusion sum" below.

Every cell of the ego's BEV grid is fused on its own: the ego's feature is the query of a
multi-head attention over the ego and the neighbours whose message reached that cell, the
attention weights are multiplied by the senders' confidence C_j, and a sensor positional
encoding of the sensor-to-cell distance is added to the features before attention.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from coperception_uavs.core.geometry import Grid
from model.config import NEIGHBOUR_LOGIT_INIT, ModelConfig
from model.encoding.warp import warp_to_ego

#: The base of the sinusoid wavelengths, as in Vaswani et al. and the paper's SPE.
SPE_BASE = 10000.0


def sensor_positional_encoding(distance: Tensor, channels: int) -> Tensor:
    """The paper's SPE of the sensor-to-cell distance (appendix, "Sensor positional encoding").

    SPE(d, 2p) = sin(d / 10000^(2p/D)) and SPE(d, 2p+1) = cos(d / 10000^(2p/D)) for
    p = 0 … D/2 − 1. ``distance`` [..., S, S] in metres → [..., D, S, S]; D must be even.
    """
    return _spe_channels_last(distance, channels).movedim(-1, -3)


def _spe_channels_last(distance: Tensor, channels: int) -> Tensor:
    """:func:`sensor_positional_encoding` with the channels last: [...] → [..., D]."""
    if channels < 2 or channels % 2:
        raise ValueError(f"SPE needs an even channel count >= 2, got {channels}")
    exponent = torch.arange(0, channels, 2, dtype=torch.float64, device=distance.device) / channels
    inv_wavelength = (SPE_BASE**-exponent).to(distance.dtype)  # [D/2]
    angle = distance[..., None] * inv_wavelength  # [..., D/2]
    return torch.stack([torch.sin(angle), torch.cos(angle)], dim=-1).flatten(-2)  # [..., D]


def ego_first(stacked: Tensor, egos: Tensor | None = None) -> Tensor:
    """Reorder warped maps [R(ego), A(source j), ...] so that index 0 of every ego's row is
    the ego itself, then the other agents in ascending order: the layout fusion expects.
    ``egos`` [R] names each row's ego (default: row i is agent i, R = A)."""
    a = stacked.shape[1]
    egos = range(a) if egos is None else egos.tolist()
    order = [r * a + j for r, i in enumerate(egos) for j in (i, *(j for j in range(a) if j != i))]
    index = torch.tensor(order, dtype=torch.int64, device=stacked.device)  # [R·A]
    # index_select on the flat pair axis: its backward is an index_add, not a scatter.
    return stacked.flatten(0, 1).index_select(0, index).unflatten(0, stacked.shape[:2])


def received_cells(
    transforms: Tensor, grid: Grid, like: Tensor, active: Tensor | None = None
) -> Tensor:
    """bool [A(ego i), A(source j), 1, S, S]: cells of i's grid that j's square covers (the
    diagonal is all True), for ``transforms`` [A, A, 3, 3] and maps ``like`` [A, D, S, S];
    ``active`` as in :func:`~model.encoding.warp.warp_pairs` (the other pairs: False)."""
    ones = like.new_ones(like.shape[0], 1, *like.shape[-2:])
    return warp_to_ego(ones, transforms, grid, active) > 0.5


class FusionOutput(NamedTuple):
    """``fused`` [E, D, S, S]: F_i^(k+1); ``attention`` [E, heads, 1+J, S, S]: the weights
    W_j→i actually applied to the values (after the confidence product when SCM is on; 0 where
    nothing was received)."""

    fused: Tensor
    attention: Tensor


class _Attended(NamedTuple):
    """The fusion at the P cells where a message arrived: ``cells`` flat indices into the
    E·S·S cells (ascending); ``tokens`` [P, D] Σ_j a_j ⊙ x_j; ``values`` [P, D] Σ_j W_j ⊙ v_j;
    ``weights`` [P, N, h] W_j (0 where nothing came)."""

    cells: Tensor
    tokens: Tensor
    values: Tensor
    weights: Tensor


class ConfidenceAwareFusion(nn.Module):
    """Per-location attention with the ego as query over ego + received neighbour features.

    One transformer block per cell, vectorised over all E·S·S cells at once:
    x_j = Z_j + SPE(d_j); q = W_q x_ego; k_j, v_j = W_k x_j, W_v x_j;
    a_j = softmax_j(q·k_j / sqrt(D/h) + b_j) over the received j, ego included (Eq. 3's MHA_W),
    W_j = a_j ⊙ C_j (SCM); y = LN(Σ_j a_j ⊙ x_j + W_o Σ_j W_j ⊙ v_j); F^(k+1) = LN(y + FFN(y)).

    The fusion sum Σ_j W_j ⊙ Z_j (Eq. 3's F_i = FFN(Σ_j W_j→i ⊙ Z_j→i), the ego among the j) is
    taken per head: head h's weights scale head h's channel slice. It appears twice: on the
    value projections (the attention output, weights W_j with the confidence product of Eq. 3,
    not renormalised) and on the tokens themselves (the residual, weights a_j, which sum to 1).
    So where a neighbour's weight is high its feature replaces the ego's at that cell, residual
    included; with the ego alone a_i = 1 and the block is y = LN(x_i + W_o C_i v_i), the
    single-agent (``no_collab``) block. The paper adds SPE to the features "before inputting
    to the transformer", so every token carries its own sensor's SPE.

    The fair start is an offset on the neighbours' logits, not a zero factor (docs/model.md):
    b_j = β_h for every neighbour (0 for the ego), a learnable per-head trust
    ``neighbour_logit`` that starts at ``neighbour_logit_init`` (default
    :data:`~model.config.NEIGHBOUR_LOGIT_INIT`, −8). A neighbour's
    share then starts at about e^-8 ≈ 3e-4 of the ego's, so the block is the ego-only block to
    that precision (a Where2comm loaded from a trained ``no_collab`` starts at its outputs), yet
    no share is exactly 0: every parameter of the neighbour path (query, key, value, output,
    β) gets a gradient from the first step, scaled by the shares. AdamW normalises each
    parameter's step, so that scale does not slow the query and key weights, which move every
    neighbour logit at once. ``neighbour_logit_init=0`` gives Eq. 3's weights exactly (the
    equation tests).

    Ablation switches (Table 2; its text calls the first row "vanilla attention"):
    ``use_mha=False`` → single-head attention (``heads`` is ignored), the table's empty row
    when SPE and SCM are off too; ``use_spe=False`` → no positional encoding;
    ``use_scm=False`` → the softmax weights are used as they are.
    """

    def __init__(
        self,
        channels: int,
        *,
        heads: int,
        ffn_dim: int,
        use_mha: bool = True,
        use_spe: bool = True,
        use_scm: bool = True,
        neighbour_logit_init: float = NEIGHBOUR_LOGIT_INIT,
    ):
        super().__init__()
        self.channels = channels
        self.heads = heads if use_mha else 1
        if heads < 1 or channels % self.heads:
            raise ValueError(f"heads ({self.heads}) must divide channels ({channels})")
        if use_spe and channels % 2:
            raise ValueError(f"SPE needs an even channel count, got {channels}")
        self.use_spe = use_spe
        self.use_scm = use_scm
        self.query = nn.Linear(channels, channels)
        self.key_value = nn.Linear(channels, 2 * channels)
        self.out = nn.Linear(channels, channels)
        self.neighbour_logit = nn.Parameter(torch.full((self.heads,), neighbour_logit_init))
        self.norm_attention = nn.LayerNorm(channels)
        self.ffn = nn.Sequential(
            nn.Linear(channels, ffn_dim), nn.ReLU(inplace=True), nn.Linear(ffn_dim, channels)
        )
        self.norm_ffn = nn.LayerNorm(channels)

    def forward(
        self, features: Tensor, received: Tensor, confidence: Tensor, distance: Tensor
    ) -> FusionOutput:
        """Fuse each ego's map with what its neighbours sent, all in the ego's grid.

        ``features`` [E, 1+J, D, S, S]: index 0 the ego's own F_i, then the neighbours' warped
        Z_j→i. ``received`` [E, 1+J, 1, S, S]: 1 where agent j's feature at that cell reached
        the ego (index 0 is always treated as received). ``confidence`` [E, 1+J, 1, S, S]: C_j
        warped into the ego grid, the ego's own at index 0. ``distance`` [E, 1+J, S, S]: metres
        from agent j's sensor to each cell.

        Where no neighbour's message arrived, the softmax runs over the ego alone and is exactly
        1, so the block there is the ego-only one; keys, queries and the softmax are computed
        only for the tokens that arrived (with a small budget, a few cells).
        """
        e, n, d, rows, cols = features.shape
        h = self.heads
        ego = features[:, 0].permute(0, 2, 3, 1).reshape(-1, d)  # [L, D], L = E·S·S
        if self.use_spe:
            ego = ego + _spe_channels_last(distance[:, 0], d).reshape(-1, d)
        value = F.linear(ego, self.key_value.weight[d:], self.key_value.bias[d:])  # [L, D]
        ego_weight = (
            confidence[:, 0, 0].reshape(-1, 1) if self.use_scm else ego.new_ones(len(ego), 1)
        )  # [L, 1]
        weights = torch.cat(
            [ego_weight[:, None].expand(-1, 1, h), ego_weight.new_zeros(len(ego), n - 1, h)], 1
        )  # [L, N, h]
        attended = self._attend(ego, value, features, received[:, 1:, 0] > 0, confidence, distance)
        tokens = ego.index_copy(0, attended.cells, attended.tokens.to(ego.dtype))
        mixed = (ego_weight * value).index_copy(0, attended.cells, attended.values.to(ego.dtype))
        weights = weights.index_copy(0, attended.cells, attended.weights.to(weights.dtype))

        y = self.norm_attention(tokens + self.out(mixed))  # [L, D]
        y = self.norm_ffn(y + self.ffn(y))
        fused = y.reshape(e, rows, cols, d).permute(0, 3, 1, 2)  # [E, D, S, S]
        attention = weights.reshape(e, rows, cols, n, h).permute(0, 4, 3, 1, 2)  # [E, h, N, S, S]
        return FusionOutput(fused.contiguous(), attention)

    def _attend(
        self,
        ego: Tensor,
        value: Tensor,
        features: Tensor,
        present: Tensor,
        confidence: Tensor,
        distance: Tensor,
    ) -> _Attended:
        """The attention at the P cells where some neighbour's message arrived.

        ``ego`` [L, D] and its ``value`` [L, D] at every cell; ``present`` bool [E, J, S, S].
        Only the T arrived neighbour tokens are projected. It also runs when P = 0, so that
        every parameter gets a (zero) gradient.
        """
        n, d, cells_per_map = features.shape[1], features.shape[2], features[0, 0, 0].numel()
        h, dh = self.heads, d // self.heads
        by_cell = present.permute(0, 2, 3, 1).reshape(len(ego), n - 1)  # [L, J]
        token_cell, j = by_cell.nonzero().unbind(1)  # [T], sorted by cell
        cells, slot = torch.unique_consecutive(token_cell, return_inverse=True)  # [P], [T]
        sample, pixel = token_cell // cells_per_map, token_cell % cells_per_map  # [T]
        source = j + 1  # [T] index into N (0 is the ego)
        arrived = features.flatten(3)[sample, source, :, pixel]  # [T, D]
        if self.use_spe:
            arrived = arrived + _spe_channels_last(distance.flatten(2)[sample, source, pixel], d)
        conf = confidence[:, :, 0].flatten(2)[cells // cells_per_map, :, cells % cells_per_map]
        q = self.query(ego[cells]).reshape(-1, h, dh)  # [P, h, dh]
        weight, bias = self.key_value.weight[:d], self.key_value.bias[:d]
        key_ego = F.linear(ego[cells], weight, bias).reshape(-1, h, dh)  # [P, h, dh]
        key, val = self.key_value(arrived).reshape(-1, 2, h, dh).unbind(dim=1)  # [T, h, dh]
        logits = torch.cat(
            [
                ((q * key_ego).sum(dim=-1) / math.sqrt(dh))[:, None],
                q.new_full((len(cells), n - 1, h), float("-inf")),
            ],
            dim=1,
        )  # [P, N, h]
        arrived_logits = (q[slot] * key).sum(dim=-1) / math.sqrt(dh) + self.neighbour_logit
        shares = torch.softmax(logits.index_put((slot, source), arrived_logits), dim=1)
        weights = shares * conf[:, :, None] if self.use_scm else shares  # [P, N, h]
        values = weights[:, 0, :, None] * value[cells].reshape(-1, h, dh)  # [P, h, dh]
        values = values.index_add(0, slot, weights[slot, source, :, None] * val)
        tokens = shares[:, 0, :, None] * ego[cells].reshape(-1, h, dh)  # [P, h, dh]
        tokens = tokens.index_add(
            0, slot, shares[slot, source, :, None] * arrived.reshape(-1, h, dh)
        )
        return _Attended(cells, tokens.reshape(-1, d), values.reshape(-1, d), weights)


def build_fusion(cfg: ModelConfig) -> ConfidenceAwareFusion:
    """The confidence-aware fusion block of ``cfg`` (Where2comm's, and every full-map baseline's
    single-agent path: the same submodule ``fusion`` in each, so ``no_collab``'s weights load)."""
    fusion = cfg.fusion
    return ConfidenceAwareFusion(
        cfg.encoder.bev_channels,
        heads=fusion.heads,
        ffn_dim=fusion.ffn_dim,
        use_mha=fusion.use_mha,
        use_spe=fusion.use_spe,
        use_scm=fusion.use_scm,
        neighbour_logit_init=fusion.neighbour_logit_init,
    )
