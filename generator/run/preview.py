"""Preview of one generated sample: RGB and semantic mosaics of all rig cameras and a town map.

``write_preview`` renders sample 0 (t = 0) of the first flight of a config and writes
``rgb_mosaic.png``, ``semantic_mosaic.png`` and ``town_map.png``. With two or more appearance presets
it also writes ``appearance_mosaic.png``: the same two views under each preset.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np

from coperception_uavs.core import config, drawing, geometry, schema
from coperception_uavs.core.config import GenerationConfig
from coperception_uavs.core.drawing import LegendEntry
from coperception_uavs.core.io import atomic_path
from generator.render.renderer import CameraFrame, SceneRenderer
from generator.render.world import World, build_world
from generator.scene.flight import FlightScene, prepare_flight
from generator.scene.rig import Camera

log = logging.getLogger(__name__)

_TILE_W = 320  # mosaic tile width in pixels (tiles keep the camera's aspect ratio)
_LABEL_W, _HEADER_H = 70, 28
_MAP_PX = 1000  # town map size in pixels
_FOOTPRINT_MAX_M = 250.0  # rays above the horizon (or reaching farther) are clipped here
_FONT = cv2.FONT_HERSHEY_SIMPLEX
#: The legend of every semantic class.
_CLASS_LEGEND = tuple(LegendEntry(c.name, c.color) for c in schema.SEMANTIC_CLASSES)


def build_scene_world(cfg: GenerationConfig, scene: FlightScene, t: float = 0.0) -> World:
    """Compile the flight's world and put it in its state at time ``t``."""
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render, scene.look
    )
    world.set_state(scene.traffic.state(t), *scene.swarm.poses(t))
    return world


def write_preview(
    cfg: GenerationConfig,
    seed: int,
    out_dir: str | os.PathLike,
    on_progress: Callable[[int, int], object] | None = None,
    presets: Sequence[str] = (),
) -> list[Path]:
    """Render sample 0 of the first flight of ``cfg``; return the written PNG paths.

    With ``presets`` (appearance presets), the mosaics show the first of them, and with two or
    more ``appearance_mosaic.png`` shows the same views under each. ``on_progress(done, total)``
    is called after each camera is rendered.
    """
    if presets:
        cfg = _with_preset(cfg, presets[0])
    scene = prepare_flight(cfg, seed, config.flight_plan(cfg)[0])
    world = build_scene_world(cfg, scene, scene.times_s[0])
    frames: dict[str, CameraFrame] = {}
    with SceneRenderer(world) as renderer:
        for channel in world.camera_names:
            frames[channel] = renderer.render(channel, passes=("rgb", "segmentation"))
            if on_progress is not None:
                on_progress(len(frames), len(world.camera_names))
    out = Path(out_dir)
    palette = _palette()
    images = {
        "rgb_mosaic.png": _mosaic(world, {c: f.rgb for c, f in frames.items()}),
        "semantic_mosaic.png": drawing.with_legend(
            _mosaic(world, {c: palette[f.semantic] for c, f in frames.items()}), _CLASS_LEGEND
        ),
        "town_map.png": _town_map(world, scene, palette),
    }
    paths = []
    if len(presets) > 1:
        images["appearance_mosaic.png"] = appearance_mosaic(cfg, seed, presets)
    for name, image in images.items():
        paths.append(out / name)
        _write_png(paths[-1], image)
    log.info("preview of %s (seed %d) written to %s", scene.spec.name, seed, out)
    return paths


def _with_preset(cfg: GenerationConfig, preset: str) -> GenerationConfig:
    return dataclasses.replace(cfg, appearance=dataclasses.replace(cfg.appearance, preset=preset))


#: The views of :func:`appearance_mosaic`: one oblique and one nadir camera of UAV 0.
_LOOK_CHANNELS = (schema.channel_name("FRONT", 0), schema.channel_name("BOTTOM", 0))


def appearance_mosaic(cfg: GenerationConfig, seed: int, presets: Sequence[str]) -> np.ndarray:
    """<uint8: H, W, 3> RGB: sample 0 of the first flight under each appearance preset, one
    column per preset (labelled), one row per view of :data:`_LOOK_CHANNELS`."""
    columns = []
    for name in presets:
        preset_cfg = _with_preset(cfg, name)
        scene = prepare_flight(preset_cfg, seed, config.flight_plan(preset_cfg)[0])
        world = build_scene_world(preset_cfg, scene, scene.times_s[0])
        with SceneRenderer(world) as renderer:
            tiles = [renderer.render(c, passes=("rgb",)).rgb for c in _LOOK_CHANNELS]
        cam = world.rig[0]
        size = (_TILE_W, round(_TILE_W * cam.height / cam.width))
        column = np.concatenate(
            [np.full((_HEADER_H, _TILE_W, 3), 255, dtype=np.uint8)]
            + [cv2.resize(t, size, interpolation=cv2.INTER_AREA) for t in tiles]
        )
        label = name if name != "random" else f"random ({scene.look.preset})"
        _text(column, label, (8, _HEADER_H - 8))
        columns.append(column)
    return np.concatenate(columns, axis=1)


# --------------------------------------------------------------------------- mosaics
def _palette() -> np.ndarray:
    """Semantic id → RGB <uint8: 256, 3>."""
    return np.array(schema.palette(schema.SEMANTIC_CLASSES), dtype=np.uint8).reshape(256, 3)


def _mosaic(world: World, images: dict[str, np.ndarray]) -> np.ndarray:
    """Grid <uint8: H, W, 3> RGB: one row per UAV, one column per direction, labelled."""
    cam = world.rig[0]
    tile_h = round(_TILE_W * cam.height / cam.width)
    rows, cols = world.num_uavs, len(world.rig)
    canvas = np.full((_HEADER_H + rows * tile_h, _LABEL_W + cols * _TILE_W, 3), 255, dtype=np.uint8)
    for j, camera in enumerate(world.rig):
        _text(canvas, camera.direction, (_LABEL_W + j * _TILE_W + 8, _HEADER_H - 8))
        for k in range(rows):
            tile = cv2.resize(
                images[schema.channel_name(camera.direction, k)],
                (_TILE_W, tile_h),
                interpolation=cv2.INTER_AREA,
            )
            y0, x0 = _HEADER_H + k * tile_h, _LABEL_W + j * _TILE_W
            canvas[y0 : y0 + tile_h, x0 : x0 + _TILE_W] = tile
    for k in range(rows):
        _text(canvas, f"UAV {k}", (6, _HEADER_H + k * tile_h + tile_h // 2))
    return canvas


def _text(image: np.ndarray, text: str, origin: tuple[int, int], scale: float = 0.55) -> None:
    cv2.putText(image, text, origin, _FONT, scale, (0, 0, 0), 1, cv2.LINE_AA)


# --------------------------------------------------------------------------- town map
def _town_map(world: World, scene: FlightScene, palette: np.ndarray) -> np.ndarray:
    """Top-down semantic map <uint8: P, P, 3> RGB with vehicles, UAVs and camera footprints,
    over a legend of the classes it shows and each UAV's footprints."""
    town = scene.town
    grid = geometry.Grid(town.extent_m, town.extent_m / _MAP_PX, "north_up")
    raster = town.semantic_raster(grid.m_per_cell)
    canvas = np.ascontiguousarray(palette[raster])
    to_px = _map_projector(grid)
    states = scene.traffic.state(scene.times_s[0])
    for vehicle, xy, yaw in zip(scene.traffic.vehicles, states.xy, states.yaw, strict=True):
        polygon = geometry.bev_box_polygon(xy, vehicle.size[1], vehicle.size[0], float(yaw))
        colour = tuple(int(255 * v) for v in vehicle.rgba[:3])
        cv2.fillPoly(canvas, [to_px(polygon)], colour, cv2.LINE_AA)
        cv2.polylines(canvas, [to_px(polygon)], True, (0, 0, 0), 1, cv2.LINE_AA)
    positions, quaternions = scene.swarm.poses(scene.times_s[0])
    centres = [tuple(int(v) for v in to_px(p[None, :2])[0]) for p in positions]
    for k, (position, quaternion) in enumerate(zip(positions, quaternions, strict=True)):
        body_to_global = geometry.make_transform(quaternion, position)
        for camera in world.rig:
            footprint = camera_footprint(camera, body_to_global @ camera.cam_to_body)
            drawing.outlined_polyline(canvas, to_px(footprint), drawing.uav_colour(k), 2, True)
    for k, centre in enumerate(centres):  # over every footprint
        cv2.circle(canvas, centre, 7, drawing.uav_colour(k), -1, cv2.LINE_AA)
        cv2.circle(canvas, centre, 7, drawing.OUTLINE, 1, cv2.LINE_AA)
    for k, centre in enumerate(centres):
        drawing.label(canvas, f"UAV {k}", centre)
    uavs = [
        LegendEntry(f"UAV {k} footprints", drawing.uav_colour(k), "line")
        for k in range(len(centres))
    ]
    shown = set(np.unique(raster).tolist())  # vehicles are drawn in their own colours
    classes = [LegendEntry(c.name, c.color) for c in schema.SEMANTIC_CLASSES if c.id in shown]
    return drawing.with_legend(canvas, [*classes, *uavs])


def _map_projector(grid: geometry.Grid) -> Callable[[np.ndarray], np.ndarray]:
    def to_px(xy: np.ndarray) -> np.ndarray:
        """Global xy <float: n, 2> → map pixels <int32: n, 2> (x = column, y = row)."""
        return grid.to_cells(xy)[:, ::-1].round().astype(np.int32)

    return to_px


def camera_footprint(
    camera: Camera, cam_to_global: np.ndarray, samples_per_edge: int = 8
) -> np.ndarray:
    """Ground polygon <float: 4·s, 2> seen by a rig camera (:func:`geometry.ground_footprint`)."""
    return geometry.ground_footprint(
        camera.intrinsic,
        camera.width,
        camera.height,
        cam_to_global,
        samples_per_edge,
        _FOOTPRINT_MAX_M,
    )


def _write_png(path: Path, rgb: np.ndarray) -> None:
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    with atomic_path(path) as tmp:
        tmp.write_bytes(encoded.tobytes())
