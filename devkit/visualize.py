"""Headless figures of a dataset: camera mosaics with 3D boxes, BEV panels, flight maps, videos.

Everything is drawn with OpenCV on RGB arrays and written atomically (:mod:`coperception_uavs.core.io`).
The projections (boxes into images, ground footprints of cameras, BEV and town-map pixels) are
pure functions of arrays; the ``render_*``/``preview_*`` functions do the I/O.
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.detection.data_classes import DetectionBox
from nuscenes.utils.data_classes import Box
from nuscenes.utils.geometry_utils import view_points
from PIL import Image
from pyquaternion import Quaternion

from coperception_uavs.core import drawing, geometry, io, schema
from coperception_uavs.core.drawing import LegendEntry
from coperception_uavs.core.errors import DatasetError
from devkit import layouts
from devkit.dataset import CameraView, CoUAVs, load_image, load_semantic

GT_RGB = (40, 230, 40)
PRED_RGB = (255, 40, 40)
#: MP4 codecs by preference: H.264 (what browsers play) where the installed OpenCV's FFmpeg has
#: an encoder for it, else MPEG-4 Part 2 (the opencv-python wheels ship no H.264 encoder).
MP4_FOURCCS = ("avc1", "mp4v")
VIDEO_FPS = 2.0
TILE_W = 400  # widest mosaic tile; larger cameras are shrunk
BEV_PANEL_PX = 768
FOOTPRINT_MAX_M = 250.0  # camera rays above the horizon (or reaching farther) stop here
_NEAR_M = 0.1
_LABEL_W, _HEADER_H = 70, 28
_FONT = cv2.FONT_HERSHEY_SIMPLEX
#: The 12 edges of a box in nuscenes-devkit ``Box.corners()`` order.
BOX_EDGES = (
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 0),
    (4, 5),
    (5, 6),
    (6, 7),
    (7, 4),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
)
_BOTTOM = [2, 3, 7, 6]  # bottom-face corners, in polygon order


# --------------------------------------------------------------------------- pure projections
def project_box_edges(corners_cam: np.ndarray, k: np.ndarray) -> list[np.ndarray]:
    """Image segments <float: 2, 2> of a box's edges, clipped at the camera's near plane.

    :param corners_cam: <float: 3, 8> box corners in the camera frame (OpenCV axes).
    :param k: <float: 3, 3> camera matrix.
    """
    segments = []
    for i, j in BOX_EDGES:
        a, b = corners_cam[:, i], corners_cam[:, j]
        if a[2] < _NEAR_M and b[2] < _NEAR_M:
            continue
        if a[2] < _NEAR_M or b[2] < _NEAR_M:
            t = (_NEAR_M - a[2]) / (b[2] - a[2])
            cut = a + t * (b - a)
            a, b = (cut, b) if a[2] < _NEAR_M else (a, cut)
        segments.append(view_points(np.stack([a, b], axis=1), k, normalize=True)[:2].T)
    return segments


def camera_footprint(
    k: np.ndarray, width: int, height: int, cam_to_global: np.ndarray, per_edge: int = 8
) -> np.ndarray:
    """Ground polygon <float: 4·e, 2> seen by a camera (:func:`geometry.ground_footprint`)."""
    return geometry.ground_footprint(k, width, height, cam_to_global, per_edge, FOOTPRINT_MAX_M)


def bev_pixels(points: np.ndarray, ego_to_global: np.ndarray, grid: geometry.Grid) -> np.ndarray:
    """Pixel coordinates <float: n, 2> (column, row) of global points <float: n, 2|3> on a BEV map.

    The map is ``grid`` (layout ``"forward_left"``) in the BEV frame of the UAV pose
    ``ego_to_global`` <4, 4> (:func:`geometry.bev_to_global`): row 0 is the forward (+x) edge,
    column 0 the left (+y) edge (docs/dataset_format.md). Heights do not matter in that frame.
    """
    local = geometry.global_to_bev_points(ego_to_global, np.asarray(points, dtype=float)[:, :2])
    return grid.to_cells(local)[:, ::-1]


def map_pixels(xy: np.ndarray, grid: geometry.Grid) -> np.ndarray:
    """Town-map pixel coordinates <float: n, 2> (column, row) of global xy <float: n, 2>.

    ``grid``: the map raster, layout ``"north_up"`` (row 0 north, column 0 west).
    """
    return grid.to_cells(xy)[:, ::-1]


def class_legend(classes: Sequence[dict[str, Any]], shown: np.ndarray | None = None) -> list:
    """A legend entry per class of ``[{id, name, color}]`` records (bev_map.json,
    semantic.json); with ``shown`` (class ids), only the classes among them."""
    present = None if shown is None else set(np.unique(shown).tolist())
    return [
        LegendEntry(c["name"], tuple(c["color"]))
        for c in classes
        if present is None or int(c["id"]) in present
    ]


def palette_lut(classes: Sequence[dict[str, Any]]) -> np.ndarray:
    """Class id -> RGB <uint8: 256, 3> from ``[{id, color}]`` records (bev_map.json, semantic.json)."""
    lut = np.zeros((256, 3), dtype=np.uint8)
    for c in classes:
        lut[int(c["id"])] = c["color"]
    return lut


# --------------------------------------------------------------------------- predictions
def load_predictions(path: str | os.PathLike) -> dict[str, list[Box]]:
    """Global boxes per sample token of a nuScenes detection-results file (``{"meta": ...,
    "results": {sample_token: [box, ...]}}``, what ``cpuav evaluate`` writes), read with
    nuscenes-devkit's own ``EvalBoxes.deserialize(..., DetectionBox)``: every box needs
    ``sample_token``, ``translation``, ``size``, ``rotation``, ``velocity``, a nuScenes
    ``detection_name`` (``car``, ...), ``detection_score`` and ``attribute_name``. Boxes in the
    frame of the layout that ``meta.layout`` names (default ours) are returned in ours."""
    try:
        results = layouts.predictions_in_ours(json.loads(Path(path).read_text(encoding="utf-8")))
        boxes = EvalBoxes.deserialize(results, DetectionBox)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, AssertionError) as e:
        reason = str(e) or type(e).__name__
        raise DatasetError(f"{path}: not a nuScenes detection results file: {reason}") from e
    return {
        token: [
            Box(
                b.translation,
                b.size,
                Quaternion(b.rotation),
                name=b.detection_name,
                score=b.detection_score,
            )
            for b in boxes[token]
        ]
        for token in boxes.sample_tokens
    }


# --------------------------------------------------------------------------- drawing
def _px(points: np.ndarray) -> np.ndarray:
    return np.round(points).astype(np.int32)


def _text(
    image: np.ndarray, text: str, origin: tuple[int, int], scale: float = 0.55, rgb=(0, 0, 0)
) -> None:
    cv2.putText(image, text, origin, _FONT, scale, rgb, 1, cv2.LINE_AA)


def draw_boxes(
    image: np.ndarray, boxes: Sequence[Box], global_to_cam: np.ndarray, k: np.ndarray, rgb
) -> None:
    """Draw global ``boxes`` into a camera image <uint8: H, W, 3> in place."""
    thickness = max(1, round(image.shape[1] / TILE_W))  # one pixel once shrunk into the mosaic
    for box in boxes:
        corners = geometry.transform_points(global_to_cam, box.corners().T).T
        for seg in project_box_edges(corners, k):
            a, b = _px(np.clip(seg, -1e5, 1e5))
            cv2.line(image, tuple(a), tuple(b), rgb, thickness, cv2.LINE_AA)


def _camera_tile(
    ds: CoUAVs, view: CameraView, gt: Sequence[Box], preds: Sequence[Box]
) -> np.ndarray:
    """A camera image with the boxes visible in it (image_annotations.json) and all predictions."""
    image = load_image(view.image_path)
    visible = {r["sample_annotation_token"] for r in ds.image_annotations(view.sample_data_token)}
    to_cam = geometry.invert_transform(view.cam_to_global)
    draw_boxes(image, [b for b in gt if b.token in visible], to_cam, view.intrinsic, GT_RGB)
    draw_boxes(image, preds, to_cam, view.intrinsic, PRED_RGB)
    return image


def mosaic(tiles: dict[tuple[int, str], np.ndarray], uavs: Sequence[int]) -> np.ndarray:
    """Grid <uint8: H, W, 3> of ``tiles[(uav, direction)]``: a row per UAV, a column per direction."""
    first = next(iter(tiles.values()))
    tile_w = min(TILE_W, first.shape[1])
    tile_h = round(tile_w * first.shape[0] / first.shape[1])
    cols = len(schema.DIRECTIONS)
    canvas = np.full((_HEADER_H + len(uavs) * tile_h, _LABEL_W + cols * tile_w, 3), 255, np.uint8)
    for j, direction in enumerate(schema.DIRECTIONS):
        _text(canvas, direction, (_LABEL_W + j * tile_w + 8, _HEADER_H - 8))
        for i, uav in enumerate(uavs):
            tile = tiles.get((uav, direction))
            if tile is not None:
                y0, x0 = _HEADER_H + i * tile_h, _LABEL_W + j * tile_w
                canvas[y0 : y0 + tile_h, x0 : x0 + tile_w] = cv2.resize(
                    tile, (tile_w, tile_h), interpolation=cv2.INTER_AREA
                )
    for i, uav in enumerate(uavs):
        _text(canvas, f"UAV {uav}", (6, _HEADER_H + i * tile_h + tile_h // 2))
    return canvas


def sample_mosaic(ds: CoUAVs, sample_token: str, preds: Sequence[Box] = ()) -> np.ndarray:
    """All camera views of a sample with visible ground-truth (green) and predicted (red) 3D boxes."""
    gt = ds.boxes(sample_token)
    agents = ds.agents(sample_token)
    tiles = {
        (a.uav, d): _camera_tile(ds, v, gt, preds) for a in agents for d, v in a.cameras.items()
    }
    return mosaic(tiles, [a.uav for a in agents])


def bev_panel(ds: CoUAVs, sample_token: str, preds: Sequence[Box] = ()) -> np.ndarray:
    """The first UAV's BEV semantic map with boxes, every UAV and its cameras' ground footprints,
    over a legend of the classes shown, the boxes and each UAV's footprints."""
    agents = ds.agents(sample_token)
    bev = ds.bev_map(sample_token, agents[0].uav)
    lut = palette_lut(ds.bev_table["classes"])
    scale = max(1, BEV_PANEL_PX // bev.classes.shape[0])
    canvas = np.ascontiguousarray(np.repeat(np.repeat(lut[bev.classes], scale, 0), scale, 1))
    grid = geometry.Grid(bev.classes.shape[0] * bev.resolution_m, bev.resolution_m / scale)
    ego_to_global = agents[0].ego_to_global

    def px(points: np.ndarray) -> np.ndarray:
        return _px(bev_pixels(points, ego_to_global, grid))

    for agent in agents:
        for view in agent.cameras.values():
            footprint = camera_footprint(
                view.intrinsic, view.width, view.height, view.cam_to_global
            )
            drawing.outlined_polyline(canvas, px(footprint), drawing.uav_colour(agent.uav), 2, True)
    drawn = [(ds.boxes(sample_token), GT_RGB), (preds, PRED_RGB)]
    for boxes, rgb in drawn:
        for box in boxes:
            bottom = box.corners()[:, _BOTTOM].T
            cv2.polylines(canvas, [px(bottom)], True, rgb, 2, cv2.LINE_AA)
            front = bottom[:2].mean(axis=0)  # corners 2 and 3 are the front bottom edge
            cv2.line(canvas, *map(tuple, px(np.stack([box.center, front]))), rgb, 2, cv2.LINE_AA)
    centres = [tuple(px(agent.ego_to_global[None, :3, 3])[0]) for agent in agents]
    for agent, centre in zip(agents, centres, strict=True):
        cv2.circle(canvas, centre, 7, drawing.uav_colour(agent.uav), -1, cv2.LINE_AA)
        cv2.circle(canvas, centre, 7, drawing.OUTLINE, 1, cv2.LINE_AA)
    for agent, centre in zip(agents, centres, strict=True):  # over every line and marker
        drawing.label(canvas, f"UAV {agent.uav}", centre)
    legend = [
        *class_legend(ds.bev_table["classes"], bev.classes),
        LegendEntry("ground truth", GT_RGB, "line"),
        *([LegendEntry("prediction", PRED_RGB, "line")] if len(preds) else []),
        *(
            LegendEntry(f"UAV {a.uav} footprints", drawing.uav_colour(a.uav), "line")
            for a in agents
        ),
    ]
    return drawing.with_legend(canvas, legend, f"BEV of UAV {agents[0].uav}:")


def flight_overview(ds: CoUAVs, scene_name: str) -> np.ndarray:
    """The flight on its town map: UAV trajectories, first (circle) and last (square) positions,
    over a legend of the classes the map shows and each UAV's colour."""
    flight = ds.flight(scene_name)
    record = next((m for m in ds.nusc.map if flight.log_token in m["log_tokens"]), None)
    if record is None:
        raise DatasetError(f"no map record lists the log of {scene_name}")
    with Image.open(ds.resolve(record["filename"])) as im:
        canvas = np.array(im.convert("RGB"))
    grid = geometry.Grid(float(record["extent_m"]), float(record["resolution_m"]), "north_up")
    tracks: dict[int, list[np.ndarray]] = {}
    for token in ds.samples(scene_name):
        for agent in ds.agents(token):
            tracks.setdefault(agent.uav, []).append(agent.ego_to_global[:2, 3])
    colours = {int(c["id"]): tuple(c["color"]) for c in ds.semantic_classes}
    shown = np.array([i for i, rgb in colours.items() if (canvas == rgb).all(axis=-1).any()])
    ends = []
    for uav, xy in tracks.items():
        rgb = drawing.uav_colour(uav)
        line = _px(map_pixels(np.array(xy), grid))
        drawing.outlined_polyline(canvas, line, rgb, 3)
        cv2.circle(canvas, tuple(line[0]), 6, rgb, -1, cv2.LINE_AA)
        cv2.circle(canvas, tuple(line[0]), 6, drawing.OUTLINE, 1, cv2.LINE_AA)
        cv2.rectangle(canvas, tuple(line[-1] - 5), tuple(line[-1] + 5), rgb, -1)
        cv2.rectangle(canvas, tuple(line[-1] - 5), tuple(line[-1] + 5), drawing.OUTLINE, 1)
        ends.append((uav, tuple(int(v) for v in line[0])))
    for uav, start in ends:  # over every track
        drawing.label(canvas, f"UAV {uav}", start)
    legend = [
        *class_legend(ds.semantic_classes, shown),
        *(LegendEntry(f"UAV {uav}", drawing.uav_colour(uav), "line") for uav in tracks),
    ]
    title = f"{scene_name} ({flight.town}, {flight.formation}, {flight.altitude_m:g} m); tracks"
    return drawing.with_legend(canvas, legend, f"{title} from circle to square:")


# --------------------------------------------------------------------------- writing
def write_png(path: Path, rgb: np.ndarray) -> Path:
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    io.write_bytes(path, encoded.tobytes())
    return path


@functools.cache
def mp4_fourcc() -> str:
    """The first of :data:`MP4_FOURCCS` that the installed OpenCV writes, probed by writing a
    one-frame video (with OpenCV's log silenced: a missing encoder is an expected answer)."""
    level = cv2.getLogLevel()
    cv2.setLogLevel(0)  # silent
    try:
        with tempfile.TemporaryDirectory() as folder:
            for fourcc in MP4_FOURCCS[:-1]:
                if _writes_mp4(Path(folder) / f"{fourcc}.mp4", fourcc):
                    return fourcc
    finally:
        cv2.setLogLevel(level)
    return MP4_FOURCCS[-1]


def _writes_mp4(path: Path, fourcc: str) -> bool:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), VIDEO_FPS, (16, 16))
    opened = writer.isOpened()
    if opened:
        writer.write(np.zeros((16, 16, 3), np.uint8))
    writer.release()
    return opened and path.is_file() and path.stat().st_size > 0


def write_video(path: Path, frames: Sequence[np.ndarray], fps: float = VIDEO_FPS) -> Path:
    """MP4 of RGB frames (padded to even sizes) in the codec of :func:`mp4_fourcc`, written
    atomically."""
    h, w = frames[0].shape[:2]
    size = (w + w % 2, h + h % 2)
    fourcc = mp4_fourcc()
    with io.atomic_path(path) as tmp:
        # OpenCV picks the container from the extension, so encode to a .mp4 name first.
        staging = tmp.with_name(tmp.name + ".mp4")
        writer = cv2.VideoWriter(str(staging), cv2.VideoWriter_fourcc(*fourcc), fps, size)
        try:
            if not writer.isOpened():
                raise RuntimeError(f"OpenCV cannot encode {fourcc} video to {path}")
            for frame in frames:
                padded = cv2.copyMakeBorder(
                    frame,
                    0,
                    size[1] - h,
                    0,
                    size[0] - w,
                    cv2.BORDER_CONSTANT,
                    value=(255, 255, 255),
                )
                writer.write(cv2.cvtColor(padded, cv2.COLOR_RGB2BGR))
            writer.release()
            os.replace(staging, tmp)
        finally:
            writer.release()
            staging.unlink(missing_ok=True)
    return path


def _out_dir(out_dir: str | os.PathLike) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"output folder {out} exists and is not a folder")
    return out


def first_scene(dataroot: str | os.PathLike, version: str | None = None) -> str:
    """Name of the first scene (flight) of the dataset."""
    return _first_scene(CoUAVs(dataroot, version))


def _first_scene(ds: CoUAVs) -> str:
    if not ds.nusc.scene:
        raise DatasetError(f"{ds.table_root} holds no scene")
    return ds.nusc.scene[0]["name"]


def render_scene(
    dataroot: str | os.PathLike,
    scene_name: str,
    out_dir: str | os.PathLike,
    predictions: str | os.PathLike | None = None,
    version: str | None = None,
) -> list[Path]:
    """Per sample: a view mosaic and a BEV panel; per flight: a map overview and an MP4 video.

    :param predictions: optional nuScenes detection-submission JSON; its boxes are drawn in red.
    :param version: the dataset version folder; needed only when DATAROOT holds several.
    :raises DatasetError: unknown scene (the message lists the available ones), unreadable files.
    """
    ds = CoUAVs(dataroot, version)
    names = [s["name"] for s in ds.nusc.scene]
    if scene_name not in names:
        raise DatasetError(
            f"no scene {scene_name!r} in {ds.table_root}; available: {', '.join(names)}"
        )
    preds = load_predictions(predictions) if predictions is not None else {}
    out = _out_dir(out_dir)
    paths, frames = [], []
    for i, token in enumerate(ds.samples(scene_name)):
        frames.append(sample_mosaic(ds, token, preds.get(token, ())))
        paths.append(write_png(out / f"{scene_name}_{i:03d}_views.png", frames[-1]))
        paths.append(
            write_png(
                out / f"{scene_name}_{i:03d}_bev.png", bev_panel(ds, token, preds.get(token, ()))
            )
        )
    paths.append(write_png(out / f"{scene_name}_overview.png", flight_overview(ds, scene_name)))
    paths.append(write_video(out / f"{scene_name}.mp4", frames))
    return paths


def preview_dataset(
    dataroot: str | os.PathLike, out_dir: str | os.PathLike, version: str | None = None
) -> list[Path]:
    """RGB, semantic and BEV mosaics of the first sample of the first flight (the semantic and
    BEV ones over a legend of their classes; each BEV map labelled with its UAV)."""
    ds = CoUAVs(dataroot, version)
    token = ds.samples(_first_scene(ds))[0]
    agents = ds.agents(token)
    uavs = [a.uav for a in agents]
    sem_lut = palette_lut(ds.semantic_classes)
    bev_lut = palette_lut(ds.bev_table["classes"])
    rgb = {(a.uav, d): load_image(v.image_path) for a in agents for d, v in a.cameras.items()}
    sem = {
        (a.uav, d): sem_lut[load_semantic(v.semantic_path)]
        for a in agents
        for d, v in a.cameras.items()
    }
    classes = [ds.bev_map(token, uav).classes for uav in uavs]
    bevs = [np.ascontiguousarray(bev_lut[c]) for c in classes]
    for uav, bev in zip(uavs, bevs, strict=True):
        drawing.label(bev, f"UAV {uav}", (0, 0), offset=(4, 4))
    gap = np.full((bevs[0].shape[0], 8, 3), 255, np.uint8)
    bev_row = np.concatenate([x for b in bevs for x in (b, gap)][:-1], axis=1)
    shown = np.concatenate([c.ravel() for c in classes])
    out = _out_dir(out_dir)
    semantic = drawing.with_legend(mosaic(sem, uavs), class_legend(ds.semantic_classes))
    bev_legend = class_legend(ds.bev_table["classes"], shown)
    return [
        write_png(out / "rgb_mosaic.png", mosaic(rgb, uavs)),
        write_png(out / "semantic_mosaic.png", semantic),
        write_png(out / "bev_maps.png", drawing.with_legend(bev_row, bev_legend)),
    ]
