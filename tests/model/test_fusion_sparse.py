"""The fusion attends only where messages arrived: its values *and gradients* equal dense
per-cell attention (torch's multi-head attention with a key padding mask) over every cell."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from model.fusion.attention import ConfidenceAwareFusion, sensor_positional_encoding

E, N, D, S, HEADS = 2, 4, 8, 6, 2


def _dense_reference(
    fusion: ConfidenceAwareFusion, inputs: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fused [E, D, S, S] and weights [E, h, N, S, S] with every cell attending over all N
    tokens (the absent ones masked), SCM applied to the MHA weights by hand."""
    in_weight = torch.cat([fusion.query.weight, fusion.key_value.weight])  # [3D, D]
    in_bias = torch.cat([fusion.query.bias, fusion.key_value.bias])
    x = inputs["features"] + sensor_positional_encoding(inputs["distance"], D)
    tokens = x.permute(0, 3, 4, 1, 2).reshape(-1, N, D)  # [L, N, D]
    ignore = inputs["received"][:, :, 0].permute(0, 2, 3, 1).reshape(-1, N) == 0
    ignore[:, 0] = False
    seq_first = tokens.transpose(0, 1)  # [N, L, D]
    _, weights = F.multi_head_attention_forward(
        seq_first[:1],
        seq_first,
        seq_first,
        D,
        HEADS,
        in_weight,
        in_bias,
        None,
        None,
        False,
        0.0,
        fusion.out.weight,
        fusion.out.bias,
        key_padding_mask=ignore,
        average_attn_weights=False,
    )
    conf = inputs["confidence"][:, :, 0].permute(0, 2, 3, 1).reshape(-1, 1, N)  # [L, 1, N]
    weights = weights[:, :, 0] * conf  # [L, h, N]
    value = F.linear(tokens, in_weight[2 * D :], in_bias[2 * D :])  # [L, N, D]
    mixed = torch.einsum("lhn,lnhc->lhc", weights, value.reshape(-1, N, HEADS, D // HEADS))
    y = fusion.norm_attention(tokens[:, 0] + fusion.out(mixed.reshape(-1, D)))
    y = fusion.norm_ffn(y + fusion.ffn(y))
    fused = y.reshape(E, S, S, D).permute(0, 3, 1, 2)
    return fused, weights.reshape(E, S, S, HEADS, N).permute(0, 3, 4, 1, 2)


@pytest.mark.parametrize("arrived", [0.0, 0.05, 0.5, 1.0])
def test_sparse_attention_equals_dense_attention_with_gradients(arrived: float) -> None:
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
        fusion.open_gate()  # Eq. 3 exactly: the dense reference has no gate
    leaves = [inputs["features"].requires_grad_(), inputs["confidence"].requires_grad_()]
    leaves += [p for name, p in fusion.named_parameters() if name != "gate.weight"]
    probe = torch.randn(E, HEADS, N, S, S, generator=gen, dtype=torch.float64)

    def gradients(fused: torch.Tensor, weights: torch.Tensor) -> list[torch.Tensor]:
        loss = fused.square().sum() + (weights * probe).sum()
        return list(torch.autograd.grad(loss, leaves))

    out = fusion(**inputs)
    fused, weights = _dense_reference(fusion, inputs)
    torch.testing.assert_close(out.fused, fused)
    torch.testing.assert_close(out.attention, weights)
    for got, expected in zip(gradients(*out), gradients(fused, weights), strict=True):
        torch.testing.assert_close(got, expected, rtol=1e-9, atol=1e-10)
