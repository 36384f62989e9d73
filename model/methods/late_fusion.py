"""Late fusion: agents exchange their detected boxes, merged by rotated NMS in the ego's frame.

Each agent detects alone with the shared encoder and head. The loss is on maps and late fusion
has no fused map, so it trains exactly as ``no_collab`` (its ``forward`` returns the
single-agent maps and no round). At inference (:meth:`LateFusion.detect`) every agent decodes
its boxes and sends each neighbour those whose centre lies in that neighbour's BEV square, placed
by the relative pose of the *noisy* poses (what every method is given); the receiver merges them
with its own by class-aware rotated NMS, its own boxes first, so that on equal scores its own box
is the one kept.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from coperception_uavs.core.geometry import Grid
from devkit.targets import Detections
from model.communication.messages import late_fusion_bytes, late_fusion_paper_bytes
from model.config import HeadConfig
from model.encoding.inputs import CommPlan
from model.encoding.warp import bev_relative_transforms
from model.heads.decoder import postprocess, rotated_nms
from model.methods.detector import CollaborativeDetector, CollabOutput


@dataclass(frozen=True)
class BoxMessage:
    """Late fusion's communication on one directed edge sender → receiver: ``num_boxes`` boxes,
    each its 7 parameters, score and class as float32: the honest bytes
    (:func:`model.communication.messages.late_fusion_bytes`); the paper's count the 7 parameters only
    (:func:`model.communication.messages.late_fusion_paper_bytes`)."""

    round: int
    sender: int
    receiver: int
    num_boxes: int

    @property
    def paper_bytes(self) -> int:
        return late_fusion_paper_bytes(self.num_boxes)

    @property
    def honest_bytes(self) -> int:
        return late_fusion_bytes(self.num_boxes)


def transform_boxes(boxes: Tensor, transform: Tensor) -> Tensor:
    """BEV boxes <n, 7> (x, y, z, w, l, h, yaw) of one BEV frame in another.

    ``transform`` <3, 3> is planar rigid, e.g. ``T[i, j]`` of
    :func:`model.encoding.warp.bev_relative_transforms` (agent j's frame → agent i's). Every BEV frame
    has its origin on the ground, so z and the sizes are kept; yaw turns by the frames' relative
    heading and is wrapped to [-pi, pi). Computed in float64, returned in ``boxes``' dtype.
    """
    t = transform.to(device=boxes.device, dtype=torch.float64)
    b = boxes.to(torch.float64)
    xy = b[:, :2] @ t[:2, :2].T + t[:2, 2]  # [n, 2]
    yaw = b[:, 6] + torch.atan2(t[1, 0], t[0, 0])
    yaw = torch.remainder(yaw + math.pi, 2 * math.pi) - math.pi
    return torch.cat([xy, b[:, 2:6], yaw[:, None]], dim=1).to(boxes.dtype)


def _subset(det: Detections, keep: Tensor) -> Detections:
    return Detections(det.boxes[keep], det.scores[keep], det.classes[keep])


def _concat(parts: Sequence[Detections], like: Detections) -> Detections:
    """One :class:`Detections` of ``parts`` in order (empty like ``like`` when none)."""
    if not parts:
        return _subset(like, torch.zeros(len(like.scores), dtype=torch.bool))
    return Detections(*(torch.cat(column) for column in zip(*parts, strict=True)))


def exchange_boxes(
    detections: Sequence[Detections], ego2global: Tensor, grid: Grid
) -> tuple[list[Detections], list[BoxMessage]]:
    """What every agent receives from the others.

    :param detections: each agent's own boxes in its BEV frame.
    :param ego2global: <A, 4, 4> the poses the model is given (noisy when noise is on).
    :param grid: every agent's BEV square.
    :return: per receiver i, the boxes of every other agent j (ascending j) whose centre lies in
        i's square, in i's frame; and one :class:`BoxMessage` per directed edge j → i (every
        ordered pair, empty messages included), sender-major.
    """
    transforms = bev_relative_transforms(ego2global)  # [A, A, 3, 3] j's frame → i's
    count = len(detections)
    received: list[list[Detections]] = [[] for _ in range(count)]
    stats = []
    for j, det in enumerate(detections):
        for i in range(count):
            if i == j:
                continue
            boxes = transform_boxes(det.boxes, transforms[i, j])
            centres = boxes[:, :2].detach().cpu().double().numpy()
            inside = torch.from_numpy(grid.contains(centres)).to(boxes.device)  # [n]
            received[i].append(Detections(boxes[inside], det.scores[inside], det.classes[inside]))
            stats.append(BoxMessage(0, j, i, int(inside.sum())))
    merged = [_concat(parts, detections[i]) for i, parts in enumerate(received)]
    return merged, stats


def merge_detections(own: Detections, received: Detections, nms_iou: float) -> Detections:
    """The ego's boxes and the received ones after class-aware rotated NMS (best score first);
    the ego's boxes come first, so they win ties."""
    both = _concat([own, received], own)
    return _subset(both, rotated_nms(both.boxes, both.scores, nms_iou, classes=both.classes))


class LateFusion(CollaborativeDetector):
    """The late-fusion baseline: the shared encoder and head, and a box exchange at inference.

    ``forward`` gives the single-agent maps only (training = no-collaboration training); use
    :meth:`detect` at inference, which returns the merged boxes per ego and the boxes sent.
    """

    def collaborate(
        self,
        features: Tensor,
        ego2global: Tensor,
        plan: CommPlan,
        receivers: Tensor | None = None,
    ) -> CollabOutput:
        """Each agent's own maps, no round (``plan`` is ignored)."""
        return CollabOutput(self.head, features, receivers=receivers)

    def fuse_detections(
        self, detections: Sequence[Detections], ego2global: Tensor, nms_iou: float
    ) -> tuple[list[Detections], list[BoxMessage]]:
        """Per ego, its own boxes merged with what the others send it (:func:`exchange_boxes`,
        :func:`merge_detections`), and the boxes sent on every directed edge."""
        received, comm = exchange_boxes(detections, ego2global, self.grid)
        merged = [
            merge_detections(o, r, nms_iou) for o, r in zip(detections, received, strict=True)
        ]
        return merged, comm

    def detect(
        self, features: Tensor, ego2global: Tensor, head: HeadConfig
    ) -> tuple[list[Detections], list[BoxMessage]]:
        """Late-fusion inference for one sample: every agent's boxes (:func:`postprocess` with
        ``head``), exchanged and merged per ego; and the boxes sent on every directed edge.
        Call it under ``torch.inference_mode()``."""
        own = postprocess(
            self.head(features),
            self.grid,
            head.max_detections,
            head.score_threshold,
            head.nms_iou,
        )
        return self.fuse_detections(own, ego2global, head.nms_iou)
