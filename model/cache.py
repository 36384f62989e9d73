"""Cached BEV features: train and evaluate only the collaboration on a frozen encoder.

The paper trains end to end (``model.train``, which stays the default path). On a 2-core CPU
the camera encoder is most of a step's cost, so the benchmark trains a single-agent detector
once, freezes its encoder, caches every sample's F⁽⁰⁾ (float16) and then trains each method's
collaboration module and head on the cache. Localisation noise perturbs only the poses the
model is given, and an agent's own features do not depend on its pose error (see
``model.infer``), so cached features serve every noise level.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from devkit.targets import Detections
from devkit.torch_dataset import CollabDetectionDataset, perturb_pose
from model.config import HeadConfig, RunConfig, TrainConfig
from model.detector import CollaborativeDetector
from model.infer import SamplePrediction, Setting, detect
from model.inputs import TARGET_KEYS, AgentInputs
from model.methods import plan_for_budget
from model.train import TrainingObjective, curriculum, dataset_config, lr_factor


@dataclass
class CachedSample:
    """One sample's frozen-encoder features and everything training and scoring need."""

    sample_token: str
    agent_ids: list[int]
    features: torch.Tensor  # <float16: A, D, S, S> F⁽⁰⁾
    ego2global: torch.Tensor  # <float64: A, 4, 4> true body poses
    targets: dict[str, torch.Tensor]  # every agent as ego (model.inputs.TARGET_KEYS)
    gt_boxes: list[np.ndarray]
    gt_classes: list[np.ndarray]
    gt_visibility: list[np.ndarray]
    gt_tokens: list[list[str]]


def cache_features(
    detector: CollaborativeDetector,
    cfg: RunConfig,
    data: str | Path,
    split: str | None,
    *,
    version: str | None = None,
    on_sample: Callable[[int, int], None] | None = None,
) -> list[CachedSample]:
    """F⁽⁰⁾ of every sample of ``split`` (agents in dataset order, no noise)."""
    data_cfg = replace(dataset_config(cfg), shuffle_agents=False, max_agents=None,
                       loc_noise_std_m=0.0, loc_noise_std_deg=0.0)  # fmt: skip
    dataset = CollabDetectionDataset(data, split, data_cfg, version=version)
    detector.eval()
    device = next(detector.parameters()).device
    out = []
    with torch.no_grad():  # not inference_mode: the cached targets are used in training
        for index in range(len(dataset)):
            item = dataset[index]
            inputs = AgentInputs(item["images"], item["intrinsics"], item["cam2ego"],
                                 item["ego2global_true"]).to(device)  # fmt: skip
            out.append(
                CachedSample(
                    sample_token=item["sample_token"],
                    agent_ids=item["agent_ids"].tolist(),
                    features=detector.encode(inputs).to("cpu", torch.float16),
                    ego2global=item["ego2global_true"].double(),
                    targets={k: item[k] for k in TARGET_KEYS},
                    gt_boxes=[b.numpy() for b in item["gt_boxes"]],
                    gt_classes=[c.numpy() for c in item["gt_classes"]],
                    gt_visibility=[v.numpy() for v in item["gt_visibility"]],
                    gt_tokens=item["gt_tokens"],
                )
            )
            if on_sample is not None:
                on_sample(index + 1, len(dataset))
    return out


def noisy_poses(poses: torch.Tensor, std_m: float, std_deg: float, seed: int) -> torch.Tensor:
    """Poses <A, 4, 4> with Gaussian x, y (metres) and yaw (degrees) errors from ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 31337]))
    noise = rng.normal(size=(len(poses), 3)) * np.array([std_m, std_m, np.radians(std_deg)])
    moved = [perturb_pose(p, *d) for p, d in zip(poses.numpy(), noise, strict=True)]
    return torch.from_numpy(np.array(moved))


def train_collaboration(
    detector: CollaborativeDetector,
    samples: Sequence[CachedSample],
    cfg: TrainConfig,
    *,
    on_step: Callable[[int, float], None] | None = None,
) -> list[float]:
    """Train everything but the (frozen) encoder on cached features; the losses per step.

    The same objective, curriculum, AdamW and warm-up + cosine schedule as ``model.train``;
    samples are drawn in a permutation per epoch seeded by (seed, epoch).
    """
    for p in detector.encoder.parameters():
        p.requires_grad_(False)
    params = [p for p in detector.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg))
    objective = TrainingObjective(detector, cfg.single_loss_weight)
    detector.train()
    detector.encoder.eval()
    device = next(detector.parameters()).device
    losses: list[float] = []
    order: list[int] = []
    for step in range(cfg.steps):
        if not order:
            epoch = step // max(1, len(samples))
            rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 7919, epoch]))
            order = rng.permutation(len(samples)).tolist()
        sample = samples[order.pop()]
        rounds, budget = curriculum(step, cfg)
        plan = plan_for_budget(detector, budget, rounds)
        poses = noisy_poses(sample.ego2global, cfg.loc_noise_std_m, cfg.loc_noise_std_deg, step)
        output = detector.collaborate(
            sample.features.to(device, torch.float32), poses.to(device, torch.float32), plan
        )
        targets = {k: v.to(device) for k, v in sample.targets.items()}
        loss, _ = objective.sample_loss(output, targets)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss at step {step + 1}")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        optimizer.step()
        scheduler.step()
        losses.append(float(loss.detach()))
        if on_step is not None:
            on_step(step + 1, losses[-1])
    detector.eval()
    return losses


def predict_cached(
    detector: CollaborativeDetector,
    head: HeadConfig,
    samples: Sequence[CachedSample],
    setting: Setting,
    noise_seed: int = 0,
) -> Iterator[SamplePrediction]:
    """:func:`model.infer.predict` on cached features (the same decoding and accounting)."""
    device = next(detector.parameters()).device
    if hasattr(detector, "smoothing"):
        detector.smoothing.enabled = setting.smoothing
    plan = plan_for_budget(detector, setting.budget, setting.rounds)
    detector.eval()
    with torch.inference_mode():
        for index, sample in enumerate(samples):
            poses = noisy_poses(
                sample.ego2global, setting.loc_noise_m, setting.loc_noise_deg, noise_seed + index
            )
            detections, comm = detect(
                detector, sample.features.to(device, torch.float32),
                poses.to(device, torch.float32), plan, head,
            )  # fmt: skip
            yield SamplePrediction(
                sample_token=sample.sample_token,
                agent_ids=sample.agent_ids,
                detections=[Detections(*(t.cpu() for t in d)) for d in detections],
                gt_boxes=sample.gt_boxes,
                gt_classes=sample.gt_classes,
                gt_visibility=sample.gt_visibility,
                ego2global_true=sample.ego2global.numpy(),
                comm=comm,
                gt_tokens=sample.gt_tokens,
            )


def transfer_backbone(detector: CollaborativeDetector, state: dict[str, Any]) -> None:
    """Copy the encoder and head weights of a trained detector's ``state`` into ``detector``."""
    shared = {k: v for k, v in state.items() if k.startswith(("encoder.", "head."))}
    missing = [k for k in detector.state_dict() if k.startswith(("encoder.", "head."))
               and k not in shared]  # fmt: skip
    if missing:
        raise KeyError(f"backbone state lacks {missing[:3]}")
    detector.load_state_dict(shared, strict=False)
