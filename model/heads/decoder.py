"""The detection decoder: a CenterNet head on the (fused) BEV features, rotated-box NMS, and the
post-processing that turns the head's maps into boxes in the ego's BEV frame.

The class branch doubles as Where2comm's spatial-confidence generator
(:meth:`CenterNetHead.class_logits`, shared parameters as in the paper). Decoding proper (peaks →
boxes) lives beside the target encoding in :mod:`devkit.targets`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from coperception_uavs.core import geometry
from devkit.evaluate import bev_iou
from devkit.targets import Detections, decode_detections


class DetectionMaps(NamedTuple):
    """The head's dense outputs over an S × S BEV grid (same conventions as
    :func:`devkit.targets.build_targets`)."""

    heatmap: torch.Tensor  # [N, C, S, S] class logits (before the sigmoid)
    offset: torch.Tensor  # [N, 2, S, S] (row, col) offset of the centre inside its cell
    log_size: torch.Tensor  # [N, 3, S, S] log (w, l, h)
    z: torch.Tensor  # [N, 1, S, S] centre height in the BEV frame
    rot: torch.Tensor  # [N, 2, S, S] (cos, sin) of the yaw


#: Output channels of each regression branch, by :class:`DetectionMaps` field.
REGRESSION_CHANNELS = {"offset": 2, "log_size": 3, "z": 1, "rot": 2}


def _branch(in_channels: int, head_channels: int, out_channels: int) -> nn.Sequential:
    """3x3 conv + ReLU + 1x1 conv."""
    return nn.Sequential(
        nn.Conv2d(in_channels, head_channels, 3, padding=1),
        nn.ReLU(inplace=True),
        nn.Conv2d(head_channels, out_channels, 1),
    )


class CenterNetHead(nn.Module):
    """Per-cell class heatmap and box regression, one small branch per output.

    :param in_channels: D, channels of the BEV features.
    :param num_classes: C, heatmap channels.
    :param head_channels: hidden channels of every branch.
    :param prior_prob: initial foreground probability of the heatmap (its bias is
        ``-log((1 - p) / p)``, CenterNet/RetinaNet's prior), so early training is not swamped by
        the background.
    """

    def __init__(
        self, in_channels: int, num_classes: int, head_channels: int = 64, prior_prob: float = 0.01
    ) -> None:
        super().__init__()
        if min(in_channels, num_classes, head_channels) < 1:
            raise ValueError(
                "in_channels, num_classes and head_channels must be >= 1, got "
                f"{in_channels}, {num_classes}, {head_channels}"
            )
        if not 0.0 < prior_prob < 1.0:
            raise ValueError(f"prior_prob must be in (0, 1), got {prior_prob}")
        self.in_channels = in_channels
        self.num_classes = num_classes
        self.heatmap = _branch(in_channels, head_channels, num_classes)
        nn.init.constant_(self.heatmap[-1].bias, -math.log((1.0 - prior_prob) / prior_prob))
        self.regression = nn.ModuleDict(
            {
                name: _branch(in_channels, head_channels, channels)
                for name, channels in REGRESSION_CHANNELS.items()
            }
        )

    def _check(self, features: torch.Tensor) -> None:
        if features.dim() != 4 or features.shape[1] != self.in_channels:
            raise ValueError(
                f"features must be [N, {self.in_channels}, S, S], got {tuple(features.shape)}"
            )

    def class_logits(self, features: torch.Tensor) -> torch.Tensor:
        """The class branch alone: logits <N, C, S, S> of features <N, D, S, S>."""
        self._check(features)
        return self.heatmap(features)

    def regression_maps(self, features: torch.Tensor) -> dict[str, torch.Tensor]:
        """The regression branches alone: :class:`DetectionMaps`' other fields, by name."""
        self._check(features)
        return {name: branch(features) for name, branch in self.regression.items()}

    def forward(self, features: torch.Tensor) -> DetectionMaps:
        """All maps of features <N, D, S, S>."""
        return DetectionMaps(self.class_logits(features), **self.regression_maps(features))


def rotated_nms(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    iou_threshold: float,
    classes: torch.Tensor | None = None,
) -> torch.Tensor:
    """Greedy non-maximum suppression of rotated BEV boxes.

    A box is kept unless a kept box of higher score overlaps it with BEV IoU > ``iou_threshold``
    (:func:`devkit.evaluate.bev_iou`, exact). With ``classes`` given, only boxes of the same class
    suppress each other. Exact greedy NMS is the unique fixed point of "kept = not overlapped by
    any kept higher-scored box"; it is found by iterating that rule on the whole IoU matrix, at
    most n times (as many as the longest chain of suppressions, usually a few).

    :param boxes: <float: n, 7> (x, y, z, w, l, h, yaw).
    :param scores: <float: n>.
    :param classes: optional <int: n>.
    :return: <int64: k> indices of the kept boxes, by descending score (ties: lower index first).
    """
    if boxes.dim() != 2 or boxes.shape[1] != 7:
        raise ValueError(f"boxes must be [n, 7], got {tuple(boxes.shape)}")
    if tuple(scores.shape) != (len(boxes),):
        raise ValueError(f"scores must be [{len(boxes)}], got {tuple(scores.shape)}")
    if classes is not None and tuple(classes.shape) != (len(boxes),):
        raise ValueError(f"classes must be [{len(boxes)}], got {tuple(classes.shape)}")
    order = torch.argsort(scores.detach(), descending=True, stable=True)  # [n]
    ranked = boxes.detach()[order].double().cpu().numpy()
    iou = torch.from_numpy(bev_iou(ranked, ranked)).to(boxes.device)  # [n, n]
    # suppresses[j, i]: box j (ranked higher, j < i) would suppress box i if j is kept
    suppresses = torch.triu(iou > iou_threshold, diagonal=1)
    if classes is not None:
        ranked_classes = classes[order]
        suppresses &= ranked_classes[:, None] == ranked_classes[None, :]
    keep = torch.ones(len(order), dtype=torch.bool, device=boxes.device)
    for _ in range(len(order)):
        updated = ~(suppresses & keep[:, None]).any(dim=0)
        if torch.equal(updated, keep):
            break
        keep = updated
    return order[keep]


def postprocess(
    maps: DetectionMaps,
    grid: geometry.Grid,
    max_detections: int,
    score_threshold: float,
    nms_iou: float | None,
    class_agnostic: bool = False,
) -> list[Detections]:
    """Boxes per map in the BEV frame: sigmoid, peak decoding
    (:func:`devkit.targets.decode_detections`), then rotated NMS.

    ``max_detections``, ``score_threshold`` and ``nms_iou`` come from ``model.head``
    (:class:`model.config.HeadConfig`, their one default). NMS is class-aware by default (boxes
    of different classes never suppress each other); the evaluation is class-agnostic
    (:func:`devkit.evaluate.evaluate_frames`), so a car box and a truck box on one vehicle count
    one true and one false positive there: ``class_agnostic=True`` lets any two boxes compete.
    ``nms_iou=None`` skips NMS (the max-pool peak extraction alone, plain CenterNet).
    """
    probs = maps.heatmap.detach().float().sigmoid()  # [N, C, S, S]
    decoded = decode_detections(
        probs, maps.offset, maps.log_size, maps.z, maps.rot, grid, max_detections, score_threshold
    )
    if nms_iou is None:
        return decoded
    out = []
    for det in decoded:
        keep = rotated_nms(
            det.boxes, det.scores, nms_iou, classes=None if class_agnostic else det.classes
        )
        out.append(Detections(det.boxes[keep], det.scores[keep], det.classes[keep]))
    return out
