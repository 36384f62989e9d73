"""Where flights run: in this process, in a pool of local processes, or as Ray tasks.

Every backend calls :func:`generator.pipeline.capture_flight` per flight; flights are independent
and their outputs deterministic, so the backends produce byte-identical datasets.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from tqdm import tqdm

from coperception_uavs import config
from coperception_uavs.config import FlightSpec, GenerationConfig
from coperception_uavs.errors import UserError

_progress: mp.Queue | None = None

#: A worker process renders at most this many flights, then a fresh one takes over: Mesa keeps
#: about 12 MiB per compiled world (texture and shader state) until the process ends, so
#: recycling keeps peak memory flat however many flights the dataset has.
FLIGHTS_PER_PROCESS = 4


def _progress_bar(cfg: GenerationConfig, flights: Sequence[FlightSpec]) -> tqdm:
    total = len(flights) * cfg.dataset.samples_per_flight * cfg.swarm.num_uavs * 5
    return tqdm(total=total, unit="img", desc="generate", smoothing=0.05, dynamic_ncols=True)


def run_local(
    cfg: GenerationConfig, seed: int, flights: Sequence[FlightSpec], out: Path, workers: int
) -> None:
    from generator.pipeline import capture_flight

    with _progress_bar(cfg, flights) as bar:
        if workers == 1:
            for spec in flights:
                capture_flight(cfg, seed, spec, out, on_sample=bar.update)
            return
        ctx = mp.get_context("spawn")  # a fresh process per worker: no inherited GL state
        progress = ctx.Queue()
        with ProcessPoolExecutor(
            min(workers, len(flights)), ctx, _init_worker, (progress,)
        ) as pool:
            futures = {
                pool.submit(_worker_flight, config.to_dict(cfg), seed, spec, out)
                for spec in flights
            }
            while futures:
                done, futures = wait(futures, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(progress, bar.update)
                for fut in done:
                    fut.result()
            _drain(progress, bar.update)


def _init_worker(progress: mp.Queue) -> None:
    global _progress
    _progress = progress
    os.environ.setdefault("MUJOCO_GL", "egl")


def _worker_flight(cfg_dict: dict, seed: int, spec: FlightSpec, out: Path) -> None:
    from generator.pipeline import capture_flight

    capture_flight(config.from_dict(cfg_dict), seed, spec, out, on_sample=_progress.put)


def _drain(progress: mp.Queue, update: Callable[[int], object]) -> None:
    while True:
        try:
            update(progress.get_nowait())
        except queue.Empty:
            return


def run_ray(
    cfg: GenerationConfig,
    seed: int,
    flights: Sequence[FlightSpec],
    out: Path,
    workers: int,
    address: str | None,
) -> None:
    try:
        import ray
    except ImportError:
        raise UserError("--backend ray needs Ray: pip install 'coperception-uavs[ray]'") from None
    started = not ray.is_initialized()
    if started:
        kwargs = (
            {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
        )
        ray.init(log_to_driver=False, configure_logging=False, **kwargs)
    try:
        task = ray.remote(
            num_cpus=1, max_retries=3, retry_exceptions=True, max_calls=FLIGHTS_PER_PROCESS
        )(_ray_flight)
        cfg_dict = config.to_dict(cfg)
        per_flight = cfg.dataset.samples_per_flight * cfg.swarm.num_uavs * 5
        pending = [task.remote(cfg_dict, seed, spec, str(Path(out).resolve())) for spec in flights]
        with _progress_bar(cfg, flights) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                ray.get(done)
                bar.update(per_flight)
    finally:
        if started:
            ray.shutdown()


def _ray_flight(cfg_dict: dict, seed: int, spec: FlightSpec, out: str) -> str:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from generator.pipeline import capture_flight

    crash_dir = os.environ.get("CPUAV_FAULT_CRASH_ONCE_DIR")
    if crash_dir:
        _crash_once(Path(crash_dir), spec)
    capture_flight(config.from_dict(cfg_dict), seed, spec, Path(out))
    return spec.name


def _crash_once(marker_dir: Path, spec: FlightSpec) -> None:
    """Fault injection for the retry tests: the first attempt at each flight dies hard."""
    marker = marker_dir / spec.name
    if not marker.exists():
        marker_dir.mkdir(parents=True, exist_ok=True)
        marker.touch()
        os._exit(1)


def _run_local(cfg, seed, flights, out, workers, address) -> None:
    if address:
        raise UserError("--address is for --backend ray")
    run_local(cfg, seed, flights, out, workers)


#: Backends by name (`cpuav generate --backend NAME`).
BACKENDS: dict[str, Callable[..., None]] = {"local": _run_local, "ray": run_ray}


def run(
    backend: str,
    cfg: GenerationConfig,
    seed: int,
    flights: Sequence[FlightSpec],
    out: Path,
    workers: int,
    address: str | None,
) -> None:
    """Render ``flights`` into ``out`` with the named backend."""
    if backend not in BACKENDS:
        raise UserError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    BACKENDS[backend](cfg, seed, flights, out, workers, address)
