"""One flight from scene to files: render every sample, annotate it, write pictures and records.

A worker builds the flight's world once and renders every sample with one renderer; everything
else a sample needs — annotating each camera, the BEV maps, encoding and writing the pictures —
runs on a small thread pool of the lowest priority beside the renderer, while the renderer goes
on with the next sample (at most :data:`SAMPLES_IN_FLIGHT` samples of pictures in memory); when
the pool lags more than :data:`FINISH_BACKLOG` frames, the render thread finishes the next frame
(its numpy post-processing) itself. Last come the flight's records, as a fragment under
``DATAROOT/.cpuav/flights/`` (the flight's 'done' mark).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

import numpy as np

from coperception_uavs.core import io
from coperception_uavs.core.config import FlightSpec, GenerationConfig
from coperception_uavs.core.geometry import make_transform
from coperception_uavs.core.threads import lower_priority
from generator.export import annotate, bev, encode, layout, records
from generator.export import nuscenes_writer as writer
from generator.render.renderer import CameraFrame, RawFrame, RawSilhouette, SceneRenderer
from generator.render.world import build_world
from generator.scene.flight import FlightScene, prepare_flight
from generator.scene.town import Town

T = TypeVar("T")

#: Frames waiting for the helpers beyond which the render thread finishes the next one itself.
FINISH_BACKLOG = 2
#: Samples whose helper work may be pending at once: the one being rendered and the one before
#: it, so that a sample's annotation and writes overlap the next sample's renders.
SAMPLES_IN_FLIGHT = 2


class _Background:
    """Runs a sample's annotation, encoding and writes on a thread pool beside the renderer, at
    the lowest priority (:func:`~coperception_uavs.core.threads.lower_priority`), grouped by sample:
    :meth:`start_sample` opens a group once fewer than ``samples_in_flight`` are pending
    (bounded memory), :meth:`drain` waits for all of them."""

    def __init__(
        self,
        dataroot: Path,
        threads: int = 2,
        finish_backlog: int = FINISH_BACKLOG,
        samples_in_flight: int = SAMPLES_IN_FLIGHT,
    ):
        self._root = dataroot
        self._pool = ThreadPoolExecutor(
            max_workers=threads, thread_name_prefix="cpuav-write", initializer=lower_priority
        )
        self._samples: deque[list[Future]] = deque([[]])
        self._samples_in_flight = samples_in_flight
        self._finishing: list[Future] = []
        self._finish_backlog = finish_backlog

    def start_sample(self) -> None:
        """Work submitted from now on belongs to a new sample; first waits for the oldest
        samples' work until fewer than ``samples_in_flight`` groups remain pending."""
        while len(self._samples) >= self._samples_in_flight:
            for fut in self._samples.popleft():
                fut.result()
        self._samples.append([])

    def finish(self, raw: RawFrame) -> Future[CameraFrame]:
        """``raw.finish()`` on the pool, or at once on the calling (render) thread when
        ``finish_backlog`` frames already wait for the helpers: they lag, starved at their low
        priority, and the render thread catches up instead of leaving the work to the sample's end."""
        self._finishing = [f for f in self._finishing if not f.done()]
        if len(self._finishing) >= self._finish_backlog:
            done: Future[CameraFrame] = Future()
            done.set_result(raw.finish())
            return done
        future = self.compute(raw.finish)
        self._finishing.append(future)
        return future

    def compute(self, fn: Callable[..., T], *args) -> Future[T]:
        """``fn(*args)`` on the pool; its result is for the sample being captured."""
        future = self._pool.submit(fn, *args)
        self._samples[-1].append(future)
        return future

    def write(self, relpath: str, make_bytes: Callable[[], bytes]) -> None:
        """Write the bytes ``make_bytes()`` returns to ``DATAROOT/relpath`` (atomically)."""
        self.compute(lambda: io.write_bytes(self._root / relpath, make_bytes()))

    def drain(self) -> None:
        while self._samples:
            for fut in self._samples.popleft():
                fut.result()
        self._samples.append([])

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
        scene.town, scene.traffic.vehicles, cfg.swarm.num_uavs, scene.rig, cfg.render, scene.look
    )
    background = _Background(dataroot)
    bev_index = bev.TownBevIndex.of(scene.town)
    samples: list[Future[records.SampleCapture]] = []
    try:
        with SceneRenderer(world) as renderer:
            for index, t in enumerate(scene.times_s):
                background.start_sample()
                sample = _capture_sample(
                    cfg, scene, world, renderer, bev_index, index, t, background
                )
                sweeps = _capture_sweeps(cfg, scene, world, renderer, index, background)
                samples.append(background.compute(_with_sweeps, sample, sweeps))
                on_sample(len(world.camera_names) * (1 + len(sweeps)))
        background.drain()
    finally:
        background.close()
    capture = records.FlightCapture(spec, tuple(sample.result() for sample in samples))
    writer.write_fragment(dataroot, spec, records.flight_records(cfg, seed, capture, scene.rig))


def _capture_sample(
    cfg, scene: FlightScene, world, renderer, bev_index, index: int, t: float, background
) -> Future[records.SampleCapture]:
    """Renders one sample; its annotation, pictures and record follow on the helpers."""
    spec, vehicles = scene.spec, scene.traffic.vehicles
    states = scene.traffic.state(t)
    positions, quaternions = scene.swarm.poses(t)
    world.set_state(states, positions, quaternions)
    timestamp = layout.sample_timestamp(cfg, spec.index, index)
    bev_t, bev_q = [], []
    for k in range(cfg.swarm.num_uavs):
        background.write(
            layout.bev_filename(spec, k, timestamp),
            lambda k=k: encode.bev_png(
                bev.render_bev(
                    bev_index, vehicles, states, positions[k], quaternions[k], cfg.annotation
                )
            ),
        )
        translation, rotation = bev.bev_pose(positions[k], quaternions[k])
        bev_t.append(translation)
        bev_q.append(rotation)
    corners = annotate.vehicle_box_corners(states, vehicles)
    camera_boxes = {}
    for channel in world.camera_names:
        # The render thread does the GL work only; the helpers turn readbacks into images.
        raw = renderer.render_raw(channel)
        silhouette = renderer.silhouettes_raw(channel) if raw.may_show_vehicles else None
        frame = background.finish(raw)
        cam = world.camera(channel)
        camera_boxes[channel] = background.compute(
            _annotate_camera, frame, silhouette, make_transform(*raw.pose), cam, corners
        )
        _write_camera_files(background, layout.image_filename(spec, channel, timestamp), frame, cfg)

    def assemble() -> records.SampleCapture:
        # submitted after every camera's tasks (the pool takes them in order: no deadlock)
        sample_ann = annotate.annotate_sample(
            {channel: boxes.result() for channel, boxes in camera_boxes.items()},
            states.xy,
            positions[:, :2],
            vehicles,
            cfg.annotation,
        )
        return records.SampleCapture(
            index=index,
            uav_translations=positions,
            uav_rotations=quaternions,
            bev_translations=np.array(bev_t),
            bev_rotations=np.array(bev_q),
            annotations=_vehicle_annotations(sample_ann, states, vehicles),
            camera_boxes=sample_ann.camera_boxes,
        )

    return background.compute(assemble)


def _capture_sweeps(
    cfg, scene: FlightScene, world, renderer, index: int, background
) -> tuple[records.SwarmPoses, ...]:
    """Renders the sweeps after keyframe ``index`` (none after the last): RGB only, written as
    JPEGs under ``sweeps/``; returns the swarm's pose at each."""
    if index + 1 == len(scene.times_s):
        return ()
    count = cfg.dataset.sweeps_per_sample
    step = cfg.dataset.sample_interval_s / (count + 1)
    poses = []
    for j in range(1, count + 1):
        positions, quaternions = scene.swarm.poses(scene.times_s[index] + j * step)
        world.set_state(
            scene.traffic.state(scene.times_s[index] + j * step), positions, quaternions
        )
        timestamp = layout.sweep_timestamp(cfg, scene.spec.index, index, j)
        for channel in world.camera_names:
            frame = background.finish(renderer.render_raw(channel, passes=("rgb",)))
            background.write(
                layout.sweep_filename(scene.spec, channel, timestamp),
                lambda frame=frame: encode.jpeg(frame.result().rgb, cfg.render.jpeg_quality),
            )
        poses.append(records.SwarmPoses(positions, quaternions))
    return tuple(poses)


def _with_sweeps(
    sample: Future[records.SampleCapture], sweeps: tuple[records.SwarmPoses, ...]
) -> records.SampleCapture:
    """The keyframe's capture (a helper task submitted before this one) with its sweeps."""
    return dataclasses.replace(sample.result(), sweeps=sweeps)


def _annotate_camera(
    frame: Future[CameraFrame], silhouette: RawSilhouette | None, camera_to_global, cam, corners
) -> list[annotate.CameraBox]:
    """One camera's boxes, once its frame is finished (a helper task submitted before this one:
    the pool takes tasks in order, so it is running or done and waiting on it cannot deadlock)."""
    return camera_boxes(frame.result(), silhouette, camera_to_global, cam, corners)


def camera_boxes(
    frame: CameraFrame, silhouette: RawSilhouette | None, camera_to_global, cam, corners
) -> list[annotate.CameraBox]:
    """One camera's 2D boxes from its finished frame (instance ids) and silhouette."""
    return annotate.annotate_camera(
        frame.instance,
        None if silhouette is None else silhouette.finish(),
        camera_to_global,
        cam.intrinsic,
        cam.width,
        cam.height,
        corners,
    )


def _write_camera_files(
    background: _Background, image: str, frame: Future[CameraFrame], cfg: GenerationConfig
) -> None:
    """The camera's pictures, written by the helpers once its frame is finished (see above)."""
    quality = cfg.render.jpeg_quality
    background.write(image, lambda: encode.jpeg(frame.result().rgb, quality))
    background.write(
        layout.sidecar_filename(image, "seg"), lambda: encode.semantic_png(frame.result().semantic)
    )
    background.write(
        layout.sidecar_filename(image, "inst"), lambda: encode.uint16_png(frame.result().instance)
    )
    background.write(
        layout.sidecar_filename(image, "depth"), lambda: encode.depth_png(frame.result().depth)
    )


def _vehicle_annotations(sample_ann, states, vehicles) -> tuple[records.VehicleAnnotation, ...]:
    centers = states.centers(vehicles)
    quats = states.quaternions()
    by_instance = {v.instance: i for i, v in enumerate(vehicles)}
    out = []
    for instance, visibility in zip(sample_ann.instances, sample_ann.visibility, strict=True):
        i = by_instance[instance]
        v = vehicles[i]
        out.append(
            records.VehicleAnnotation(
                instance=instance,
                category=v.category,
                attribute=states.attribute[i],
                translation=tuple(centers[i]),
                size=tuple(v.size),
                rotation=tuple(quats[i]),
                visibility=visibility,
            )
        )
    return tuple(out)


def _write_map(cfg: GenerationConfig, town: Town, dataroot: Path) -> None:
    path = Path(dataroot) / layout.map_filename(town.style)
    if not path.exists():
        io.write_bytes(path, encode.semantic_png(town.semantic_raster(layout.MAP_M_PER_PX)))
