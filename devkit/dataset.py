"""Data API of a generated CoPerception-UAVs dataset, on top of the official nuscenes-devkit.

:class:`CoUAVs` opens ``DATAROOT/<version>`` with ``nuscenes.nuscenes.NuScenes`` (exposed as
``.nusc``; its table loading is never re-implemented) and adds what the devkit does not know:
flights and their parameters, our splits, the swarm's agents with exact 4×4 poses, boxes in any
agent's frame, BEV semantic maps and the picture sidecars (docs/dataset_format.md).

Frames: global (z up, metres); UAV body "ego" (x forward, y left, z up); camera (OpenCV);
BEV (the UAV's gravity-aligned yaw frame, origin on z = 0 below the UAV).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal, NamedTuple

import cv2
import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.color_map import get_colormap
from nuscenes.utils.data_classes import Box
from PIL import Image
from pyquaternion import Quaternion

from coperception_uavs import geometry, schema
from coperception_uavs.errors import DatasetError

log = logging.getLogger(__name__)

Frame = Literal["global", "ego", "camera"]
SPLITS_FILE, UAV_FILE, BEV_FILE = "splits.json", "uav.json", "bev_map.json"
SEMANTIC_FILE, GENERATION_FILE = "semantic.json", "generation.json"
_DESCRIPTION_KEYS = ("town", "formation", "shape", "altitude")


# --------------------------------------------------------------------------- records
@dataclass(frozen=True)
class Flight:
    """One flight (= one nuScenes scene) and the parameters parsed from its description."""

    name: str
    token: str
    log_token: str
    nbr_samples: int
    town: str
    formation: str
    shape: str
    altitude_m: float


@dataclass(frozen=True, eq=False)
class CameraView:
    """One camera of one UAV at one sample. Paths are absolute and inside DATAROOT."""

    direction: str
    channel: str
    sample_data_token: str
    image_path: Path
    semantic_path: Path
    instance_path: Path
    depth_path: Path
    width: int
    height: int
    intrinsic: np.ndarray  # <float64: 3, 3>
    cam_to_ego: np.ndarray  # <float64: 4, 4> camera (OpenCV) -> UAV body
    cam_to_global: np.ndarray  # <float64: 4, 4> camera (OpenCV) -> global


@dataclass(frozen=True, eq=False)
class Agent:
    """One UAV of the swarm at one sample; ``cameras`` in :data:`schema.DIRECTIONS` order."""

    uav: int
    ego_to_global: np.ndarray  # <float64: 4, 4> UAV body -> global
    cameras: dict[str, CameraView]


class BevMap(NamedTuple):
    """A UAV's BEV semantic map: class ids (:data:`schema.BEV_CLASSES`) and where it lies."""

    classes: np.ndarray  # <uint8: H, W>, row 0 = forward edge, column 0 = left edge
    bev_to_global: np.ndarray  # <float64: 4, 4>
    resolution_m: float


def parse_description(description: str) -> dict[str, str]:
    """``'town=a formation=b shape=c altitude=60'`` -> ``{'town': 'a', ...}``."""
    fields = dict(item.partition("=")[::2] for item in description.split())
    missing = [k for k in _DESCRIPTION_KEYS if k not in fields]
    if missing:
        raise DatasetError(f"scene description {description!r} lacks {', '.join(missing)}")
    return fields


def pose_matrix(record: dict[str, Any]) -> np.ndarray:
    """<float64: 4, 4> of a record with ``rotation`` [w, x, y, z] and ``translation``."""
    return geometry.make_transform(np.asarray(record["rotation"]), record["translation"])


def devkit_colormap() -> dict[str, tuple[int, int, int]]:
    """The devkit's colormap plus our categories (semantic palette colour) where it lacks them."""
    colors = {c.name: c.color for c in schema.SEMANTIC_CLASSES}
    colormap = get_colormap()
    for category in schema.CATEGORIES:
        colormap.setdefault(category, colors.get(category, (128, 128, 128)))
    return colormap


def find_version(dataroot: Path) -> str:
    """The one sub-folder of ``dataroot`` holding ``scene.json``."""
    found = (
        sorted(p.parent.name for p in dataroot.glob("*/scene.json")) if dataroot.is_dir() else []
    )
    if not found:
        raise DatasetError(
            f"{dataroot} is not a CoPerception-UAVs dataset (no <version>/scene.json)"
        )
    if len(found) > 1:
        raise DatasetError(f"{dataroot} holds several versions ({', '.join(found)}); pass version=")
    return found[0]


# --------------------------------------------------------------------------- the dataset
class CoUAVs:
    """A generated dataset: ``CoUAVs(dataroot)`` finds the version, opens the devkit on it."""

    def __init__(self, dataroot: str | Path, version: str | None = None, verbose: bool = False):
        self.dataroot = Path(dataroot).resolve()
        self.version = version if version is not None else find_version(self.dataroot)
        self.table_root = self.dataroot / self.version
        if not (self.table_root / "scene.json").is_file():
            raise DatasetError(f"{self.table_root} is not a dataset version (no scene.json)")
        try:
            self.nusc = NuScenes(
                self.version, str(self.dataroot), verbose=False, colormap=devkit_colormap()
            )
        except (OSError, ValueError, KeyError, AssertionError) as e:
            raise DatasetError(f"{self.table_root}: the nuScenes tables do not load: {e}") from e
        self._scenes = {s["name"]: s for s in self.nusc.scene}
        if verbose:
            log.info(
                "%s: %d flights, %d samples",
                self.table_root,
                len(self._scenes),
                len(self.nusc.sample),
            )

    # ----------------------------------------------------------------- extension tables
    def _read_extension(self, name: str) -> Any:
        path = self.table_root / name
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise DatasetError(f"{path}: cannot read extension table: {e}") from e

    @cached_property
    def splits(self) -> dict[str, list[str]]:
        """``{"train": [scene names], "val": [...], "test": [...]}`` (splits.json)."""
        return self._read_extension(SPLITS_FILE)

    @cached_property
    def uav_table(self) -> dict[str, Any]:
        """uav.json: ``{uavs: [{id, channels, bev_channel}], rig: [{direction, ...}]}``."""
        return self._read_extension(UAV_FILE)

    @cached_property
    def bev_table(self) -> dict[str, Any]:
        """bev_map.json: ``{resolution_m, range_m, size_px, classes, frame, maps: [...]}``."""
        return self._read_extension(BEV_FILE)

    @cached_property
    def semantic_classes(self) -> list[dict[str, Any]]:
        """semantic.json: ``[{id, name, color}]`` of the ``_seg.png`` class ids."""
        return self._read_extension(SEMANTIC_FILE)

    @cached_property
    def generation(self) -> dict[str, Any]:
        """generation.json: the config, seed, package versions and flight plan."""
        return self._read_extension(GENERATION_FILE)

    @cached_property
    def _bev_index(self) -> dict[tuple[str, int], dict[str, Any]]:
        return {(m["sample_token"], int(m["uav"])): m for m in self.bev_table["maps"]}

    @cached_property
    def _image_annotation_index(self) -> dict[str, list[dict[str, Any]]]:
        records = getattr(self.nusc, "image_annotations", None)
        if records is None:
            raise DatasetError(f"{self.table_root} has no image_annotations.json")
        index: dict[str, list[dict[str, Any]]] = {}
        for rec in records:
            index.setdefault(rec["sample_data_token"], []).append(rec)
        return index

    # ----------------------------------------------------------------- flights and splits
    @property
    def flights(self) -> list[Flight]:
        """Every flight, in scene-table order."""
        return [self._flight(s) for s in self.nusc.scene]

    def flight(self, scene_name: str) -> Flight:
        return self._flight(self._scene(scene_name))

    @staticmethod
    def _flight(scene: dict[str, Any]) -> Flight:
        fields = parse_description(scene["description"])
        return Flight(
            name=scene["name"],
            token=scene["token"],
            log_token=scene["log_token"],
            nbr_samples=int(scene["nbr_samples"]),
            town=fields["town"],
            formation=fields["formation"],
            shape=fields["shape"],
            altitude_m=float(fields["altitude"]),
        )

    def _scene(self, scene_name: str) -> dict[str, Any]:
        try:
            return self._scenes[scene_name]
        except KeyError:
            raise DatasetError(f"no scene {scene_name!r} in {self.table_root}") from None

    def split(self, name: str) -> list[str]:
        """Scene names of split ``name`` (``train``, ``val`` or ``test``)."""
        if name not in self.splits:
            raise DatasetError(
                f"no split {name!r} in {self.table_root / SPLITS_FILE} (have: {', '.join(self.splits)})"
            )
        return list(self.splits[name])

    def split_of(self, scene_name: str) -> str:
        """The split holding ``scene_name``."""
        for name, scenes in self.splits.items():
            if scene_name in scenes:
                return name
        raise DatasetError(
            f"scene {scene_name!r} is in no split of {self.table_root / SPLITS_FILE}"
        )

    def samples(self, scene_name: str) -> list[str]:
        """Sample tokens of a scene, in time order."""
        return list(self._walk_samples(self._scene(scene_name)["first_sample_token"]))

    def _walk_samples(self, token: str) -> Iterator[str]:
        while token:
            yield token
            token = self._get("sample", token)["next"]

    def _get(self, table: str, token: str) -> dict[str, Any]:
        try:
            return self.nusc.get(table, token)
        except KeyError:
            raise DatasetError(f"no {table} record {token!r} in {self.table_root}") from None

    # ----------------------------------------------------------------- agents and cameras
    def resolve(self, filename: str) -> Path:
        """Absolute path of a record's ``filename``; refuses any path that leaves DATAROOT.

        The check is lexical (``..`` and absolute names), so symlinks inside DATAROOT, e.g. to
        pictures on another disk, keep working.
        """
        path = Path(os.path.normpath(self.dataroot / filename))
        if not path.is_relative_to(self.dataroot):
            raise DatasetError(f"file name {filename!r} escapes the dataset root {self.dataroot}")
        return path

    def agents(self, sample_token: str) -> list[Agent]:
        """The swarm at a sample, by UAV id; each with its cameras in rig order."""
        by_uav: dict[int, dict[str, CameraView]] = {}
        for channel, sd_token in self._get("sample", sample_token)["data"].items():
            direction, uav = schema.parse_channel(channel)
            by_uav.setdefault(uav, {})[direction] = self._camera_view(direction, channel, sd_token)
        agents = []
        for uav in sorted(by_uav):
            views = by_uav[uav]
            cameras = {d: views[d] for d in schema.DIRECTIONS if d in views}
            first = self._get("sample_data", next(iter(cameras.values())).sample_data_token)
            ego_to_global = pose_matrix(self._get("ego_pose", first["ego_pose_token"]))
            agents.append(Agent(uav=uav, ego_to_global=ego_to_global, cameras=cameras))
        return agents

    def agent(self, sample_token: str, uav: int) -> Agent:
        for a in self.agents(sample_token):
            if a.uav == uav:
                return a
        raise DatasetError(f"sample {sample_token} has no UAV {uav}")

    def _camera_view(self, direction: str, channel: str, sd_token: str) -> CameraView:
        sd = self._get("sample_data", sd_token)
        calib = self._get("calibrated_sensor", sd["calibrated_sensor_token"])
        ego = pose_matrix(self._get("ego_pose", sd["ego_pose_token"]))
        cam_to_ego = pose_matrix(calib)
        image = self.resolve(sd["filename"])
        stem = image.parent / image.stem
        return CameraView(
            direction=direction,
            channel=channel,
            sample_data_token=sd_token,
            image_path=image,
            semantic_path=Path(f"{stem}_seg.png"),
            instance_path=Path(f"{stem}_inst.png"),
            depth_path=Path(f"{stem}_depth.png"),
            width=int(sd["width"]),
            height=int(sd["height"]),
            intrinsic=np.asarray(calib["camera_intrinsic"], dtype=np.float64),
            cam_to_ego=cam_to_ego,
            cam_to_global=ego @ cam_to_ego,
        )

    # ----------------------------------------------------------------- annotations
    def boxes(
        self,
        sample_token: str,
        frame: Frame = "global",
        agent: int | None = None,
        direction: str | None = None,
    ) -> list[Box]:
        """Every annotated box of a sample as devkit :class:`Box` objects, in ``frame``.

        ``frame="ego"`` needs ``agent`` (UAV id); ``frame="camera"`` also needs ``direction``.
        Each box carries ``.token``, ``.name`` (category), ``.visibility_token`` and
        ``.instance_token``. Boxes are not culled to the camera's view (the devkit's
        ``box_in_image`` does that).
        """
        if frame not in ("global", "ego", "camera"):
            raise ValueError(f"frame must be global, ego or camera, not {frame!r}")
        if frame != "global" and agent is None:
            raise ValueError(f"frame={frame!r} needs agent=")
        if frame == "camera" and direction is None:
            raise ValueError("frame='camera' needs direction=")
        boxes = [self._box(ann) for ann in self._get("sample", sample_token)["anns"]]
        if frame == "global":
            return boxes
        view = self._sample_data_of(sample_token, agent, direction)
        ego_pose = self._get("ego_pose", view["ego_pose_token"])
        calib = self._get("calibrated_sensor", view["calibrated_sensor_token"])
        for box in boxes:
            # The devkit's get_sample_data order: global -> ego, then ego -> camera.
            box.translate(-np.asarray(ego_pose["translation"], dtype=float))
            box.rotate(Quaternion(ego_pose["rotation"]).inverse)
            if frame == "camera":
                box.translate(-np.asarray(calib["translation"], dtype=float))
                box.rotate(Quaternion(calib["rotation"]).inverse)
        return boxes

    def _box(self, ann_token: str) -> Box:
        box = self.nusc.get_box(ann_token)
        record = self.nusc.get("sample_annotation", ann_token)
        box.visibility_token = record["visibility_token"]
        box.instance_token = record["instance_token"]
        return box

    def _sample_data_of(self, sample_token: str, uav: int, direction: str | None) -> dict[str, Any]:
        """sample_data of a UAV's camera; ``direction=None``: its first camera in rig order."""
        data = self._get("sample", sample_token)["data"]
        directions = schema.DIRECTIONS if direction is None else (direction,)
        for d in directions:
            if schema.channel_name(d, uav) in data:
                return self._get("sample_data", data[schema.channel_name(d, uav)])
        raise DatasetError(f"sample {sample_token} has no camera {direction or ''} of UAV {uav}")

    def image_annotations(self, sample_data_token: str) -> list[dict[str, Any]]:
        """2D annotation records (image_annotations.json) of one camera image."""
        return list(self._image_annotation_index.get(sample_data_token, ()))

    # ----------------------------------------------------------------- BEV maps
    def bev_map(self, sample_token: str, uav: int) -> BevMap:
        """UAV ``uav``'s BEV semantic map at a sample (classes <uint8: H, W>, BEV->global)."""
        record = self._bev_index.get((sample_token, int(uav)))
        if record is None:
            raise DatasetError(f"no BEV map of UAV {uav} at sample {sample_token}")
        classes = load_palette_png(self.resolve(record["filename"]))
        return BevMap(classes, pose_matrix(record), float(self.bev_table["resolution_m"]))


# --------------------------------------------------------------------------- pictures
def _read(path: Path, flags: int) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise DatasetError(f"cannot read image {path}")
    return image


def load_image(path: str | Path) -> np.ndarray:
    """RGB image <uint8: H, W, 3>."""
    return cv2.cvtColor(_read(Path(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def load_palette_png(path: str | Path) -> np.ndarray:
    """Class ids <uint8: H, W> of a palette (or grey) PNG: the pixel values, not the colours."""
    try:
        with Image.open(path) as image:
            if image.mode not in ("P", "L"):
                raise DatasetError(f"{path}: expected a palette PNG, got mode {image.mode}")
            return np.asarray(image, dtype=np.uint8)
    except OSError as e:
        raise DatasetError(f"cannot read image {path}: {e}") from e


def load_semantic(path: str | Path) -> np.ndarray:
    """Semantic class ids <uint8: H, W> (:data:`schema.SEMANTIC_CLASSES`) of a ``_seg.png``."""
    return load_palette_png(path)


def load_instance(path: str | Path) -> np.ndarray:
    """Vehicle instance ids <uint16: H, W> (0 = none) of an ``_inst.png``."""
    return _read(Path(path), cv2.IMREAD_UNCHANGED).astype(np.uint16, copy=False)


def load_depth(path: str | Path) -> np.ndarray:
    """Depth along the optical axis in metres <float32: H, W> (0 = no surface) of a ``_depth.png``."""
    raw = _read(Path(path), cv2.IMREAD_UNCHANGED)
    return raw.astype(np.float32) * np.float32(schema.DEPTH_UNIT_M)
