"""CenterNet loss: focal loss by hand, L1 at the centres, empty targets, malformed inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from coperception_uavs.core import geometry
from devkit.targets import TargetConfig, build_targets
from model.heads.decoder import CenterNetHead, DetectionMaps
from model.heads.losses import DetectionLoss, focal_loss, regression_loss

GRID = geometry.Grid(range_m=16.0, m_per_cell=0.5)  # 32 x 32 cells


def test_focal_loss_of_a_hand_computed_2x2_example() -> None:
    # probabilities [[1/2, 3/4], [1/4, 3/4]]
    logits = torch.tensor([[[[0.0, math.log(3.0)], [-math.log(3.0), math.log(3.0)]]]])
    ln2, ln4, ln43 = math.log(2.0), math.log(4.0), math.log(4.0 / 3.0)
    # -log p = ln 2 at p = 1/2, ln 4/3 at p = 3/4; -log(1-p) = ln 4 at p = 3/4, ln 4/3 at p = 1/4
    cases = [
        # one peak (top left) and one Gaussian tail value 0.5:
        # (1-p)^2 (-log p) at the peak, (1-y)^4 p^2 (-log(1-p)) elsewhere; one positive
        (
            [[1.0, 0.5], [0.0, 0.0]],
            (0.25 * ln2 + 0.5**4 * 0.5625 * ln4 + 0.0625 * ln43 + 0.5625 * ln4),
        ),
        # a second peak at p = 3/4: (1/4)^2 ln 4/3 replaces its negative term; two positives
        (
            [[1.0, 0.5], [0.0, 1.0]],
            (0.25 * ln2 + 0.5**4 * 0.5625 * ln4 + 0.0625 * ln43 + 0.0625 * ln43) / 2,
        ),
        # no peak: every cell negative, normalised by 1
        (
            [[0.0, 0.5], [0.0, 0.0]],
            (0.25 * ln2 + 0.5**4 * 0.5625 * ln4 + 0.0625 * ln43 + 0.5625 * ln4),
        ),
    ]
    for target, expected in cases:
        loss = focal_loss(logits, torch.tensor([[target]]))
        torch.testing.assert_close(loss, torch.tensor(expected, dtype=torch.float32))


def test_focal_loss_is_finite_for_saturated_logits() -> None:
    logits = torch.tensor([[[[80.0, -80.0], [-80.0, 80.0]]]], requires_grad=True)
    target = torch.tensor([[[[0.0, 1.0], [0.0, 0.0]]]])  # both saturated ones are wrong
    loss = focal_loss(logits, target)
    loss.backward()
    assert torch.isfinite(loss) and loss > 100  # ~ -log(sigmoid(-80)) = 80 per wrong cell
    assert torch.isfinite(logits.grad).all()


def test_regression_loss_averages_l1_over_the_masked_objects() -> None:
    pred = torch.zeros(2, 2, 3, 3)
    pred[0, :, 1, 2] = torch.tensor([1.0, 2.0])  # cell 5 of map 0
    pred[1, :, 0, 0] = torch.tensor([-1.0, 4.0])  # cell 0 of map 1
    indices = torch.tensor([[5, 0], [0, 8]])
    mask = torch.tensor([[True, False], [True, False]])
    target = torch.tensor([[[0.0, 0.0], [9.0, 9.0]], [[0.0, 1.0], [9.0, 9.0]]])
    # |1|+|2| + |-1|+|3| over 2 objects x 2 channels; the unmasked 9s do not count
    torch.testing.assert_close(regression_loss(pred, indices, mask, target), torch.tensor(7 / 4))


def _maps_from_targets(targets: dict[str, np.ndarray], logit: float) -> DetectionMaps:
    """The ideal prediction of one map: ±logit on the heatmap, the targets at the centres."""
    heatmap = torch.from_numpy(targets["heatmap"])[None]
    maps = {"heatmap": torch.where(heatmap == 1, logit, -logit)}
    s = GRID.size
    for key in ("offset", "log_size", "z", "rot"):
        flat = np.zeros((targets[key].shape[1], s * s), np.float32)
        flat[:, targets["indices"][targets["mask"]]] = targets[key][targets["mask"]].T
        maps[key] = torch.from_numpy(flat.reshape(1, -1, s, s))
    return DetectionMaps(**maps)


def _targets(boxes: np.ndarray, classes: np.ndarray) -> dict[str, np.ndarray]:
    return build_targets(boxes, classes, GRID, TargetConfig(num_classes=2, max_objects=8))


def test_perfect_prediction_beats_a_perturbed_one() -> None:
    boxes = np.array([[3.0, -2.0, 0.8, 1.8, 4.5, 1.5, 0.3], [-4.0, 5.0, 1.2, 2.5, 8.0, 3.0, -2.0]])
    targets = _targets(boxes, np.array([0, 1]))
    batch = {key: torch.from_numpy(value)[None] for key, value in targets.items()}
    loss = DetectionLoss()
    perfect = loss(_maps_from_targets(targets, logit=12.0), batch)
    for name in ("offset", "size", "z", "rot"):
        assert getattr(perfect, name).item() == 0.0
    assert perfect.heatmap.item() < 1e-3

    generator = torch.Generator().manual_seed(0)
    noisy = DetectionMaps(
        *(
            t + 0.3 * torch.randn(t.shape, generator=generator)
            for t in _maps_from_targets(targets, 12)
        )
    )
    perturbed = loss(noisy, batch)
    for name in ("heatmap", "offset", "size", "z", "rot"):
        assert getattr(perturbed, name) > getattr(perfect, name)
    assert perturbed.total > perfect.total
    weighted = DetectionLoss(heatmap=2.0, offset=0.0, size=0.5, z=1.0, rot=3.0)(noisy, batch)
    torch.testing.assert_close(
        weighted.total,
        2 * perturbed.heatmap + 0.5 * perturbed.size + perturbed.z + 3 * perturbed.rot,
    )


def test_empty_ground_truth_gives_zero_regression_loss_and_finite_gradients() -> None:
    head = CenterNetHead(in_channels=4, num_classes=2, head_channels=8)
    features = torch.randn(3, 4, GRID.size, GRID.size, generator=torch.Generator().manual_seed(1))
    empty = _targets(np.zeros((0, 7)), np.zeros(0, np.int64))
    batch = {key: torch.from_numpy(np.stack([value] * 3)) for key, value in empty.items()}
    parts = DetectionLoss()(head(features), batch)
    for name in ("offset", "size", "z", "rot"):
        assert getattr(parts, name).item() == 0.0
    assert parts.heatmap > 0  # the background still teaches the heatmap
    parts.total.backward()
    for name, param in head.named_parameters():
        assert param.grad is not None and torch.isfinite(param.grad).all(), name
        if name.startswith("regression."):
            assert param.grad.abs().max() == 0.0, name


def test_targets_with_agent_dimensions_flatten_to_the_maps() -> None:
    box = np.array([[1.0, 1.0, 0.5, 2.0, 4.0, 1.5, 0.0]])
    per_agent = [_targets(box, np.array([0])), _targets(np.zeros((0, 7)), np.zeros(0, np.int64))]
    # collated: [B=1, A=2, ...]; the maps are [B*A, ...]
    collated = {
        k: torch.from_numpy(np.stack([t[k] for t in per_agent]))[None] for k in per_agent[0]
    }
    maps = DetectionMaps(
        *(torch.cat(m) for m in zip(*(_maps_from_targets(t, 5.0) for t in per_agent), strict=True))
    )
    parts = DetectionLoss()(maps, collated)
    assert parts.offset.item() == 0.0 and parts.size.item() == 0.0


def test_malformed_inputs_raise_value_errors() -> None:
    with pytest.raises(ValueError, match="target_heatmap"):
        focal_loss(torch.zeros(1, 2, 4, 4), torch.zeros(1, 3, 4, 4))
    with pytest.raises(ValueError, match="pred_logits"):
        focal_loss(torch.zeros(2, 4, 4), torch.zeros(2, 4, 4))
    pred, idx, mask = (
        torch.zeros(2, 3, 4, 4),
        torch.zeros(2, 5, dtype=torch.int64),
        torch.ones(2, 5),
    )
    with pytest.raises(ValueError, match="target"):
        regression_loss(pred, idx, mask, torch.zeros(2, 5, 2))
    with pytest.raises(ValueError, match="indices"):
        regression_loss(pred, torch.zeros(3, 5, dtype=torch.int64), mask, torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="indices"):
        regression_loss(pred, idx.float(), mask, torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="mask"):
        regression_loss(pred, idx, torch.ones(2, 4), torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="pred_map"):
        regression_loss(torch.zeros(3, 4, 4), idx, mask, torch.zeros(2, 5, 3))

    targets = _targets(np.zeros((0, 7)), np.zeros(0, np.int64))
    batch = {key: torch.from_numpy(value)[None] for key, value in targets.items()}
    maps = _maps_from_targets(targets, 1.0)
    with pytest.raises(ValueError, match="rot"):
        DetectionLoss()(maps, {k: v for k, v in batch.items() if k != "rot"})
    with pytest.raises(ValueError, match="heatmap"):
        DetectionLoss()(maps, {**batch, "heatmap": torch.cat([batch["heatmap"]] * 2)})
    with pytest.raises(ValueError, match="weight size"):
        DetectionLoss(size=-1.0)
