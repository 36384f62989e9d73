"""One flight from scene to files: render every sample, annotate it, write pictures and records.

A worker builds the flight's world once, renders every sample with one renderer, writes the
pictures through a small thread pool (encoding overlaps rendering) and finally the flight's records
as a fragment under ``DATAROOT/.cpuav/flights/`` (the flight's 'done' mark).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from coperception_uavs import io
from coperception_uavs.config import FlightSpec, GenerationConfig
from coperception_uavs.geometry import make_transform
from generator.export import annotate, bev, encode, layout, records
from generator.export import nuscenes_writer as writer
from generator.render.renderer import SceneRenderer
from generator.render.world import build_world
from generator.scene.flight import FlightScene, prepare_flight
from generator.scene.town import Town


class _Writes:
    """Encodes and writes files on a thread pool, at most one sample behind the renderer."""

    def __init__(self, dataroot: Path, threads: int = 2):
        self._root = dataroot
        self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="cpuav-write")
        self._pending: list[Future] = []

    def submit(self, relpath: str, make_bytes: Callable[[], bytes]) -> None:
        self._pending.append(
            self._pool.submit(lambda: io.write_bytes(self._root / relpath, make_bytes()))
        )

    def drain(self) -> None:
        pending, self._pending = self._pending, []
        for fut in pending:
            fut.result()

    def close(self) -> None:
        self.drain()
        self._pool.shutdown()


def capture_flight(
    cfg: GenerationConfig,
    seed: int,
    spec: FlightSpec,
    dataroot: Path,
    on_sample: Callable[[int], None] = lambda n: None,
) -> None:
    """Render, annotate and write one flight, then its fragment (the flight's 'done' mark).

    ``on_sample(n)`` is called after each sample with the number of images it rendered.
    """
    scene = prepare_flight(cfg, seed, spec)
    _write_map(cfg, scene.town, dataroot)
    world = build_world(
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render
    )
    writes = _Writes(dataroot)
    bev_index = bev.TownBevIndex(scene.town)
    samples = []
    try:
        with SceneRenderer(world) as renderer:
            for index, t in enumerate(scene.times_s):
                writes.drain()  # bounded memory: at most one sample of pictures in flight
                samples.append(
                    _capture_sample(cfg, scene, world, renderer, bev_index, index, t, writes)
                )
                on_sample(len(world.camera_names))
        writes.drain()
    finally:
        writes.close()
    capture = records.FlightCapture(spec, tuple(samples))
    writer.write_fragment(dataroot, spec, records.flight_records(cfg, seed, capture, scene.rig))


def _capture_sample(
    cfg, scene: FlightScene, world, renderer, bev_index, index: int, t: float, writes
):
    spec, vehicles = scene.spec, scene.traffic.vehicles
    states = scene.traffic.state(t)
    positions, quaternions = scene.swarm.poses(t)
    world.set_state(states, positions, quaternions)
    timestamp = layout.sample_timestamp(cfg, spec.index, index)
    corners = annotate.vehicle_box_corners(states, vehicles)
    camera_boxes = {}
    for channel in world.camera_names:
        frame = renderer.render(channel)
        silhouette = renderer.silhouettes(channel) if frame.instance.any() else None
        rotation, translation = renderer.camera_pose(channel)
        cam = world.camera(channel)
        camera_boxes[channel] = annotate.annotate_camera(
            frame.instance, silhouette, make_transform(rotation, translation),
            cam.intrinsic, cam.width, cam.height, corners,
        )  # fmt: skip
        _submit_camera_files(writes, layout.image_filename(spec, channel, timestamp), frame, cfg)
    sample_ann = annotate.annotate_sample(
        camera_boxes, states.xy, positions[:, :2], vehicles, cfg.annotation
    )
    bev_t, bev_q = [], []
    for k in range(cfg.swarm.num_uavs):
        grid = bev.render_bev(
            bev_index, vehicles, states, positions[k], quaternions[k], cfg.annotation
        )
        writes.submit(layout.bev_filename(spec, k, timestamp), lambda g=grid: encode.bev_png(g))
        translation, rotation = bev.bev_pose(positions[k], quaternions[k])
        bev_t.append(translation)
        bev_q.append(rotation)
    return records.SampleCapture(
        index=index,
        uav_translations=positions,
        uav_rotations=quaternions,
        bev_translations=np.array(bev_t),
        bev_rotations=np.array(bev_q),
        annotations=_vehicle_annotations(sample_ann, states, vehicles),
        camera_boxes=sample_ann.camera_boxes,
    )


def _submit_camera_files(writes: _Writes, image: str, frame, cfg: GenerationConfig) -> None:
    quality = cfg.render.jpeg_quality
    writes.submit(image, lambda: encode.jpeg(frame.rgb, quality))
    writes.submit(
        layout.sidecar_filename(image, "seg"), lambda: encode.semantic_png(frame.semantic)
    )
    writes.submit(layout.sidecar_filename(image, "inst"), lambda: encode.uint16_png(frame.instance))
    writes.submit(layout.sidecar_filename(image, "depth"), lambda: encode.depth_png(frame.depth))


def _vehicle_annotations(sample_ann, states, vehicles) -> tuple[records.VehicleAnnotation, ...]:
    centers = states.centers(vehicles)
    quats = states.quaternions()
    by_instance = {v.instance: i for i, v in enumerate(vehicles)}
    out = []
    for instance, visibility in zip(sample_ann.instances, sample_ann.visibility, strict=True):
        i = by_instance[instance]
        v = vehicles[i]
        out.append(records.VehicleAnnotation(
            instance=instance, category=v.category, attribute=states.attribute[i],
            translation=tuple(centers[i]), size=tuple(v.size), rotation=tuple(quats[i]),
            visibility=visibility,
        ))  # fmt: skip
    return tuple(out)


def _write_map(cfg: GenerationConfig, town: Town, dataroot: Path) -> None:
    path = Path(dataroot) / layout.map_filename(town.style)
    if not path.exists():
        io.write_bytes(path, encode.semantic_png(town.semantic_raster(layout.MAP_M_PER_PX)))
