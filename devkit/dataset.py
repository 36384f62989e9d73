"""Data API of a generated CoPerception-UAVs dataset, on top of the official nuscenes-devkit.

:class:`CoUAVs` opens ``DATAROOT/<version>`` through :class:`devkit.index.DatasetIndex` (the
devkit's ``NuScenes`` as ``.nusc``, our extension tables, path checks) and answers what the devkit
does not know: flights and their parameters, our splits, the swarm's agents with exact 4×4 poses,
boxes in any agent's frame, the boxes one camera actually sees, BEV semantic maps and the picture
sidecars (docs/dataset_format.md, docs/devkit.md).

Frames: global (z up, metres); UAV body "ego" (x forward, y left, z up); camera (OpenCV);
BEV (the UAV's gravity-aligned yaw frame, origin on z = 0 below the UAV).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

import cv2
import numpy as np
from nuscenes.utils.data_classes import Box
from PIL import Image
from pyquaternion import Quaternion

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.errors import DatasetError
from devkit import layouts
from devkit.images import read_image
from devkit.index import SPLITS_FILE, DatasetIndex, project_split

Frame = Literal["global", "ego", "camera"]
_DESCRIPTION_KEYS = ("town", "formation", "shape", "altitude")
#: How far a frame's timestamp may lie from the time asked of :meth:`CoUAVs.agent_before`, in ms.
FRAME_TOLERANCE_MS = 5.0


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
    """One camera of one UAV at one sample. Paths are absolute, resolved and inside DATAROOT."""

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


# --------------------------------------------------------------------------- the dataset
class CoUAVs(DatasetIndex):
    """A generated dataset: ``CoUAVs(dataroot, version=None)`` finds the version, opens the devkit.

    :raises DatasetError: not a dataset, several versions and none named, tables that do not load.
    """

    # ----------------------------------------------------------------- flights and splits
    @property
    def flights(self) -> list[Flight]:
        """Every flight, in scene-table order."""
        return [self._flight(s) for s in self.nusc.scene]

    def flight(self, scene_name: str) -> Flight:
        return self._flight(self._scene(scene_name))

    def _flight(self, scene: dict[str, Any]) -> Flight:
        """A scene's :class:`Flight`; scenes of the public releases, whose descriptions are
        free text, get their log's location as town, ``unknown`` formation and shape, and the
        swarm's mean height at their first sample as altitude."""
        try:
            fields = parse_description(scene["description"])
        except DatasetError:
            if self.layout == layouts.OURS:
                raise
            fields = self._foreign_description(scene)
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

    def _foreign_description(self, scene: dict[str, Any]) -> dict[str, str]:
        location = self._get("log", scene["log_token"]).get("location") or "unknown"
        heights = [a.ego_to_global[2, 3] for a in self.agents(scene["first_sample_token"])]
        altitude = f"{round(float(np.mean(heights))):d}" if heights else "nan"
        return {"town": location, "formation": "unknown", "shape": "unknown", "altitude": altitude}

    def split(self, name: str) -> list[str]:
        """Scene names of split ``name``: ``train``, ``val`` or ``test``, or its name in
        splits.json (``couavs_train``, ..., which the devkit's ``get_scenes_of_split`` takes)."""
        key = project_split(name)
        if key not in self.splits:
            raise DatasetError(
                f"no split {name!r} in {self.table_root / SPLITS_FILE} (have: {', '.join(self.splits)})"
            )
        return list(self.splits[key])

    def split_of(self, scene_name: str) -> str:
        """The split holding ``scene_name`` (``train``, ``val`` or ``test``)."""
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

    # ----------------------------------------------------------------- agents and cameras
    def agents(self, sample_token: str) -> list[Agent]:
        """The swarm at a sample, by UAV id; each with its cameras in rig order."""
        by_uav: dict[int, dict[str, CameraView]] = {}
        for channel, sd_token in self._get("sample", sample_token)["data"].items():
            direction, uav = layouts.parse_channel(channel)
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

    def agent_before(
        self,
        sample_token: str,
        uav: int,
        latency_ms: float,
        tolerance_ms: float = FRAME_TOLERANCE_MS,
    ) -> Agent | None:
        """UAV ``uav`` as it was ``latency_ms`` before a sample: each camera's frame (sweep or
        keyframe) whose timestamp lies within ``tolerance_ms`` of t − Δ, found along its
        ``prev`` chain, and the UAV's pose at that frame; None where a camera has no such frame
        (before a flight's first keyframe, or between frames)."""
        cameras = {}
        for direction, view in self.agent(sample_token, uav).cameras.items():
            sd = self._get("sample_data", view.sample_data_token)
            target_us = sd["timestamp"] - latency_ms * 1000.0
            while sd["prev"] and sd["timestamp"] > target_us + tolerance_ms * 1000.0:
                sd = self._get("sample_data", sd["prev"])
            if abs(sd["timestamp"] - target_us) > tolerance_ms * 1000.0:
                return None
            cameras[direction] = self._camera_view(direction, view.channel, sd["token"])
        first = self._get("sample_data", next(iter(cameras.values())).sample_data_token)
        ego_to_global = pose_matrix(self._get("ego_pose", first["ego_pose_token"]))
        return Agent(uav=uav, ego_to_global=ego_to_global, cameras=cameras)

    def frame_period_ms(self) -> float | None:
        """The time between consecutive frames of one camera (keyframes and sweeps), in ms,
        measured on the first flight's first camera; None for a flight of a single frame."""
        first = self._get("sample", self.nusc.scene[0]["first_sample_token"])
        sd = self._get("sample_data", next(iter(first["data"].values())))
        if not sd["next"]:
            return None
        return (self._get("sample_data", sd["next"])["timestamp"] - sd["timestamp"]) / 1000.0

    def _camera_view(self, direction: str, channel: str, sd_token: str) -> CameraView:
        sd = self._get("sample_data", sd_token)
        calib = self._get("calibrated_sensor", sd["calibrated_sensor_token"])
        ego = pose_matrix(self._get("ego_pose", sd["ego_pose_token"]))
        cam_to_ego = pose_matrix(calib)
        stem = str(sd["filename"]).rsplit(".", 1)[0]
        return CameraView(
            direction=direction,
            channel=channel,
            sample_data_token=sd_token,
            image_path=self.resolve(sd["filename"]),
            semantic_path=self.resolve(f"{stem}_seg.png"),
            instance_path=self.resolve(f"{stem}_inst.png"),
            depth_path=self.resolve(f"{stem}_depth.png"),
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
        ``.instance_token``. Boxes are not culled to any camera: :meth:`visible_boxes` gives the
        ones a camera sees.
        """
        _check_frame(frame)
        if frame != "global" and agent is None:
            raise ValueError(f"frame={frame!r} needs agent=")
        if frame == "camera" and direction is None:
            raise ValueError("frame='camera' needs direction=")
        boxes = [self._box(ann) for ann in self._get("sample", sample_token)["anns"]]
        if frame == "global":
            return boxes
        return self._to_frame(boxes, self._sample_data_of(sample_token, agent, direction), frame)

    def visible_boxes(
        self, sample_data_token: str, min_visible_fraction: float = 0.0, frame: Frame = "camera"
    ) -> list[Box]:
        """The boxes of the vehicles one camera image shows, per image_annotations.json.

        The per-camera answer to the devkit's ``get_sample_data``, which keeps every box whose
        corners project into the image, hidden or not (its visibility token is per annotation).
        A box is kept when at least one of its pixels is visible in this camera and its visible
        fraction (visible pixels / silhouette pixels) is at least ``min_visible_fraction``.

        :param frame: ``"camera"`` (as ``get_sample_data``), ``"ego"`` (that camera's UAV) or
            ``"global"``.
        :returns: boxes in image_annotations.json order, each also carrying ``.visible_fraction``
            and ``.visible_pixels`` (in this camera) besides the attributes of :meth:`boxes`.
        """
        _check_frame(frame)
        if not 0.0 <= min_visible_fraction <= 1.0:
            raise ValueError(f"min_visible_fraction must be in [0, 1], not {min_visible_fraction}")
        sd = self._get("sample_data", sample_data_token)
        boxes = []
        for rec in self.image_annotations(sample_data_token):
            if rec["visible_fraction"] >= min_visible_fraction:
                box = self._box(rec["sample_annotation_token"])
                box.visible_fraction = float(rec["visible_fraction"])
                box.visible_pixels = int(rec["visible_pixels"])
                boxes.append(box)
        return boxes if frame == "global" else self._to_frame(boxes, sd, frame)

    def _to_frame(self, boxes: list[Box], sd: dict[str, Any], frame: Frame) -> list[Box]:
        """Global ``boxes`` moved, in place, into the ego or camera frame of sample_data ``sd``."""
        ego_pose = self._get("ego_pose", sd["ego_pose_token"])
        calib = self._get("calibrated_sensor", sd["calibrated_sensor_token"])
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
        cameras = {}
        for channel, sd_token in self._get("sample", sample_token)["data"].items():
            d, k = layouts.parse_channel(channel)
            if k == uav:
                cameras[d] = sd_token
        directions = schema.DIRECTIONS if direction is None else (direction,)
        for d in directions:
            if d in cameras:
                return self._get("sample_data", cameras[d])
        raise DatasetError(f"sample {sample_token} has no camera {direction or ''} of UAV {uav}")

    @property
    def has_image_annotations(self) -> bool:
        """Whether the dataset carries per-camera 2D boxes (image_annotations.json; the public
        UAV3D release does not)."""
        return getattr(self.nusc, "image_annotations", None) is not None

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


def _check_frame(frame: str) -> None:
    if frame not in ("global", "ego", "camera"):
        raise ValueError(f"frame must be global, ego or camera, not {frame!r}")


# --------------------------------------------------------------------------- pictures
def load_image(path: str | Path) -> np.ndarray:
    """RGB image <uint8: H, W, 3>."""
    return cv2.cvtColor(read_image(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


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
    return read_image(path, cv2.IMREAD_UNCHANGED).astype(np.uint16, copy=False)


def load_depth(path: str | Path) -> np.ndarray:
    """Depth along the optical axis in metres <float32: H, W> (0 = no surface) of a ``_depth.png``."""
    raw = read_image(path, cv2.IMREAD_UNCHANGED)
    return raw.astype(np.float32) * np.float32(schema.DEPTH_UNIT_M)
