"""Inference: per-ego detections for a split, from a checkpoint, under one communication setting.

Each ego detects in its own BEV frame. Localisation noise perturbs only the poses the model sees,
so it only corrupts the relative poses used to warp what neighbours send: an agent's own BEV
frame → body mapping does not depend on the error (its heading and position errors cancel), and
its detections are compared with the ground truth in its true BEV frame. Global boxes are
placed with the true pose, so that predictions.json reproduces the same AP.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from coperception_uavs.core.errors import UserError
from devkit.targets import Detections
from devkit.torch_dataset import CollabDetectionDataset, collate
from model.communication.messages import CommStats
from model.config import HeadConfig, RunConfig
from model.encoding.inputs import INPUT_KEYS, AgentInputs, CommPlan, batch_inputs
from model.heads.decoder import postprocess
from model.methods.detector import CollaborativeDetector
from model.methods.late_fusion import BoxMessage
from model.methods.registry import build_detector, plan_for_budget, spec_of
from model.runtime import checkpoint
from model.runtime.data import EncoderFeatures, FeatureSource, blinded, dataset_config


@dataclass(frozen=True)
class Setting:
    """One evaluation setting: total budget (fraction of cells), rounds, Gaussian filter on or
    off, the selection rule (``topk``, ``receiver_topk``, or ``threshold`` with its ``threshold``: see
    :func:`model.methods.registry.plan_for_budget`), localisation-noise std (metres on x and y;
    ``loc_noise_deg`` on yaw), and ``blind_ego``: each ego detects with its own cameras dropped
    (:func:`model.runtime.data.blinded`), so only what its neighbours sent can find a box.
    ``latency_ms``: every neighbour's message is made from its frame and pose Δ ms before the
    sample, while each ego and its GT stay at t (:func:`detect_stale`)."""

    budget: float = 1.0
    rounds: int = 1
    smoothing: bool = True
    loc_noise_m: float = 0.0
    loc_noise_deg: float = 0.0
    selection: str = "topk"
    threshold: float | None = None
    blind_ego: bool = False
    latency_ms: float = 0.0

    @property
    def slug(self) -> str:
        """A file-name-safe label, e.g. ``b0.01-r2-filter-topk-n0``."""
        rules = {"topk": "topk", "receiver_topk": "rtopk"}
        rule = rules.get(self.selection) or f"thr{self.threshold:g}"
        filter_ = "filter" if self.smoothing else "nofilter"
        blind = "-blind" if self.blind_ego else ""
        late = f"-l{self.latency_ms:g}" if self.latency_ms else ""
        slug = f"b{self.budget:g}-r{self.rounds}-{filter_}-{rule}-n{self.loc_noise_m:g}"
        return f"{slug}{blind}{late}"


@dataclass
class SamplePrediction:
    """Every ego's detections for one sample, with what evaluation needs beside them."""

    sample_token: str
    agent_ids: list[int]
    detections: list[Detections]  # per ego, boxes <n, 7> in its BEV frame
    gt_boxes: list[np.ndarray]  # per ego <g, 7> in its true BEV frame
    gt_classes: list[np.ndarray]
    gt_visibility: list[np.ndarray]  # per ego <int: g> nuScenes visibility tokens
    ego2global_true: np.ndarray  # <A, 4, 4>
    comm: list[CommStats | BoxMessage]
    gt_tokens: list[list[str]] = field(default_factory=list)  # per ego, annotation tokens


def load_detector(path: str | Path, device: torch.device) -> tuple[nn.Module, RunConfig]:
    """The detector of a checkpoint (file or run directory), in eval mode on ``device``."""
    ckpt = checkpoint.load(path)
    detector = build_detector(ckpt.config.model)
    try:
        detector.load_state_dict(ckpt.model)
    except RuntimeError as e:
        first = str(e).splitlines()[0]
        raise checkpoint.CheckpointError(f"{ckpt.path}: weights do not fit ({first})") from None
    return detector.to(device).eval(), ckpt.config


def predict(
    detector: nn.Module,
    cfg: RunConfig,
    data: str | Path,
    split: str | None,
    setting: Setting,
    *,
    device: torch.device,
    version: str | None = None,
    layout: str | None = None,
    workers: int = 0,
    features: FeatureSource | None = None,
    on_sample: Callable[[], None] | None = None,
) -> Iterator[SamplePrediction]:
    """Detections of every sample of ``split`` under ``setting`` (in dataset order); F⁽⁰⁾ from
    ``features`` (default: the detector's encoder on the images; always the encoder with a
    latency, whose stale frames no cache holds). With a latency, the samples without frames
    Δ before them are left out (:class:`CollabDetectionDataset`'s ``skipped_samples``)."""
    if setting.blind_ego and not spec_of(detector).shareable_features:
        raise UserError(
            f"--blind-ego: {detector.cfg.method} lifts every agent's images into each ego's "
            "map, so no ego can be blinded alone"
        )
    data_cfg = replace(
        dataset_config(cfg),
        shuffle_agents=False,
        max_agents=None,
        min_seen_pixels=0,  # every box is scored, seen by a camera or not
        loc_noise_std_m=setting.loc_noise_m,
        loc_noise_std_deg=setting.loc_noise_deg,
        latency_ms=setting.latency_ms,
        latency_choices_ms=(),  # a latency-robust run's training draws: its scoring has one Δ
    )
    stale = setting.latency_ms > 0
    source = features if features is not None and not stale else EncoderFeatures()
    dataset = CollabDetectionDataset(data, split, data_cfg, version=version, layout=layout)
    items = source.dataset(dataset, detector, device)
    loader = DataLoader(items, batch_size=1, collate_fn=collate, num_workers=workers)
    if spec_of(detector).budgeted:
        detector.smoothing.enabled = setting.smoothing  # weightless: one checkpoint serves both
    plan = plan_for_budget(
        detector, setting.budget, setting.rounds, setting.selection, setting.threshold
    )
    head = cfg.model.head
    with torch.inference_mode():
        for batch in loader:
            poses = batch["ego2global"][0].to(device)
            if stale:
                fresh, before = (i.to(device) for i in stale_inputs(batch))
                detections, comm = detect_stale(
                    detector, fresh, before, plan, head, setting.blind_ego
                )
            else:
                features = source.features(detector, batch, 0, device)
                detect_all = detect_blind if setting.blind_ego else detect
                detections, comm = detect_all(detector, features, poses, plan, head)
            yield SamplePrediction(
                sample_token=batch["sample_token"][0],
                agent_ids=batch["agent_ids"][0].tolist(),
                detections=[Detections(*(t.cpu() for t in d)) for d in detections],
                gt_boxes=[b.numpy() for b in batch["gt_boxes"][0]],
                gt_classes=[c.numpy() for c in batch["gt_classes"][0]],
                gt_visibility=[v.numpy() for v in batch["gt_visibility"][0]],
                ego2global_true=batch["ego2global_true"][0].double().numpy(),
                comm=comm,
                gt_tokens=batch["gt_tokens"][0],
            )
            if on_sample is not None:
                on_sample()


def detect(
    detector: CollaborativeDetector,
    features: torch.Tensor,
    ego2global: torch.Tensor,
    plan: CommPlan,
    head: HeadConfig,
    receivers: torch.Tensor | None = None,
) -> tuple[list[Detections], list[CommStats | BoxMessage]]:
    """Every ego's boxes for one sample from F⁽⁰⁾ [A, D, S, S], and what was sent: late fusion
    exchanges boxes after decoding; every other method decodes its final fused maps.
    ``receivers`` [R]: the boxes of those egos alone, in that order, each fused and decoded
    only for them (what was sent: on every edge)."""
    if spec_of(detector).fuses == "boxes":
        boxes, sent = detector.detect(features, ego2global, head)
        return (boxes if receivers is None else [boxes[i] for i in receivers.tolist()]), sent
    output = detector.collaborate(features, ego2global, plan, receivers)
    boxes = postprocess(
        output.final, detector.grid, head.max_detections, head.score_threshold, head.nms_iou
    )
    return boxes, output.comm


def _one_ego(
    detector: CollaborativeDetector,
    features: torch.Tensor,
    ego2global: torch.Tensor,
    plan: CommPlan,
    head: HeadConfig,
    agent: int,
) -> tuple[Detections, list[CommStats | BoxMessage]]:
    """Ego ``agent``'s boxes from a pass fused for it alone, and the messages it received."""
    ego = torch.tensor([agent], device=features.device)
    (boxes,), sent = detect(detector, features, ego2global, plan, head, ego)
    return boxes, [message for message in sent if message.receiver == agent]


def detect_blind(
    detector: CollaborativeDetector,
    features: torch.Tensor,
    ego2global: torch.Tensor,
    plan: CommPlan,
    head: HeadConfig,
) -> tuple[list[Detections], list[CommStats | BoxMessage]]:
    """:func:`detect` with each ego blind in turn: ego a's boxes from a pass in which its own
    F⁽⁰⁾ is 0 (fused and decoded for a alone), and the messages it received in that pass (so
    every edge counts once)."""
    detections: list[Detections] = []
    comm: list[CommStats | BoxMessage] = []
    for agent in range(len(features)):
        boxes, received = _one_ego(
            detector, blinded(features, agent), ego2global, plan, head, agent
        )
        detections.append(boxes)
        comm += received
    return detections, comm


def stale_inputs(batch: dict) -> tuple[AgentInputs, AgentInputs]:
    """The agents of the first sample of a collated batch at t and at t − Δ (``stale_images``
    and ``stale_ego2global``; the same cameras and calibration)."""
    (fresh,) = batch_inputs({k: batch[k][:1] for k in INPUT_KEYS})
    stale = replace(fresh, images=batch["stale_images"][0], ego2global=batch["stale_ego2global"][0])
    return fresh, stale


def detect_stale(
    detector: CollaborativeDetector,
    fresh: AgentInputs,
    stale: AgentInputs,
    plan: CommPlan,
    head: HeadConfig,
    blind_ego: bool = False,
) -> tuple[list[Detections], list[CommStats | BoxMessage]]:
    """Every ego's boxes when its neighbours' messages are Δ old: ego a's pass has its own
    images and pose at t (``fresh``) and every other agent's at t − Δ (``stale``): their
    features encoded from their earlier images, warped with their earlier poses (late fusion:
    their boxes detected then). Ego a's boxes, and the messages it received in that pass;
    ``blind_ego``: its own features 0 in its pass."""
    shareable = spec_of(detector).shareable_features
    if shareable:
        now, before = detector.encode(fresh), detector.encode(stale)
    detections: list[Detections] = []
    comm: list[CommStats | BoxMessage] = []
    for agent in range(fresh.num_agents):
        poses = stale.ego2global.clone()
        poses[agent] = fresh.ego2global[agent]
        if shareable:
            features = before.clone()
            features[agent] = now[agent]
        else:  # early fusion lifts every agent's images into the ego's grid: encode per ego
            images = stale.images.clone()
            images[agent] = fresh.images[agent]
            features = detector.encode(replace(fresh, images=images, ego2global=poses))
        if blind_ego:
            features = blinded(features, agent)
        boxes, received = _one_ego(detector, features, poses, plan, head, agent)
        detections.append(boxes)
        comm += received
    return detections, comm
