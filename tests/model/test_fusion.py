"""Sensor positional encoding and the confidence-aware per-location attention fusion."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from torch import nn

from model.fusion.attention import ConfidenceAwareFusion, ego_first, sensor_positional_encoding

E, N, D, S = 2, 4, 8, 5


def _inputs(seed: int = 0, n: int = N) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    received = (torch.rand(E, n, 1, S, S, generator=gen) > 0.4).float()
    received[:, 0] = 1.0
    features = torch.randn(E, n, D, S, S, generator=gen) * received
    return {
        "features": features,
        "received": received,
        "confidence": torch.rand(E, n, 1, S, S, generator=gen),
        "distance": torch.rand(E, n, S, S, generator=gen) * 60,
    }


def _fusion(**switches: bool) -> ConfidenceAwareFusion:
    """A fusion block whose neighbour logits start at 0: Eq. 3 exactly."""
    torch.manual_seed(0)
    return ConfidenceAwareFusion(
        D, heads=2, ffn_dim=16, neighbour_logit_init=0.0, **switches
    ).eval()


def _fair_start() -> ConfidenceAwareFusion:
    """A fusion block as every run builds it: the neighbour logits start at −8."""
    torch.manual_seed(0)
    return ConfidenceAwareFusion(D, heads=2, ffn_dim=16).eval()


def _alone(fusion: ConfidenceAwareFusion, x: dict[str, torch.Tensor]) -> torch.Tensor:
    return fusion(**{k: v[:, :1] for k, v in x.items()}).fused


def test_at_the_fair_start_the_block_is_the_ego_alone():
    fusion, x = _fair_start(), _inputs()
    with torch.no_grad():
        fused, attention = fusion(**x)
        opened, alone = _fusion()(**x).fused, _alone(fusion, x)
    assert bool(x["received"][:, 1:].any())
    torch.testing.assert_close(fused, alone, rtol=0, atol=1e-2)
    assert float((opened - alone).abs().max()) > 0.1  # Eq. 3 would differ
    assert 0 < float(attention[:, :, 1:].max()) < 1e-2  # small, never exactly 0


def test_every_fusion_parameter_gets_a_gradient_at_the_fair_start():
    fusion, x = _fair_start(), _inputs(4)
    fusion(**x).fused.square().sum().backward()
    for name, param in fusion.named_parameters():
        assert bool(param.grad.abs().sum() > 0), name


def test_a_trusted_neighbour_takes_over_a_cell():
    """With a large trust β a lone neighbour's token replaces the ego's at a cell, residual
    included: the block equals the ego-only block run on that neighbour's token."""
    fusion, x = _fair_start(), _inputs(3, n=2)
    x["received"][:, 1] = 1.0
    with torch.no_grad():
        fusion.neighbour_logit.fill_(40.0)
        fused = fusion(**x).fused
        as_ego = _alone(fusion, {k: v[:, 1:] for k, v in x.items()})
    torch.testing.assert_close(fused, as_ego, rtol=0, atol=1e-5)


def test_spe_equals_the_paper_formula_by_hand():
    distance = torch.tensor([[[0.0, 1.5], [7.0, 42.0]]], dtype=torch.float64)  # [1, 2, 2]
    spe = sensor_positional_encoding(distance, 6)
    assert spe.shape == (1, 6, 2, 2)
    for (r, c), d in zip(itertools.product(range(2), range(2)), [0.0, 1.5, 7.0, 42.0], strict=True):
        expected = [
            math.sin(d),
            math.cos(d),
            math.sin(d / 10000 ** (2 / 6)),
            math.cos(d / 10000 ** (2 / 6)),
            math.sin(d / 10000 ** (4 / 6)),
            math.cos(d / 10000 ** (4 / 6)),
        ]
        assert spe[0, :, r, c].tolist() == pytest.approx(expected, abs=1e-12)
    batched = sensor_positional_encoding(torch.rand(3, 2, 4, 4), 4)
    assert batched.shape == (3, 2, 4, 4, 4)
    with pytest.raises(ValueError):
        sensor_positional_encoding(distance, 5)


def test_ego_first_puts_each_ego_at_index_zero():
    stacked = torch.arange(9).reshape(3, 3)  # value = 3 * ego + source
    assert ego_first(stacked).tolist() == [[0, 1, 2], [4, 3, 5], [8, 6, 7]]


def test_fusion_shapes_and_attention_masking():
    inputs = _inputs()
    out = _fusion(use_scm=False)(**inputs)
    assert out.fused.shape == (E, D, S, S)
    assert out.attention.shape == (E, 2, N, S, S)
    torch.testing.assert_close(out.attention.sum(dim=2), torch.ones(E, 2, S, S))
    not_received = (inputs["received"][:, None, :, 0] == 0).expand_as(out.attention)
    assert torch.equal(out.attention[not_received], torch.zeros(int(not_received.sum())))


def test_scm_multiplies_the_softmax_weights_without_renormalising():
    inputs = _inputs(1)
    plain = _fusion(use_scm=False)(**inputs).attention
    scm = _fusion(use_scm=True)(**inputs).attention
    torch.testing.assert_close(scm, plain * inputs["confidence"][:, None, :, 0])


def test_matches_torch_multihead_attention_without_scm_and_spe():
    inputs = _inputs(2)
    fusion = _fusion(use_spe=False, use_scm=False)
    reference = nn.MultiheadAttention(D, 2, batch_first=True)
    with torch.no_grad():
        reference.in_proj_weight.copy_(torch.cat([fusion.query.weight, fusion.key_value.weight]))
        reference.in_proj_bias.copy_(torch.cat([fusion.query.bias, fusion.key_value.bias]))
        reference.out_proj.weight.copy_(fusion.out.weight)
        reference.out_proj.bias.copy_(fusion.out.bias)
        tokens = inputs["features"].permute(0, 3, 4, 1, 2).reshape(-1, N, D)  # [L, N, D]
        ignore = inputs["received"][:, :, 0].permute(0, 2, 3, 1).reshape(-1, N) == 0
        attended, weights = reference(
            tokens[:, :1], tokens, tokens, key_padding_mask=ignore, average_attn_weights=False
        )
        shares = weights[:, :, 0].reshape(-1, 2, N)  # [L, h, N]
        residual = torch.einsum("lhn,lnhc->lhc", shares, tokens.reshape(-1, N, 2, D // 2))
        y = fusion.norm_attention(residual.reshape(-1, D) + attended[:, 0])
        y = fusion.norm_ffn(y + fusion.ffn(y))
        out = fusion(**inputs)
    torch.testing.assert_close(out.fused, y.reshape(E, S, S, D).permute(0, 3, 1, 2))
    torch.testing.assert_close(
        out.attention, weights[:, :, 0].reshape(E, S, S, 2, N).permute(0, 3, 4, 1, 2)
    )


def test_no_neighbour_received_equals_fusing_the_ego_alone():
    inputs = _inputs(3)
    inputs["received"][:, 1:] = 0.0
    fusion = _fusion()
    with torch.no_grad():
        together = fusion(**inputs)
        alone = fusion(**{k: v[:, :1] for k, v in inputs.items()})
    torch.testing.assert_close(together.fused, alone.fused, rtol=0, atol=1e-6)
    assert torch.equal(together.attention[:, :, 1:], torch.zeros(E, 2, N - 1, S, S))


def test_features_where_nothing_was_received_change_nothing_exactly():
    inputs = _inputs(4)
    fusion = _fusion()
    changed = dict(inputs)
    noise = torch.randn(E, N, D, S, S, generator=torch.Generator().manual_seed(9)) * 100
    changed["features"] = inputs["features"] + noise * (1 - inputs["received"])
    changed["confidence"] = inputs["confidence"] + (1 - inputs["received"]) * 0.5
    changed["distance"] = inputs["distance"] + (1 - inputs["received"][:, :, 0]) * 30
    with torch.no_grad():
        before, after = fusion(**inputs), fusion(**changed)
    assert not torch.equal(inputs["features"], changed["features"])
    assert torch.equal(before.fused, after.fused)
    assert torch.equal(before.attention, after.attention)


def test_scm_on_and_off_differ_only_when_confidence_is_not_one():
    inputs = _inputs(5)
    on, off = _fusion(use_scm=True), _fusion(use_scm=False)
    certain = dict(inputs, confidence=torch.ones(E, N, 1, S, S))
    with torch.no_grad():
        assert torch.equal(on(**certain).fused, off(**certain).fused)
        assert not torch.allclose(on(**inputs).fused, off(**inputs).fused)


def test_permuting_neighbours_leaves_the_output_unchanged():
    inputs = _inputs(6)
    order = torch.tensor([0, 3, 1, 2])
    permuted = {k: v[:, order] for k, v in inputs.items()}
    fusion = _fusion()
    with torch.no_grad():
        base, perm = fusion(**inputs), fusion(**permuted)
    torch.testing.assert_close(perm.fused, base.fused)
    torch.testing.assert_close(perm.attention, base.attention[:, :, order])


@pytest.mark.parametrize(
    ("use_mha", "use_spe", "use_scm"),
    [(False, False, False), (True, False, False), (True, True, False), (True, True, True)],
)
def test_every_table2_variant_runs_with_finite_gradients(use_mha, use_spe, use_scm):
    inputs = _inputs(7)
    inputs["received"][0, 1:] = 0.0  # one ego with no neighbour at all
    inputs["features"].requires_grad_(True)
    fusion = _fusion(use_mha=use_mha, use_spe=use_spe, use_scm=use_scm).train()
    out = fusion(**inputs)
    assert out.attention.shape[1] == (2 if use_mha else 1)
    (out.fused.square().mean() + out.attention.sum()).backward()
    grads = [p.grad for p in fusion.parameters()] + [inputs["features"].grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert torch.equal(inputs["features"].grad[0, 1:], torch.zeros(N - 1, D, S, S))


def test_spe_changes_the_output():
    inputs = _inputs(8)
    with torch.no_grad():
        with_spe = _fusion(use_spe=True)(**inputs).fused
        without = _fusion(use_spe=False)(**inputs).fused
    assert not torch.allclose(with_spe, without)


def test_rejects_heads_that_do_not_divide_channels():
    with pytest.raises(ValueError):
        ConfidenceAwareFusion(8, heads=3, ffn_dim=8)
    assert ConfidenceAwareFusion(8, heads=3, ffn_dim=8, use_mha=False).heads == 1
    with pytest.raises(ValueError):
        ConfidenceAwareFusion(7, heads=1, ffn_dim=8, use_spe=True)
