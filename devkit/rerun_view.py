"""A flight in the Rerun 3D viewer (``cpuav view``; the optional extra ``viewer``).

Entities (docs/devkit.md, "Viewing a flight in Rerun"); the timeline ``sample`` counts the
flight's samples and ``time`` holds their timestamps:

- ``world``: our global frame (z up), with the semantic classes' :class:`AnnotationContext`;
  ``world/town``: the town's semantic map on the ground and its footprint (static);
- ``world/uav_<k>``: the UAV body pose (``Transform3D`` body -> global) per sample;
  ``world/trajectories/uav_<k>``: its path so far;
- ``world/uav_<k>/<CHANNEL>``: the camera -> body transform and its ``Pinhole`` (K, size, OpenCV
  axes), with ``rgb`` (the JPEG), ``semantic`` (class ids) and ``depth`` (metres) below it;
- ``world/uav_<k>/bev``: its BEV semantic map on the ground plane, in the BEV frame;
- ``world/boxes``: the annotated 3D boxes, labelled with category, instance id and visibility,
  with those (and the velocity) also as per-box values, and ``world/velocity`` as arrows;
- ``world/predictions/ego_<k>``: with ``predictions``, ego k's detections, green when they
  match a ground-truth box of their class at BEV IoU >= 0.5 (greedy by score), else red.

Rerun is imported only when a flight is logged; without it :func:`view` raises a one-line error.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from coperception_uavs.core import geometry, io, schema
from coperception_uavs.core.errors import DatasetError, UserError
from devkit import evaluate, layouts
from devkit.dataset import CoUAVs, load_depth, load_semantic

log = logging.getLogger(__name__)

TIMELINE = "sample"
TP_RGB, FP_RGB, GT_RGB = (40, 200, 60), (230, 40, 40), (255, 200, 0)
MATCH_IOU = 0.5
_BEV_HEIGHT_M = 0.1  # above the town map, so that the two ground rasters do not z-fight
Progress = Callable[[int, int], None]


class ViewerMissing(UserError):
    """The Rerun SDK is not installed."""


def _rerun() -> Any:
    try:
        import rerun
    except ImportError:
        raise ViewerMissing("cpuav view needs the Rerun SDK: pip install -e '.[viewer]'") from None
    return rerun


# --------------------------------------------------------------------------- predictions
@dataclass(frozen=True, eq=False)
class Detections:
    """One ego's detections at one sample: boxes <float: n, 7> (x, y, z, w, l, h, yaw) global."""

    boxes: np.ndarray
    names: list[str]
    scores: np.ndarray


def read_predictions(path: str | Path) -> dict[str, dict[int, Detections]]:
    """``{sample_token: {ego: Detections}}`` of a nuScenes detection-results file whose boxes
    carry an ``ego`` field (``{"meta": ..., "results": {token: [box, ...]}}``), in our frame
    (:func:`devkit.layouts.predictions_in_ours`).

    :raises DatasetError: not such a file.
    """
    try:
        results = layouts.predictions_in_ours(json.loads(Path(path).read_text(encoding="utf-8")))
        out: dict[str, dict[int, Detections]] = {}
        for token, boxes in results.items():
            by_ego: dict[int, list[dict]] = {}
            for box in boxes:
                by_ego.setdefault(int(box["ego"]), []).append(box)
            out[token] = {ego: _detections(rows) for ego, rows in by_ego.items()}
        return out
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise DatasetError(f"{path}: not a detection-results file with ego fields: {e}") from e


def _detections(rows: list[dict[str, Any]]) -> Detections:
    boxes = [
        [*r["translation"], *r["size"], geometry.quat_yaw(np.asarray(r["rotation"], float))]
        for r in rows
    ]
    return Detections(
        boxes=np.array(boxes, dtype=np.float64).reshape(-1, 7),
        names=[str(r["detection_name"]) for r in rows],
        scores=np.array([float(r["detection_score"]) for r in rows]),
    )


def true_positives(det: Detections, gt_boxes: np.ndarray, gt_names: list[str]) -> np.ndarray:
    """<bool: n> whether each detection matches a GT box of its class at BEV IoU >= 0.5."""
    tp = np.zeros(len(det.names), dtype=bool)
    for name in set(det.names):
        mine = np.array([n == name for n in det.names])
        theirs = np.array([n == name for n in gt_names], dtype=bool)
        iou = evaluate.bev_iou(det.boxes[mine], gt_boxes[theirs].reshape(-1, 7))
        tp[mine] = evaluate.greedy_assign(iou, det.scores[mine], MATCH_IOU) >= 0
    return tp


# --------------------------------------------------------------------------- logging
class _FlightLogger:
    """Logs one flight of ``ds`` into the recording ``rec``."""

    def __init__(self, rr: Any, rec: Any, ds: CoUAVs, scene: str):
        self.rr, self.rec, self.ds, self.scene = rr, rec, ds, scene
        self.tracks: dict[int, list[list[float]]] = {}

    def static(self) -> None:
        rr = self.rr
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        classes = [
            rr.AnnotationInfo(id=c.id, label=c.name, color=c.color) for c in schema.SEMANTIC_CLASSES
        ]
        self.rec.log("world", rr.AnnotationContext(classes), static=True)
        self._town()

    def _town(self) -> None:
        flight = self.ds.flight(self.scene)
        record = next((m for m in self.ds.nusc.map if flight.log_token in m["log_tokens"]), None)
        if record is None or "extent_m" not in record:
            log.info("no town map of %s to show", self.scene)
            return
        with Image.open(self.ds.resolve(record["filename"])) as im:
            rgb = np.asarray(im.convert("RGB"))
        half = float(record["extent_m"]) / 2
        # north_up raster: row 0 = north (+y), column 0 = west (-x).
        corners = [(-half, half), (half, half), (half, -half), (-half, -half)]
        self._ground_mesh("world/town/map", corners, rgb, 0.0)
        ring = [[x, y, 0.0] for x, y in (*corners, corners[0])]
        self.rec.log("world/town/footprint", self.rr.LineStrips3D([ring]), static=True)

    def _ground_mesh(
        self, path: str, corners: list[tuple[float, float]], rgb: np.ndarray, z: float, static=True
    ) -> None:
        """A textured quad: ``corners`` = the image's top-left, top-right, bottom-right,
        bottom-left in the entity's frame."""
        self.rec.log(
            path,
            self.rr.Mesh3D(
                vertex_positions=[[x, y, z] for x, y in corners],
                triangle_indices=[[0, 1, 2], [0, 2, 3]],
                vertex_texcoords=[[0, 0], [1, 0], [1, 1], [0, 1]],
                albedo_texture=rgb,
            ),
            static=static,
        )

    def sample(self, index: int, token: str, detections: dict[int, Detections] | None) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time_sequence(TIMELINE, index)
        rec.set_time_seconds("time", self.ds.nusc.get("sample", token)["timestamp"] * 1e-6)
        for agent in self.ds.agents(token):
            self._agent(token, agent)
        gt = self._boxes(token)
        for ego, det in (detections or {}).items():
            tp = true_positives(det, *gt)
            rec.log(
                f"world/predictions/ego_{ego}",
                rr.Boxes3D(
                    centers=det.boxes[:, :3],
                    half_sizes=det.boxes[:, [4, 3, 5]] / 2,
                    quaternions=[_xyzw(geometry.yaw_quat(y)) for y in det.boxes[:, 6]],
                    colors=[TP_RGB if t else FP_RGB for t in tp],
                    labels=[f"{n} {s:.2f}" for n, s in zip(det.names, det.scores, strict=True)],
                ),
                rr.AnyValues(score=det.scores, true_positive=tp),
            )

    def _agent(self, token: str, agent: Any) -> None:
        rr, rec = self.rr, self.rec
        base = f"world/uav_{agent.uav}"
        pose = agent.ego_to_global
        rec.log(base, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        track = self.tracks.setdefault(agent.uav, [])
        track.append(pose[:3, 3].tolist())
        rec.log(f"world/trajectories/uav_{agent.uav}", rr.LineStrips3D([track]))
        for view in agent.cameras.values():
            path = f"{base}/{view.channel}"
            rec.log(
                path,
                rr.Transform3D(translation=view.cam_to_ego[:3, 3], mat3x3=view.cam_to_ego[:3, :3]),
            )
            rec.log(
                path,
                rr.Pinhole(
                    image_from_camera=view.intrinsic,
                    resolution=[view.width, view.height],
                    camera_xyz=rr.ViewCoordinates.RDF,
                ),
            )
            rec.log(f"{path}/rgb", rr.EncodedImage(path=view.image_path))
            if view.semantic_path.is_file():
                rec.log(f"{path}/semantic", rr.SegmentationImage(load_semantic(view.semantic_path)))
            if view.depth_path.is_file():
                rec.log(f"{path}/depth", rr.DepthImage(load_depth(view.depth_path), meter=1.0))
        if "BEV semantic maps" not in self.ds.unavailable:
            self._bev(token, agent.uav)

    def _bev(self, token: str, uav: int) -> None:
        bev = self.ds.bev_map(token, uav)
        lut = np.zeros((256, 3), dtype=np.uint8)
        for c in self.ds.bev_table["classes"]:
            lut[int(c["id"])] = c["color"]
        path = f"world/bev/uav_{uav}"
        pose = bev.bev_to_global
        self.rec.log(path, self.rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        half = bev.classes.shape[0] * bev.resolution_m / 2
        # forward_left raster: row 0 = forward (+x), column 0 = left (+y).
        corners = [(half, half), (half, -half), (-half, -half), (-half, half)]
        self._ground_mesh(f"{path}/map", corners, lut[bev.classes], _BEV_HEIGHT_M, static=False)

    def _boxes(self, token: str) -> tuple[np.ndarray, list[str]]:
        """Log the sample's GT boxes; returns them <n, 7> (global) with their categories."""
        rr, boxes = self.rr, self.ds.boxes(token)
        instance = {r["token"]: k for k, r in enumerate(self.ds.nusc.instance)}
        ids = [instance[b.instance_token] for b in boxes]
        velocity = np.array([self.ds.nusc.box_velocity(b.token) for b in boxes]).reshape(-1, 3)
        velocity = np.nan_to_num(velocity)
        centres = np.array([b.center for b in boxes]).reshape(-1, 3)
        self.rec.log(
            "world/boxes",
            rr.Boxes3D(
                centers=centres,
                half_sizes=[b.wlh[[1, 0, 2]] / 2 for b in boxes],
                quaternions=[_xyzw(b.orientation.elements) for b in boxes],
                colors=[GT_RGB] * len(boxes),
                labels=[
                    f"{b.name} #{i} vis {b.visibility_token}"
                    for b, i in zip(boxes, ids, strict=True)
                ],
            ),
            rr.AnyValues(
                category=[b.name for b in boxes],
                instance_id=ids,
                visibility=[b.visibility_token for b in boxes],
                velocity_x=velocity[:, 0],
                velocity_y=velocity[:, 1],
                velocity_z=velocity[:, 2],
            ),
        )
        self.rec.log("world/velocity", rr.Arrows3D(origins=centres, vectors=velocity))
        as_array = np.array(
            [[*b.center, *b.wlh, geometry.quat_yaw(b.orientation.elements)] for b in boxes]
        ).reshape(-1, 7)
        return as_array, [b.name for b in boxes]


def _xyzw(q: np.ndarray) -> list[float]:
    """[w, x, y, z] -> Rerun's [x, y, z, w]."""
    w, x, y, z = (float(v) for v in q)
    return [x, y, z, w]


# --------------------------------------------------------------------------- entry point
def view(
    dataroot: str | Path,
    scene: str | None = None,
    predictions: str | Path | None = None,
    out: str | Path | None = None,
    *,
    version: str | None = None,
    layout: str | None = None,
    serve: bool = False,
    on_progress: Progress | None = None,
) -> Path | None:
    """Log flight ``scene`` (default: the first) to ``out`` (a ``.rrd`` file, written
    atomically), else to a spawned native viewer, or with ``serve`` to Rerun's web viewer.

    :returns: ``out`` when given.
    :raises ViewerMissing: the Rerun SDK is not installed.
    :raises DatasetError: a bad dataset, scene or predictions file.
    """
    rr = _rerun()
    ds = CoUAVs(dataroot, version, layout=layout)
    scene = scene or ds.flights[0].name
    tokens = ds.samples(scene)
    detections = read_predictions(predictions) if predictions is not None else {}
    rec = rr.new_recording("cpuav", recording_id=f"{ds.dataroot}:{ds.version}:{scene}")
    if out is not None:
        with io.atomic_path(out) as tmp:
            rec.save(tmp)
            _log(rr, rec, ds, scene, tokens, detections, on_progress)
            rec.flush(blocking=True)
            rec.disconnect()
        return Path(out)
    if serve:
        rr.serve_web(open_browser=False, recording=rec)
    else:
        _spawn(rec)
    _log(rr, rec, ds, scene, tokens, detections, on_progress)
    return None


def _spawn(rec: Any) -> None:
    """Start the native viewer, found beside this interpreter too (``.venv/bin/rerun``, which an
    unactivated ``.venv/bin/cpuav`` has not on its PATH)."""
    headless = not any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))
    if sys.platform.startswith("linux") and headless:
        raise ViewerMissing(
            "no display to open the Rerun viewer on; write a file with --out F.rrd or serve the "
            "web viewer with --serve"
        )
    here = str(Path(sys.executable).parent)
    if here not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = os.pathsep.join([here, os.environ.get("PATH", "")])
    try:
        rec.spawn()
    except RuntimeError as e:
        first = str(e).strip().splitlines()[0]
        raise ViewerMissing(
            f"cannot start the Rerun viewer ({first}); write a file with --out F.rrd or serve the "
            "web viewer with --serve"
        ) from None


def _log(rr, rec, ds, scene, tokens, detections, on_progress) -> None:
    logger = _FlightLogger(rr, rec, ds, scene)
    logger.static()
    for index, token in enumerate(tokens):
        logger.sample(index, token, detections.get(token))
        if on_progress is not None:
            on_progress(index + 1, len(tokens))
