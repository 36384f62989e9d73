"""PyTorch dataset of collaborative detection samples with CenterNet-style BEV targets.

One item per sample: every agent's camera images, calibration and pose, plus, per agent as ego,
CenterNet targets in that agent's BEV grid. The BEV frame is the UAV's gravity-aligned yaw frame
with its origin on z = 0 below the UAV, the convention of the dataset's BEV maps: cell (r, c) has
its centre at ``x = R/2 − (r + 0.5)·res`` (row 0 = forward edge) and ``y = R/2 − (c + 0.5)·res``
(column 0 = left edge).

The constructor reads the tables once (through :class:`devkit.dataset.CoUAVs`) into a light index
of plain numpy arrays and file paths, so the dataset pickles cheaply into DataLoader workers and
``__getitem__`` only decodes images and rasterises targets.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.errors import ConfigError, DatasetError
from devkit.dataset import CoUAVs
from devkit.images import read_image
from devkit.index import GENERATION_FILE
from devkit.targets import TargetConfig, boxes_to_bev, build_targets

log = logging.getLogger(__name__)

#: cv2 decoding flags that shrink a JPEG by 2, 4 or 8 while decoding (DCT scaling).
_REDUCED_FLAGS = {
    8: cv2.IMREAD_REDUCED_COLOR_8,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    2: cv2.IMREAD_REDUCED_COLOR_2,
}
#: Item keys that :func:`collate` turns into lists; every other key is a tensor it stacks.
LISTED_KEYS = ("gt_boxes", "gt_classes", "gt_visibility", "gt_tokens", "sample_token")


# --------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class CollabDatasetConfig:
    """Options of :class:`CollabDetectionDataset`.

    ``image_size`` is ``(H, W)``; ``None`` = half the native resolution (floored).
    Localisation noise (std in metres on x, y and degrees on yaw) perturbs only the poses fed
    to the model (``ego2global``), never the targets. ``min_visibility`` is the lowest nuScenes
    visibility token kept (``"1"`` keeps every annotation). ``min_seen_pixels`` ≥ 1 keeps only
    the boxes that some camera of the item's agents (after ``max_agents``) shows with at least
    that many visible pixels (0 keeps every box: a box no camera of those agents sees cannot be
    detected, and training on it teaches hallucination). The Gaussian radius of a box is
    CenterNet's ``gaussian_radius`` of its footprint in cells, at least ``gaussian_min_radius``.
    ``latency_ms`` > 0 adds each agent as it was Δ ms earlier (:meth:`CoUAVs.agent_before`:
    its frames and pose at t − Δ) beside it as it is at t, for the neighbours' stale messages;
    samples without a frame at t − Δ (a flight's first keyframes) are skipped, and counted.
    ``latency_choices_ms`` (for latency-robust training; not with ``latency_ms``) gives each
    agent as it was Δ_j earlier instead, Δ_j drawn per agent and item (seeded by the item)
    from these (0: its frame at t), ``stale_latency_ms`` saying which; the samples without a
    frame at every Δ are skipped.
    """

    image_size: tuple[int, int] | None = None
    grid_range_m: float = schema.DETECTION_GRID_RANGE_M  # the model's default grid
    grid_m_per_cell: float = schema.DETECTION_GRID_M_PER_CELL
    grid_width_m: float = schema.DETECTION_GRID_WIDTH_M  # lateral extent; 0 = grid_range_m
    classes: tuple[str, ...] = schema.DETECTION_CLASSES
    max_objects: int = 128
    max_agents: int | None = None
    shuffle_agents: bool = False
    loc_noise_std_m: float = 0.0
    loc_noise_std_deg: float = 0.0
    seed: int = 0
    min_visibility: str = "1"
    min_seen_pixels: int = 0
    gaussian_min_overlap: float = 0.7
    gaussian_min_radius: int = 2
    latency_ms: float = 0.0
    latency_choices_ms: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        checks = {
            "image_size": self.image_size is None
            or (len(self.image_size) == 2 and min(self.image_size) > 0),
            "grid_range_m": self.grid_range_m > 0,
            "grid_m_per_cell": 0
            < self.grid_m_per_cell
            <= min(self.grid_range_m, self.grid_width_m or self.grid_range_m),
            "grid_width_m": self.grid_width_m >= 0,
            "classes": len(self.classes) > 0 and len(set(self.classes)) == len(self.classes),
            "max_objects": self.max_objects > 0,
            "max_agents": self.max_agents is None or self.max_agents > 0,
            "loc_noise_std_m": self.loc_noise_std_m >= 0,
            "loc_noise_std_deg": self.loc_noise_std_deg >= 0,
            "min_visibility": self.min_visibility in schema.VISIBILITY_BINS,
            "min_seen_pixels": self.min_seen_pixels >= 0,
            "gaussian_min_overlap": 0 < self.gaussian_min_overlap < 1,
            "gaussian_min_radius": self.gaussian_min_radius >= 0,
            "latency_ms": self.latency_ms >= 0,
            "latency_choices_ms": all(d >= 0 for d in self.latency_choices_ms)
            and not (self.latency_choices_ms and self.latency_ms > 0),
        }
        for key, ok in checks.items():
            if not ok:
                raise ConfigError(key, f"invalid value {getattr(self, key)!r}")


# --------------------------------------------------------------------------- localisation noise
def perturb_pose(ego_to_global: np.ndarray, dx: float, dy: float, dyaw: float) -> np.ndarray:
    """A body pose moved by (dx, dy) metres in global x, y and turned by ``dyaw`` rad about z."""
    out = np.array(ego_to_global, dtype=np.float64)
    out[:3, :3] = geometry.rot_z(dyaw) @ out[:3, :3]
    out[:2, 3] += (dx, dy)
    return out


# --------------------------------------------------------------------------- index
@dataclass(frozen=True, eq=False)
class SampleEntry:
    """What ``__getitem__`` needs of one sample, as plain arrays (A agents, V cameras, n boxes)."""

    sample_token: str
    agent_ids: np.ndarray  # <int64: A>
    image_paths: tuple[tuple[str, ...], ...]  # [A][V]
    intrinsics: np.ndarray  # <float64: A, V, 3, 3> at native resolution
    cam2ego: np.ndarray  # <float64: A, V, 4, 4>
    ego2global: np.ndarray  # <float64: A, 4, 4>
    box_centers: np.ndarray  # <float64: n, 3> global
    box_wlh: np.ndarray  # <float64: n, 3>
    box_yaw: np.ndarray  # <float64: n> global heading
    box_classes: np.ndarray  # <int64: n> index into config.classes
    box_visibility: np.ndarray  # <int64: n> nuScenes visibility token (1..4)
    box_tokens: np.ndarray  # <str: n> sample_annotation tokens
    box_pixels: (
        np.ndarray
    )  # <int64: A, n> most visible pixels of each box in one camera of each agent
    stale_image_paths: tuple[tuple[str, ...], ...] = ()  # [A][V] at t − latency_ms, if any
    stale_ego2global: np.ndarray | None = None  # <float64: A, 4, 4> at t − latency_ms
    stale_tokens: tuple[tuple[str, ...], ...] = ()  # [A][V] sample_data tokens at t − latency_ms
    #: per Δ of ``latency_choices_ms``: the agents then, as ``stale_*`` ((): no choices)
    earlier: tuple[SampleEntry, ...] = ()
    stale_latency_ms: np.ndarray | None = None  # <float64: A> each agent's Δ in a drawn entry


def _sample_entry(db: CoUAVs, token: str, cfg: CollabDatasetConfig) -> SampleEntry:
    agents = db.agents(token)
    min_vis = int(cfg.min_visibility)
    boxes = [
        b for b in db.boxes(token) if b.name in cfg.classes and int(b.visibility_token) >= min_vis
    ]
    views = [list(a.cameras.values()) for a in agents]
    column = {b.token: i for i, b in enumerate(boxes)}
    pixels = np.zeros((len(agents), len(boxes)), dtype=np.int64)
    for row, cameras in enumerate(views if cfg.min_seen_pixels > 0 else ()):
        for view in cameras:
            for rec in db.image_annotations(view.sample_data_token):
                i = column.get(rec["sample_annotation_token"])
                if i is not None:
                    pixels[row, i] = max(pixels[row, i], int(rec["visible_pixels"]))
    return SampleEntry(
        sample_token=token,
        agent_ids=np.array([a.uav for a in agents], dtype=np.int64),
        image_paths=tuple(tuple(str(v.image_path) for v in vs) for vs in views),
        intrinsics=np.array([[v.intrinsic for v in vs] for vs in views]),
        cam2ego=np.array([[v.cam_to_ego for v in vs] for vs in views]),
        ego2global=np.array([a.ego_to_global for a in agents]),
        box_centers=np.array([b.center for b in boxes], dtype=np.float64).reshape(-1, 3),
        box_wlh=np.array([b.wlh for b in boxes], dtype=np.float64).reshape(-1, 3),
        box_yaw=np.array(
            [geometry.quat_yaw(b.orientation.elements) for b in boxes], dtype=np.float64
        ),
        box_classes=np.array([cfg.classes.index(b.name) for b in boxes], dtype=np.int64),
        box_visibility=np.array([int(b.visibility_token) for b in boxes], dtype=np.int64),
        box_tokens=np.array([b.token for b in boxes], dtype=str),
        box_pixels=pixels,
    )


def _stale_entry(db: CoUAVs, entry: SampleEntry, latency_ms: float) -> SampleEntry | None:
    """``entry`` with its agents as they were ``latency_ms`` before, None where one has no
    frame then."""
    agents = [db.agent_before(entry.sample_token, int(uav), latency_ms) for uav in entry.agent_ids]
    if any(a is None for a in agents):
        return None
    views = [list(a.cameras.values()) for a in agents]
    return replace(
        entry,
        stale_image_paths=tuple(tuple(str(v.image_path) for v in vs) for vs in views),
        stale_ego2global=np.array([a.ego_to_global for a in agents]),
        stale_tokens=tuple(tuple(v.sample_data_token for v in vs) for vs in views),
    )


def _native_size(db: CoUAVs, tokens: Sequence[str]) -> tuple[int, int]:
    sizes = {
        (v.height, v.width) for t in tokens[:1] for a in db.agents(t) for v in a.cameras.values()
    }
    if len(sizes) != 1:
        raise DatasetError(f"{db.table_root}: cameras of different sizes {sorted(sizes)}")
    return sizes.pop()


def _check_annotated_radius(db: CoUAVs, grid: geometry.Grid) -> None:
    """The dataset annotates vehicles within ``annotation.range_m`` of a UAV: a grid whose
    corners lie farther would learn unannotated vehicles as background. A release without our
    generation.json (the public CoPerception-UAVs and UAV3D layouts) records no radius."""
    if not (db.table_root / GENERATION_FILE).is_file():
        return
    config = db.generation.get("config", {}) if isinstance(db.generation, dict) else {}
    radius = config.get("annotation", {}).get("range_m")
    if radius is not None and grid.reach_m > float(radius) + 1e-9:
        raise DatasetError(
            f"{db.table_root} annotates vehicles within {float(radius):g} m of a UAV, but a "
            f"{grid.range_m:g} m x {grid.width_m:g} m BEV grid reaches {grid.reach_m:.1f} m "
            "(half its diagonal): use a smaller grid or data made with an annotation.range_m "
            f"of at least {math.ceil(grid.reach_m)}"
        )


# --------------------------------------------------------------------------- images
def decode_flag(native_hw: tuple[int, int], size_hw: tuple[int, int]) -> int:
    """cv2 imread flag: decode at 1/8, 1/4 or 1/2 when that scale divides the native size exactly
    and stays no smaller than the target (so K scales exactly), else at full size."""
    for factor, flag in _REDUCED_FLAGS.items():
        exact = native_hw[0] % factor == 0 and native_hw[1] % factor == 0
        if exact and native_hw[0] // factor >= size_hw[0] and native_hw[1] // factor >= size_hw[1]:
            return flag
    return cv2.IMREAD_COLOR


def read_resized(path: str, flag: int, size_hw: tuple[int, int]) -> np.ndarray:
    """RGB <uint8: H, W, 3> of a JPEG at ``size_hw`` (cv2.INTER_AREA after the decode).

    A missing, unreadable or truncated file raises :class:`DatasetError` naming it
    (:func:`devkit.images.read_image`).
    """
    image = read_image(path, flag)
    if image.shape[:2] != tuple(size_hw):
        image = cv2.resize(image, (size_hw[1], size_hw[0]), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


# --------------------------------------------------------------------------- the dataset
class CollabDetectionDataset(Dataset):
    """Collaborative detection samples of one split (``None`` = every scene).

    An item (A agents, V = 5 cameras each, C classes, K = ``max_objects``, Hb = Wb = grid size):

    - ``images`` <float32: A, V, 3, H, W> RGB in [0, 1]; ``intrinsics`` <float32: A, V, 3, 3>
      (for the resized images); ``cam2ego`` <float32: A, V, 4, 4>;
    - ``ego2global`` <float32: A, 4, 4> body poses fed to the model (noisy when noise is on),
      ``ego2global_true`` <float32: A, 4, 4>, ``agent_ids`` <int64: A>;
    - per agent as ego: ``heatmap`` <float32: A, C, Hb, Wb>, ``offset`` <A, K, 2>, ``log_size``
      <A, K, 3>, ``rot`` <A, K, 2>, ``z`` <A, K, 1>, ``indices`` <int64: A, K>, ``mask``
      <bool: A, K>, ``classes`` <int64: A, K> (see :func:`build_targets`);
    - ``gt_boxes``: list over agents of <float32: n, 7> (x, y, z, w, l, h, yaw) in that agent's
      BEV frame (every kept annotation with its centre on the grid), ``gt_classes`` list of <int64: n>,
      ``gt_visibility`` list of <int64: n> (nuScenes visibility tokens 1..4), ``gt_tokens``
      list of lists of their sample_annotation tokens;
    - ``sample_token``;
    - with ``latency_ms`` > 0, each agent Δ ms earlier: ``stale_images`` (as ``images``),
      ``stale_ego2global`` (noisy by the same draw as ``ego2global``) and
      ``stale_ego2global_true``; ``skipped_samples`` counts the samples left out for lack of
      a frame at t − Δ.

    Agent shuffling and localisation noise are drawn from
    ``np.random.default_rng(np.random.SeedSequence([seed, index]))`` (independent child streams),
    so an item is a pure function of (config, index). ``version`` names the dataset version
    folder (see :class:`CoUAVs`); it is needed only when DATAROOT holds several; ``layout``
    names the dataset's layout (:data:`devkit.layouts.LAYOUT_NAMES`; None: detected).
    """

    def __init__(
        self,
        dataroot: str | Path,
        split: str | None,
        config: CollabDatasetConfig | None = None,
        version: str | None = None,
        layout: str | None = None,
    ):
        self.config = config if config is not None else CollabDatasetConfig()
        self.grid = geometry.Grid(
            self.config.grid_range_m, self.config.grid_m_per_cell, width_m=self.config.grid_width_m
        )
        db = CoUAVs(dataroot, version, layout=layout)
        self.layout = db.layout
        scenes = db.split(split) if split is not None else [s["name"] for s in db.nusc.scene]
        tokens = [t for scene in scenes for t in db.samples(scene)]
        if not tokens:
            raise DatasetError(f"{db.table_root}: split {split!r} has no samples")
        _check_annotated_radius(db, self.grid)
        self.native_size = _native_size(db, tokens)
        native_h, native_w = self.native_size
        self.image_size = self.config.image_size or (native_h // 2, native_w // 2)
        self._decode_flag = decode_flag(self.native_size, self.image_size)
        self._scale = (self.image_size[1] / native_w, self.image_size[0] / native_h)
        if self.config.min_seen_pixels > 0 and not db.has_image_annotations:
            log.warning(
                "%s has no per-camera 2D boxes: every box is a target, seen by a camera or not",
                db.table_root,
            )
            self.config = replace(self.config, min_seen_pixels=0)
        self.entries = [_sample_entry(db, t, self.config) for t in tokens]
        self.skipped_samples = 0
        if self.config.latency_ms > 0 or self.config.latency_choices_ms:
            self.entries = self._with_history(db, split)
        self._target_cfg = TargetConfig(
            num_classes=len(self.config.classes),
            max_objects=self.config.max_objects,
            gaussian_min_overlap=self.config.gaussian_min_overlap,
            gaussian_min_radius=self.config.gaussian_min_radius,
        )

    def _with_history(self, db: CoUAVs, split: str) -> list[SampleEntry]:
        """The entries with their agents' earlier frames (``latency_ms``, or every Δ of
        ``latency_choices_ms``), the samples without them counted in ``skipped_samples``."""
        cfg = self.config
        out = []
        for entry in self.entries:
            if cfg.latency_ms > 0:
                out.append(_stale_entry(db, entry, cfg.latency_ms))
                continue
            earlier = [
                entry if d == 0 else _stale_entry(db, entry, d) for d in cfg.latency_choices_ms
            ]
            out.append(None if None in earlier else replace(entry, earlier=tuple(earlier)))
        kept = [e for e in out if e is not None]
        self.skipped_samples = len(out) - len(kept)
        if not kept:
            longest = max(cfg.latency_choices_ms, default=cfg.latency_ms)
            raise DatasetError(
                f"{db.table_root}: no sample of split {split!r} has frames {longest:g} ms before it"
            )
        return kept

    def _drawn(self, index: int) -> SampleEntry:
        """Entry ``index``, with ``latency_choices_ms`` each agent's Δ drawn (seeded by the
        item) and its frames and pose then as the entry's ``stale_*``."""
        entry = self.entries[index]
        if not entry.earlier:
            return entry
        seq = np.random.SeedSequence([self.config.seed, index]).spawn(3)[2]
        pick = np.random.default_rng(seq).integers(len(entry.earlier), size=len(entry.agent_ids))
        frames = [
            (entry.image_paths, entry.ego2global)
            if d == 0
            else (e.stale_image_paths, e.stale_ego2global)
            for d, e in zip(self.config.latency_choices_ms, entry.earlier, strict=True)
        ]
        return replace(
            entry,
            stale_image_paths=tuple(frames[k][0][a] for a, k in enumerate(pick)),
            stale_ego2global=np.array([frames[k][1][a] for a, k in enumerate(pick)]),
            stale_latency_ms=np.array([self.config.latency_choices_ms[k] for k in pick]),
        )

    def __len__(self) -> int:
        return len(self.entries)

    def _agent_order(self, n: int, rng: np.random.Generator) -> np.ndarray:
        order = rng.permutation(n) if self.config.shuffle_agents else np.arange(n)
        return order[: self.config.max_agents]

    def _noisy_poses(self, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """<float64: A, 4, 4> poses with seeded Gaussian x, y, yaw noise."""
        cfg = self.config
        std = np.array(
            [cfg.loc_noise_std_m, cfg.loc_noise_std_m, np.radians(cfg.loc_noise_std_deg)]
        )
        noise = rng.normal(size=(len(poses), 3)) * std  # [A, 3]
        return np.array([perturb_pose(p, *d) for p, d in zip(poses, noise, strict=True)])

    def _images(self, entry: SampleEntry, order: np.ndarray) -> dict[str, torch.Tensor]:
        """``images`` (and ``stale_images`` with a latency) of the agents in ``order``."""
        out = {"images": self._decoded(entry.image_paths, order)}
        if entry.stale_image_paths:
            out["stale_images"] = self._decoded(entry.stale_image_paths, order)
        return out

    def _decoded(self, paths: tuple[tuple[str, ...], ...], order: np.ndarray) -> torch.Tensor:
        """<float32: A, V, 3, H, W> RGB in [0, 1] of ``paths`` [A][V] of the agents in ``order``."""
        pictures = np.array(
            [[read_resized(p, self._decode_flag, self.image_size) for p in paths[a]] for a in order]
        )  # [A, V, H, W, 3] uint8
        channels_first = torch.from_numpy(pictures).permute(0, 1, 4, 2, 3).contiguous()
        return channels_first.float().div_(255.0)

    def _targets(self, entry: SampleEntry, order: np.ndarray) -> dict[str, Any]:
        """Stacked CenterNet targets and per-agent GT boxes for the agents ``order`` as egos."""
        per_agent, gt_boxes, gt_classes, gt_visibility, gt_tokens = [], [], [], [], []
        seen = entry.box_pixels[order].max(axis=0, initial=0) >= self.config.min_seen_pixels
        for pose in entry.ego2global[order]:
            boxes = boxes_to_bev(entry.box_centers, entry.box_wlh, entry.box_yaw, pose)
            keep = self.grid.contains(boxes[:, :2]) & seen
            per_agent.append(
                build_targets(boxes[keep], entry.box_classes[keep], self.grid, self._target_cfg)
            )
            gt_boxes.append(torch.from_numpy(boxes[keep].astype(np.float32)))
            gt_classes.append(torch.from_numpy(entry.box_classes[keep]))
            gt_visibility.append(torch.from_numpy(entry.box_visibility[keep]))
            gt_tokens.append(entry.box_tokens[keep].tolist())
        out: dict[str, Any] = {
            key: torch.from_numpy(np.stack([t[key] for t in per_agent])) for key in per_agent[0]
        }
        out.update(
            gt_boxes=gt_boxes,
            gt_classes=gt_classes,
            gt_visibility=gt_visibility,
            gt_tokens=gt_tokens,
        )
        return out

    def __getitem__(self, index: int) -> dict[str, Any]:
        item, order = self._item(index)
        return {**self._images(self._drawn(index), order), **item}

    def without_images(self, index: int) -> dict[str, Any]:
        """Item ``index`` without its ``images`` (no file is decoded): the same agents, poses,
        noise and targets, for a reader that has each agent's features already."""
        return self._item(index)[0]

    def every_agent(self, index: int) -> dict[str, Any]:
        """Item ``index`` with every agent in the sample's order (``shuffle_agents`` and
        ``max_agents`` ignored): what a per-agent feature cache encodes."""
        item, order = self._item(index, every_agent=True)
        return {**self._images(self._drawn(index), order), **item}

    def _item(self, index: int, every_agent: bool = False) -> tuple[dict[str, Any], np.ndarray]:
        """Every field of item ``index`` but the images, and the agents' order."""
        entry = self._drawn(index)
        order_seq, noise_seq = np.random.SeedSequence([self.config.seed, index]).spawn(2)
        order = self._agent_order(len(entry.agent_ids), np.random.default_rng(order_seq))
        if every_agent:
            order = np.arange(len(entry.agent_ids))
        true_poses = entry.ego2global[order]  # [A, 4, 4]
        intrinsics = np.array(
            [
                [geometry.scale_intrinsics(k, *self._scale) for k in ks]
                for ks in entry.intrinsics[order]
            ]
        )
        item: dict[str, Any] = {
            "intrinsics": torch.from_numpy(intrinsics.astype(np.float32)),
            "cam2ego": torch.from_numpy(entry.cam2ego[order].astype(np.float32)),
            "ego2global": torch.from_numpy(
                self._noisy_poses(true_poses, np.random.default_rng(noise_seq)).astype(np.float32)
            ),
            "ego2global_true": torch.from_numpy(true_poses.astype(np.float32)),
            "agent_ids": torch.from_numpy(entry.agent_ids[order]),
            "sample_token": entry.sample_token,
        }
        if entry.stale_ego2global is not None:
            stale = entry.stale_ego2global[order]
            noisy = self._noisy_poses(stale, np.random.default_rng(noise_seq))  # the same draw
            item["stale_ego2global"] = torch.from_numpy(noisy.astype(np.float32))
            item["stale_ego2global_true"] = torch.from_numpy(stale.astype(np.float32))
        if entry.stale_latency_ms is not None:
            item["stale_latency_ms"] = torch.from_numpy(entry.stale_latency_ms[order])
        item.update(self._targets(entry, order))
        return item, order


def collate(batch: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Batch items that have the same number of agents A (cap it with ``max_agents`` otherwise).

    Tensors gain a leading batch dimension B (``images`` <B, A, V, 3, H, W>, ...); ``gt_boxes``,
    ``gt_classes``, ``gt_visibility``, ``gt_tokens`` and ``sample_token`` become lists of length B.
    Items may carry other tensors (e.g. cached features): they are stacked too.
    """
    counts = sorted({len(item["agent_ids"]) for item in batch})
    if len(counts) > 1:
        raise ValueError(
            f"cannot batch samples with different agent counts {counts}; set max_agents"
        )
    return {
        key: [item[key] for item in batch]
        if key in LISTED_KEYS
        else torch.stack([item[key] for item in batch])
        for key in batch[0]
    }
