"""The fusion attends only where messages arrived: its values *and gradients* equal dense
per-cell attention over every cell (the absent tokens masked), written from the equations."""

from __future__ import annotations

import math

import pytest
import torch

from model.fusion.attention import ConfidenceAwareFusion, sensor_positional_encoding

E, N, D, S, HEADS = 2, 4, 8, 6, 2


def _dense_reference(
    fusion: ConfidenceAwareFusion, inputs: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fused [E, D, S, S] and weights [E, h, N, S, S] with every cell attending over all N
    tokens: a_j = softmax_j(q·k_j/√dh + b_j), b_j = β for the neighbours (0 for the ego);
    W_j = a_j C_j; y = LN(Σ a_j x_j + W_o Σ W_j v_j)."""
    dh = D // HEADS
    x = inputs["features"] + sensor_positional_encoding(inputs["distance"], D)
    tokens = x.permute(0, 3, 4, 1, 2).reshape(-1, N, D)  # [L, N, D]
    present = inputs["received"][:, :, 0].permute(0, 2, 3, 1).reshape(-1, N) > 0
    present[:, 0] = True
    conf = inputs["confidence"][:, :, 0].permute(0, 2, 3, 1).reshape(-1, N)  # [L, N]
    q = fusion.query(tokens[:, 0]).reshape(-1, HEADS, dh)  # [L, h, dh]
    k, v = fusion.key_value(tokens).reshape(-1, N, 2, HEADS, dh).unbind(dim=2)  # [L, N, h, dh]
    logits = torch.einsum("lhc,lnhc->lhn", q, k) / math.sqrt(dh)  # [L, h, N]
    bias = fusion.neighbour_logit[None, :, None].expand_as(logits)
    logits = logits + torch.cat([torch.zeros_like(bias[:, :, :1]), bias[:, :, 1:]], dim=2)
    shares = torch.softmax(logits.masked_fill(~present[:, None], float("-inf")), dim=2)
    weights = shares * conf[:, None]  # SCM: [L, h, N]
    values = torch.einsum("lhn,lnhc->lhc", weights, v).reshape(-1, D)
    residual = torch.einsum("lhn,lnhc->lhc", shares, tokens.reshape(-1, N, HEADS, dh))
    y = fusion.norm_attention(residual.reshape(-1, D) + fusion.out(values))
    y = fusion.norm_ffn(y + fusion.ffn(y))
    fused = y.reshape(E, S, S, D).permute(0, 3, 1, 2)
    return fused, weights.reshape(E, S, S, HEADS, N).permute(0, 3, 4, 1, 2)


@pytest.mark.parametrize("trust", [(0.0, 0.0), (0.7, -1.3), (-8.0, -8.0)])
@pytest.mark.parametrize("arrived", [0.0, 0.05, 0.5, 1.0])
def test_sparse_attention_equals_dense_attention_with_gradients(
    arrived: float, trust: tuple[float, float]
) -> None:
    gen = torch.Generator().manual_seed(int(arrived * 100))
    received = (torch.rand(E, N, 1, S, S, generator=gen) < arrived).double()
    received[:, 0] = 1.0
    inputs = {
        "features": torch.randn(E, N, D, S, S, generator=gen, dtype=torch.float64),
        "received": received,
        "confidence": torch.rand(E, N, 1, S, S, generator=gen, dtype=torch.float64),
        "distance": torch.rand(E, N, S, S, generator=gen, dtype=torch.float64) * 60,
    }
    torch.manual_seed(0)
    fusion = ConfidenceAwareFusion(D, heads=HEADS, ffn_dim=16).double()
    with torch.no_grad():
        fusion.neighbour_logit.copy_(torch.tensor(trust))
    leaves = [inputs["features"].requires_grad_(), inputs["confidence"].requires_grad_()]
    leaves += list(fusion.parameters())
    probe = torch.randn(E, HEADS, N, S, S, generator=gen, dtype=torch.float64)

    def gradients(fused: torch.Tensor, weights: torch.Tensor) -> list[torch.Tensor]:
        loss = fused.square().sum() + (weights * probe).sum()
        return list(torch.autograd.grad(loss, leaves, allow_unused=True, materialize_grads=True))

    out = fusion(**inputs)
    fused, weights = _dense_reference(fusion, inputs)
    torch.testing.assert_close(out.fused, fused)
    torch.testing.assert_close(out.attention, weights)
    for got, expected in zip(gradients(*out), gradients(fused, weights), strict=True):
        torch.testing.assert_close(got, expected, rtol=1e-9, atol=1e-10)
