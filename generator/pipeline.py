"""Scenes → files: the generation run, resume, shards, merge, and the worker backends.

Unit of work is the flight. A worker builds the flight's world once, renders every sample with
one renderer, writes the pictures through a small thread pool (encoding overlaps rendering) and
finally the flight's records as a fragment under ``DATAROOT/.cpuav/flights/``. Tables are written
last, from the fragments, so a killed run resumes by redoing only the flights without a fragment.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coperception_uavs import config, io
from coperception_uavs.config import FlightSpec, GenerationConfig
from coperception_uavs.errors import DatasetError
from coperception_uavs.geometry import make_transform
from generator import annotate, bev, encode
from generator import nuscenes_writer as writer
from generator.rig import Camera, build_rig
from generator.swarm import SwarmFlight, plan_flight
from generator.town import Town, build_town
from generator.traffic import Traffic, simulate_traffic

log = logging.getLogger(__name__)

RUN_FILE = "run.json"
SHARD_FILE = "shard.json"


# --------------------------------------------------------------------------- one flight
@dataclass(frozen=True)
class FlightScene:
    """The pure description of one flight: town, traffic, swarm and rig."""

    spec: FlightSpec
    town: Town
    traffic: Traffic
    swarm: SwarmFlight
    rig: tuple[Camera, ...]
    times_s: tuple[float, ...]


_TOWNS: dict[tuple[int, str, Any], Town] = {}


def town_for(cfg: GenerationConfig, seed: int, style: str) -> Town:
    """The town of ``style`` for this seed (cached per process: towns are shared by flights)."""
    key = (seed, style, cfg.town)
    if key not in _TOWNS:
        _TOWNS.clear()  # one town at a time keeps worker memory flat
        rng = np.random.default_rng(config.town_seed_sequence(seed, style))
        _TOWNS[key] = build_town(style, cfg.town, rng)
    return _TOWNS[key]


def prepare_flight(cfg: GenerationConfig, seed: int, spec: FlightSpec) -> FlightScene:
    """Town, traffic and swarm of a flight, each from its own child of the flight's seed."""
    town = town_for(cfg, seed, spec.town)
    traffic_seed, swarm_seed = config.flight_seed_sequence(seed, spec.index).spawn(2)
    times = tuple(i * cfg.dataset.sample_interval_s for i in range(cfg.dataset.samples_per_flight))
    duration = max(times[-1], cfg.dataset.sample_interval_s)
    traffic = simulate_traffic(town, cfg.traffic, duration, np.random.default_rng(traffic_seed))
    swarm = plan_flight(spec, town, cfg.swarm, duration, np.random.default_rng(swarm_seed))
    return FlightScene(spec, town, traffic, swarm, build_rig(cfg.rig), times)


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
    """Render, annotate and write one flight, then its fragment (the flight's 'done' mark)."""
    from generator.render import SceneRenderer
    from generator.world import build_world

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
    capture = writer.FlightCapture(spec, tuple(samples))
    writer.write_fragment(dataroot, spec, writer.flight_records(cfg, seed, capture, scene.rig))


def _capture_sample(
    cfg, scene: FlightScene, world, renderer, bev_index, index: int, t: float, writes
):
    spec, vehicles = scene.spec, scene.traffic.vehicles
    states = scene.traffic.state(t)
    positions, quaternions = scene.swarm.poses(t)
    world.set_state(states, positions, quaternions)
    timestamp = writer.sample_timestamp(cfg, spec.index, index)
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
        _submit_camera_files(writes, writer.image_filename(spec, channel, timestamp), frame, cfg)
    sample_ann = annotate.annotate_sample(
        camera_boxes, states.xy, positions[:, :2], vehicles, cfg.annotation
    )
    bev_t, bev_q = [], []
    for k in range(cfg.swarm.num_uavs):
        grid = bev.render_bev(
            bev_index, vehicles, states, positions[k], quaternions[k], cfg.annotation
        )
        writes.submit(writer.bev_filename(spec, k, timestamp), lambda g=grid: encode.bev_png(g))
        translation, rotation = bev.bev_pose(positions[k], quaternions[k])
        bev_t.append(translation)
        bev_q.append(rotation)
    return writer.SampleCapture(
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
        writer.sidecar_filename(image, "seg"), lambda: encode.semantic_png(frame.semantic)
    )
    writes.submit(writer.sidecar_filename(image, "inst"), lambda: encode.uint16_png(frame.instance))
    writes.submit(writer.sidecar_filename(image, "depth"), lambda: encode.depth_png(frame.depth))


def _vehicle_annotations(sample_ann, states, vehicles) -> tuple[writer.VehicleAnnotation, ...]:
    centers = states.centers(vehicles)
    quats = states.quaternions()
    by_instance = {v.instance: i for i, v in enumerate(vehicles)}
    out = []
    for instance, visibility in zip(sample_ann.instances, sample_ann.visibility, strict=True):
        i = by_instance[instance]
        v = vehicles[i]
        out.append(writer.VehicleAnnotation(
            instance=instance, category=v.category, attribute=states.attribute[i],
            translation=tuple(centers[i]), size=tuple(v.size), rotation=tuple(quats[i]),
            visibility=visibility,
        ))  # fmt: skip
    return tuple(out)


def _write_map(cfg: GenerationConfig, town: Town, dataroot: Path) -> None:
    path = Path(dataroot) / writer.map_filename(town.style)
    if not path.exists():
        io.write_bytes(path, encode.semantic_png(town.semantic_raster(writer.MAP_M_PER_PX)))


# --------------------------------------------------------------------------- the run
def _run_identity(cfg: GenerationConfig, seed: int) -> dict[str, Any]:
    return {"seed": seed, "config": config.to_dict(cfg)}


def _prepare_root(out: Path, cfg: GenerationConfig, seed: int, resume: bool, shard) -> None:
    """Create DATAROOT or check that it holds this very dataset; refuse anything else."""
    run_file = out / writer.WORK_DIR / RUN_FILE
    identity = _run_identity(cfg, seed)
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out} exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        if not run_file.exists():
            raise DatasetError(
                f"{out} is not empty and holds no cpuav dataset; choose an empty --out"
            )
        if io.read_json(run_file) != identity:
            raise DatasetError(
                f"{out} holds a dataset of another config or seed; choose another --out"
            )
        if not resume:
            raise DatasetError(
                f"{out} already holds (part of) this dataset; pass --resume to continue"
            )
        _check_shard(out, shard)
        io.remove_partials(out)
        return
    io.write_json(run_file, identity)
    io.write_json(out / writer.WORK_DIR / SHARD_FILE, {"shard": list(shard) if shard else None})


def _check_shard(out: Path, shard) -> None:
    path = out / writer.WORK_DIR / SHARD_FILE
    recorded = io.read_json(path)["shard"] if path.exists() else None
    if recorded != (list(shard) if shard else None):
        raise DatasetError(f"{out} was started with --shard {recorded}, not {shard}")


def _todo(out: Path, flights: Sequence[FlightSpec]) -> list[FlightSpec]:
    return [f for f in flights if not writer.fragment_path(out, f).exists()]


def generate(
    cfg: GenerationConfig,
    seed: int,
    out: Path,
    workers: int = 1,
    resume: bool = False,
    shard: tuple[int, int] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> str:
    """Generate the dataset (or one shard of it) under ``out``; return a one-line summary."""
    out = Path(out)
    plan = config.flight_plan(cfg)
    flights = plan[shard[0] :: shard[1]] if shard else plan
    if not flights:
        raise DatasetError(
            f"shard {shard[0]}/{shard[1]} holds no flight (the plan has {len(plan)})"
        )
    _prepare_root(out, cfg, seed, resume, shard)
    todo = _todo(out, flights)
    start = time.perf_counter()
    if todo:
        from generator import backends

        backends.run(backend, cfg, seed, todo, out, workers, address)
    rig = build_rig(cfg.rig)
    version_dir = writer.write_tables(out, cfg, seed, flights, rig)
    n_images = len(flights) * cfg.dataset.samples_per_flight * cfg.swarm.num_uavs * len(rig)
    took = time.perf_counter() - start
    return (
        f"wrote {len(flights)} flights, {len(flights) * cfg.dataset.samples_per_flight} samples, "
        f"{n_images} images to {version_dir} ({len(todo)} flights rendered in {took:.1f} s)"
    )


def merge(parts: Sequence[Path], out: Path) -> str:
    """Join shard parts into the dataset a single run of the same config and seed writes."""
    parts = [Path(p) for p in parts]
    identities = []
    for part in parts:
        run_file = part / writer.WORK_DIR / RUN_FILE
        if not run_file.is_file():
            raise DatasetError(
                f"{part} is not a cpuav dataset part (no {writer.WORK_DIR}/{RUN_FILE})"
            )
        identities.append(io.read_json(run_file))
    if any(i != identities[0] for i in identities[1:]):
        raise DatasetError("parts come from different configs or seeds; refusing to merge")
    cfg, seed = config.from_dict(identities[0]["config"]), identities[0]["seed"]
    plan = config.flight_plan(cfg)
    owner = _fragment_owners(parts, plan)
    missing = [f.name for f in plan if f.index not in owner]
    if missing:
        raise DatasetError(
            f"parts lack {len(missing)} flights (first: {missing[0]}); merge needs all"
        )
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out} is not empty; merge writes into a new directory")
    for part in sorted(set(owner.values()), key=parts.index):
        _copy_files(part, out)
    io.write_json(out / writer.WORK_DIR / RUN_FILE, identities[0])
    io.write_json(out / writer.WORK_DIR / SHARD_FILE, {"shard": None})
    version_dir = writer.write_tables(out, cfg, seed, plan, build_rig(cfg.rig))
    return f"merged {len(parts)} parts ({len(plan)} flights) into {version_dir}"


def _fragment_owners(parts: Sequence[Path], plan: Sequence[FlightSpec]) -> dict[int, Path]:
    owner: dict[int, Path] = {}
    for spec in plan:
        for part in parts:
            if writer.fragment_path(part, spec).exists():
                owner.setdefault(spec.index, part)
    return owner


def _copy_files(part: Path, out: Path) -> None:
    """Copy pictures, maps and fragments (not the tables, which merge writes anew)."""
    for sub in ("samples", "bev", "maps", f"{writer.WORK_DIR}/flights"):
        src = part / sub
        if src.is_dir():
            shutil.copytree(src, out / sub, dirs_exist_ok=True)
