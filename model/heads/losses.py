"""The CenterNet detection loss: penalty-reduced focal loss on the heatmap plus L1 on the box
regression at the objects' centre cells. Where2comm sums it over agents and rounds
(``model.training.objective.TrainingObjective.sample_loss``).

Losses are computed in float32 whatever the maps' dtype (bf16 under autocast).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F
from torch import nn

from model.heads.decoder import REGRESSION_CHANNELS, DetectionMaps

#: Target keys (:func:`devkit.targets.build_targets`, batched) the loss reads.
TARGET_KEYS = ("heatmap", "indices", "mask", *REGRESSION_CHANNELS)


def focal_loss(
    pred_logits: torch.Tensor, target_heatmap: torch.Tensor, alpha: float = 2.0, beta: float = 4.0
) -> torch.Tensor:
    """CenterNet's penalty-reduced pixel-wise focal loss, from logits.

    ``-1/max(1, P) · Σ [ (1-p)^α log p  at peaks (target == 1);  (1-y)^β p^α log(1-p)  elsewhere ]``
    with P the number of peaks in the batch; ``log p`` and ``log(1-p)`` come from ``logsigmoid``
    so that saturated logits stay finite.

    :param pred_logits: <float: N, C, S, S>.
    :param target_heatmap: <float: N, C, S, S> Gaussian-splatted targets in [0, 1], peaks exactly 1.
    :return: scalar loss.
    """
    if pred_logits.dim() != 4 or pred_logits.shape != target_heatmap.shape:
        raise ValueError(
            "pred_logits and target_heatmap must both be [N, C, S, S], got "
            f"{tuple(pred_logits.shape)} and {tuple(target_heatmap.shape)}"
        )
    logits, target = pred_logits.float(), target_heatmap.float()
    prob = logits.sigmoid()
    positive = target == 1.0
    pos_term = (1.0 - prob).pow(alpha) * F.logsigmoid(logits)  # [N, C, S, S]
    neg_term = (1.0 - target).pow(beta) * prob.pow(alpha) * F.logsigmoid(-logits)
    total = torch.where(positive, pos_term, neg_term).sum()
    return -total / positive.sum().clamp(min=1)


def regression_loss(
    pred_map: torch.Tensor, indices: torch.Tensor, mask: torch.Tensor, target: torch.Tensor
) -> torch.Tensor:
    """Mean L1 error of a regression map at the objects' centre cells.

    The mean runs over the masked objects and the map's channels; no object gives exactly 0 (with
    zero, finite gradients).

    :param pred_map: <float: N, Ch, S, S>.
    :param indices: <int64: N, K> flat cell index ``row · S + col`` of each slot (in [0, S²)).
    :param mask: <bool: N, K> which slots hold an object.
    :param target: <float: N, K, Ch>.
    :return: scalar loss.
    """
    if pred_map.dim() != 4:
        raise ValueError(f"pred_map must be [N, Ch, S, S], got {tuple(pred_map.shape)}")
    n, channels = pred_map.shape[:2]
    if indices.dim() != 2 or indices.shape[0] != n:
        raise ValueError(f"indices must be [{n}, K], got {tuple(indices.shape)}")
    if indices.is_floating_point() or indices.is_complex():
        raise ValueError(f"indices must be integers, got {indices.dtype}")
    if mask.shape != indices.shape:
        raise ValueError(f"mask must be {tuple(indices.shape)}, got {tuple(mask.shape)}")
    if tuple(target.shape) != (*indices.shape, channels):
        raise ValueError(f"target must be {(*indices.shape, channels)}, got {tuple(target.shape)}")
    flat = pred_map.float().reshape(n, channels, -1)  # [N, Ch, S*S]
    gathered = flat.gather(2, indices.long()[:, None, :].expand(-1, channels, -1))  # [N, Ch, K]
    error = (gathered.transpose(1, 2) - target.float()).abs()  # [N, K, Ch]
    valid = mask.bool()[..., None]  # [N, K, 1]
    total = torch.where(valid, error, torch.zeros_like(error)).sum()
    return total / (valid.sum() * channels).clamp(min=1)


@dataclass
class LossParts:
    """The detection loss and its unweighted parts (scalar tensors); ``total`` is weighted."""

    total: torch.Tensor
    heatmap: torch.Tensor
    offset: torch.Tensor
    size: torch.Tensor
    z: torch.Tensor
    rot: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        """``{name: value}`` for logging (one device sync per part)."""
        return {f.name: float(getattr(self, f.name).detach()) for f in fields(self)}


class DetectionLoss(nn.Module):
    """Focal + L1 CenterNet loss of :class:`~model.heads.decoder.DetectionMaps` against the dataset's
    targets.

    The weights multiply the parts in ``total``: ``heatmap`` the focal loss, ``offset``, ``size``
    (log w, l, h), ``z`` and ``rot`` (cos, sin) the L1 terms.
    """

    def __init__(
        self,
        *,
        heatmap: float = 1.0,
        offset: float = 1.0,
        size: float = 1.0,
        z: float = 1.0,
        rot: float = 1.0,
    ) -> None:
        super().__init__()
        self.weights = {"heatmap": heatmap, "offset": offset, "size": size, "z": z, "rot": rot}
        for name, weight in self.weights.items():
            if not weight >= 0.0:
                raise ValueError(f"loss weight {name} must be >= 0, got {weight}")

    def forward(self, maps: DetectionMaps, targets: Mapping[str, torch.Tensor]) -> LossParts:
        """Loss of maps <N, ·, S, S> against ``targets`` ('heatmap' <N, C, S, S>, 'offset'
        <N, K, 2>, 'log_size' <N, K, 3>, 'z' <N, K, 1>, 'rot' <N, K, 2>, 'indices' <N, K>,
        'mask' <N, K>). Targets may carry extra leading dimensions that flatten to N in row-major
        order (the collated dataset's <B, A, ...> for N = B·A maps)."""
        missing = [key for key in TARGET_KEYS if key not in targets]
        if missing:
            raise ValueError(f"targets lack the keys {missing}")
        flat = {key: self._flatten(key, targets[key], maps) for key in TARGET_KEYS}
        parts = {"heatmap": focal_loss(maps.heatmap, flat["heatmap"])}
        for name, key in [("offset", "offset"), ("size", "log_size"), ("z", "z"), ("rot", "rot")]:
            parts[name] = regression_loss(
                getattr(maps, key), flat["indices"], flat["mask"], flat[key]
            )
        total = sum(self.weights[name] * value for name, value in parts.items())
        return LossParts(total=total, **parts)

    @staticmethod
    def _flatten(key: str, tensor: torch.Tensor, maps: DetectionMaps) -> torch.Tensor:
        """``tensor`` with its leading dimensions merged to the maps' N."""
        trailing = {"heatmap": 3, "indices": 1, "mask": 1}.get(key, 2)
        if tensor.dim() < trailing + 1:
            raise ValueError(f"target {key!r} has too few dimensions: {tuple(tensor.shape)}")
        out = tensor.reshape(-1, *tensor.shape[tensor.dim() - trailing :])
        if out.shape[0] != maps.heatmap.shape[0]:
            raise ValueError(
                f"target {key!r} {tuple(tensor.shape)} holds {out.shape[0]} maps, "
                f"the predictions {maps.heatmap.shape[0]}"
            )
        return out
