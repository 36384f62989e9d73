"""What training and inference share at run time: the device, the dataset a run config reads,
and where each sample's BEV features F⁽⁰⁾ come from (a feature source).

A feature source is an option of the one trainer (``model.training.train``) and the one predictor
(``model.scoring.infer``), never a second loop:

- :class:`EncoderFeatures`: the detector's encoder runs on the images at every step (end to end;
  ``frozen=True`` keeps the encoder fixed, as with ``--frozen-encoder``);
- :class:`CachedFeatures`: a frozen encoder's F⁽⁰⁾ of every sample is computed once and the
  dataset yields them instead of images. Localisation noise perturbs only yaw and x, y, which
  cancel in an agent's own BEV frame (``model.encoding.encoder.project_cells``), and an agent's F⁽⁰⁾ does
  not depend on the other agents (the frozen encoder runs in eval mode), so one cache serves
  every noise level and agent order: items keep the dataset's own noise, order and targets.
  Early fusion's F⁽⁰⁾ does depend on them (every agent's images in each ego's grid): it
  refuses a cache.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

from coperception_uavs.core.errors import UserError
from devkit.torch_dataset import CollabDatasetConfig, CollabDetectionDataset, collate
from model.config import RunConfig, TrainConfig
from model.encoding.inputs import batch_inputs
from model.methods.detector import CollaborativeDetector
from model.methods.registry import spec_of

log = logging.getLogger(__name__)


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA when there is one), ``cpu`` or ``cuda``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is available")
    if name not in ("cpu", "cuda"):
        raise UserError(f"--device: expected auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def dataset_config(cfg: RunConfig) -> CollabDatasetConfig:
    """The dataset options a model needs: its image size, BEV grid and classes, and the
    training's agent sampling and localisation noise."""
    m, t = cfg.model, cfg.train
    return CollabDatasetConfig(
        image_size=m.encoder.image_size,
        grid_range_m=m.grid.range_m,
        grid_m_per_cell=m.grid.m_per_cell,
        grid_width_m=m.grid.width_m,
        classes=m.classes,
        max_agents=t.max_agents or None,
        shuffle_agents=t.shuffle_agents,
        loc_noise_std_m=t.loc_noise_std_m,
        loc_noise_std_deg=t.loc_noise_std_deg,
        seed=t.seed,
        min_seen_pixels=1 if t.seen_targets_only else 0,
        latency_choices_ms=tuple(t.latency_ms),
    )


# --------------------------------------------------------------------------- feature sources
Batch = dict[str, Any]


def blinded(features: Tensor, agent: int) -> Tensor:
    """F⁽⁰⁾ [A, D, S, S] with ``agent`` blind: its cameras dropped, its own features 0, so that
    whatever it detects as ego came through its neighbours' messages (the blind-ego mode)."""
    out = features.clone()
    out[agent] = 0.0
    return out


class FeatureSource:
    """Where F⁽⁰⁾ comes from; ``frozen``: the encoder is fixed (its weights never train).
    The base reads ``base``'s items as they are; subclasses say how F⁽⁰⁾ is made."""

    frozen: bool = False

    def dataset(
        self, base: CollabDetectionDataset, detector: CollaborativeDetector, device: torch.device
    ) -> Dataset:
        """The items to iterate for ``base`` (its own order, noise and targets)."""
        return base

    def features(
        self, detector: nn.Module, batch: Batch, index: int, device: torch.device
    ) -> Tensor:
        """F⁽⁰⁾ <A, D, S, S> of sample ``index`` of a collated batch, on ``device``."""
        raise NotImplementedError


class EncoderFeatures(FeatureSource):
    """F⁽⁰⁾ from the detector's encoder on the images, at every step."""

    def __init__(self, frozen: bool = False):
        self.frozen = frozen

    def features(
        self, detector: nn.Module, batch: Batch, index: int, device: torch.device
    ) -> Tensor:
        inputs = batch_inputs(batch)[index].to(device)
        if not self.frozen:
            return detector.encode(inputs)
        with torch.no_grad():
            return detector.encode(inputs)


class CachedFeatures(FeatureSource):
    """A frozen encoder's F⁽⁰⁾ of every sample, computed once (float32, on the CPU) and reused
    by every dataset and every detector that shares that encoder; a detector with other encoder
    weights makes the cache start again. ``workers`` decode the images while caching."""

    frozen = True

    def __init__(self, workers: int = 0, on_sample: Callable[[int, int], None] | None = None):
        self.workers = workers
        self.on_sample = on_sample
        self._store: dict[str, tuple[list[int], Tensor]] = {}  # token → (agent ids, F⁽⁰⁾)
        self._encoder: dict[str, Tensor] = {}

    def dataset(
        self, base: CollabDetectionDataset, detector: CollaborativeDetector, device: torch.device
    ) -> Dataset:
        if not spec_of(detector).shareable_features:
            raise UserError(
                f"{detector.cfg.method} lifts every agent's images into each ego's grid, so its features "
                "depend on the other agents and their poses and cannot be cached: train it end "
                "to end (without --cache-features)"
            )
        state = detector.encoder.state_dict()
        if self._encoder.keys() != state.keys() or not all(
            torch.equal(self._encoder[k], v.cpu()) for k, v in state.items()
        ):
            self._store.clear()
            self._encoder = {k: v.detach().cpu().clone() for k, v in state.items()}
        missing = [i for i, e in enumerate(base.entries) if e.sample_token not in self._store]
        if missing:
            self._fill(base, missing, detector, device)
        return _CachedDataset(base, self._store)

    def _fill(
        self,
        base: CollabDetectionDataset,
        indices: list[int],
        detector: CollaborativeDetector,
        device: torch.device,
    ) -> None:
        log.info("caching the frozen encoder's features of %d samples", len(indices))
        loader = DataLoader(
            _EveryAgent(base, indices), batch_size=1, collate_fn=collate, num_workers=self.workers
        )
        was_training = detector.encoder.training
        detector.encoder.eval()
        with torch.no_grad():
            for done, batch in enumerate(loader, start=1):
                features = detector.encode(batch_inputs(batch)[0].to(device))
                ids = batch["agent_ids"][0].tolist()
                self._store[batch["sample_token"][0]] = (ids, features.float().cpu())
                if self.on_sample is not None:
                    self.on_sample(done, len(indices))
        detector.encoder.train(was_training)

    def features(
        self, detector: nn.Module, batch: Batch, index: int, device: torch.device
    ) -> Tensor:
        return batch["features"][index].to(device)


class _EveryAgent(Dataset):
    """The samples ``indices`` of ``base`` with every agent (what the cache encodes)."""

    def __init__(self, base: CollabDetectionDataset, indices: list[int]):
        self.base, self.indices = base, indices

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.base.every_agent(self.indices[index])


class _CachedDataset(Dataset):
    """``base``'s items without images, with each agent's cached F⁽⁰⁾ as ``features``."""

    def __init__(self, base: CollabDetectionDataset, store: dict[str, tuple[list[int], Tensor]]):
        self.base = base
        self.store = {e.sample_token: store[e.sample_token] for e in base.entries}

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = self.base.without_images(index)
        ids, features = self.store[item["sample_token"]]
        rows = [ids.index(a) for a in item["agent_ids"].tolist()]
        return {**item, "features": features[rows]}


def feature_source(cfg: TrainConfig) -> FeatureSource:
    """The feature source a training config asks for (``frozen_encoder``, ``cache_features``)."""
    if cfg.cache_features:
        return CachedFeatures(cfg.workers)
    return EncoderFeatures(frozen=bool(cfg.frozen_encoder))
