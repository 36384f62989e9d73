"""Where flights run: in this process, in a pool of local processes, or as Ray tasks.

Every backend calls :func:`generator.run.capture.capture_flight` per flight; flights are
independent and their outputs deterministic, so the backends produce byte-identical datasets.
Any failure of a worker becomes one :class:`~coperception_uavs.core.errors.FlightError` line naming
the flight (flights the town has no room for are refused before, by ``pipeline.check_flights``).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import queue
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path

from coperception_uavs.core import config, config_io, schema
from coperception_uavs.core.config import FlightSpec, GenerationConfig
from coperception_uavs.core.errors import FlightError, UserError
from generator.run.capture import capture_flight
from generator.scene import flight

log = logging.getLogger(__name__)

#: Called with the number of images just written (progress reporting belongs to the caller).
Progress = Callable[[int], object]
#: What a backend runs per flight: ``capture(cfg, seed, spec, dataroot, on_sample)``.
Capture = Callable[[GenerationConfig, int, FlightSpec, Path, Callable[[int], object]], None]

#: A worker process renders at most this many flights, then a fresh one takes over: Mesa keeps
#: about 12 MiB per compiled world (texture and shader state) until the process ends, so
#: recycling keeps peak memory flat however many flights the dataset has.
FLIGHTS_PER_PROCESS = 4

_progress: mp.Queue | None = None  # a pool worker's channel to the parent's progress callback


def _ignore(n: int) -> None:
    """A progress callback that reports nowhere."""


def images_per_flight(cfg: GenerationConfig) -> int:
    """Camera images one flight writes, its sweeps' included (its unit of progress)."""
    ds = cfg.dataset
    frames = ds.samples_per_flight + (ds.samples_per_flight - 1) * ds.sweeps_per_sample
    return frames * cfg.swarm.num_uavs * len(schema.DIRECTIONS)


def _flight_error(spec: FlightSpec, error: BaseException) -> FlightError:
    """One line naming the flight and the cause (the full traceback is logged at INFO)."""
    log.info("%s failed", spec.name, exc_info=error)
    if isinstance(error, UserError):
        cause = str(error)
    else:
        cause = f"{type(error).__name__}: {str(error).strip() or 'no message'}"
    return FlightError(f"{spec.name} failed: {cause.splitlines()[0]}")


# --------------------------------------------------------------------------- local
def run_local(
    cfg: GenerationConfig,
    seed: int,
    flights: Sequence[FlightSpec],
    out: Path,
    workers: int,
    progress: Progress = _ignore,
    capture: Capture = capture_flight,
) -> None:
    """Flights in this process (``workers == 1``) or in ``workers`` fresh processes, each of
    which renders at most :data:`FLIGHTS_PER_PROCESS` flights before a new one replaces it."""
    if workers == 1:
        # While a flight renders, a thread prepares the next (docs/benchmark.md, "Prefetch").
        with flight.prefetching(cfg, seed, flights):
            for spec in flights:
                capture(cfg, seed, spec, out, progress)
        return
    flight.forget_towns()  # the workers build their own; the check's town need not stay here
    ctx = mp.get_context("spawn")  # fresh processes: no inherited GL state
    channel = ctx.Queue()
    slots = [_Slot(ctx, channel) for _ in range(min(workers, len(flights)))]
    todo = deque(flights)
    cfg_dict = config_io.to_dict(cfg)
    running: dict[Future, tuple[_Slot, FlightSpec]] = {}

    def start(slot: _Slot) -> None:
        spec = todo.popleft()
        running[slot.submit(_worker_flight, capture, cfg_dict, seed, spec, out)] = (slot, spec)

    try:
        for slot in slots:
            start(slot)
        while running:
            done, _ = wait(running, timeout=0.2, return_when=FIRST_COMPLETED)
            _drain(channel, progress)
            for fut in sorted(done, key=lambda f: running[f][1].index):
                slot, spec = running.pop(fut)
                if fut.exception() is not None:
                    raise _flight_error(spec, fut.exception()) from None
                if todo:
                    start(slot)
    finally:
        for slot in slots:
            slot.close()
    _drain(channel, progress)  # a worker's last reports are flushed when its process ends


class _Slot:
    """One worker process at a time (a one-process pool), replaced after
    :data:`FLIGHTS_PER_PROCESS` flights. ``ProcessPoolExecutor(max_tasks_per_child=...)`` would
    do this, but it deadlocks once a worker retires on CPython 3.11-3.14 (cpython#115634)."""

    def __init__(self, ctx: mp.context.BaseContext, channel: mp.Queue) -> None:
        self._ctx, self._channel = ctx, channel
        self._pool: ProcessPoolExecutor | None = None
        self._flights = 0

    def submit(self, fn: Callable[..., None], *args: object) -> Future:
        if self._pool is None or self._flights == FLIGHTS_PER_PROCESS:
            self.close()
            self._pool = ProcessPoolExecutor(1, self._ctx, _init_worker, (self._channel,))
            self._flights = 0
        self._flights += 1
        return self._pool.submit(fn, *args)

    def close(self) -> None:
        """Let the current flight finish, then end the process."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _init_worker(channel: mp.Queue) -> None:
    global _progress
    _progress = channel


def _worker_flight(
    capture: Capture, cfg_dict: dict, seed: int, spec: FlightSpec, out: Path
) -> None:
    capture(config.from_dict(cfg_dict), seed, spec, out, _progress.put)


def _drain(channel: mp.Queue, progress: Progress) -> None:
    while True:
        try:
            progress(channel.get_nowait())
        except queue.Empty:
            return


# --------------------------------------------------------------------------- Ray
def run_ray(
    cfg: GenerationConfig,
    seed: int,
    flights: Sequence[FlightSpec],
    out: Path,
    workers: int,
    address: str | None,
    progress: Progress = _ignore,
    capture: Capture = capture_flight,
) -> None:
    """Flights as Ray tasks (a local cluster of ``workers`` CPUs unless ``address`` is given).

    A task whose worker dies is retried; a ``UserError`` is deterministic, so the task returns it
    instead of raising it (Ray would retry a raised one) and it is raised here.
    """
    try:
        import ray
    except ImportError:
        raise UserError("--backend ray needs Ray: pip install 'coperception-uavs[ray]'") from None
    flight.forget_towns()
    started = not ray.is_initialized()
    if started:
        kwargs = (
            {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
        )
        ray.init(log_to_driver=False, configure_logging=False, **kwargs)
    try:
        task = ray.remote(
            num_cpus=1, max_retries=3, retry_exceptions=True, max_calls=FLIGHTS_PER_PROCESS
        )(ray_flight)
        cfg_dict, root = config_io.to_dict(cfg), str(Path(out).resolve())
        refs = {task.remote(capture, cfg_dict, seed, spec, root): spec for spec in flights}
        pending = list(refs)
        while pending:
            (ref,), pending = ray.wait(pending, num_returns=1)
            try:
                error = ray.get(ref)
            except Exception as e:  # a task that kept failing, or a lost cluster
                raise _flight_error(refs[ref], getattr(e, "cause", None) or e) from None
            if error is not None:
                raise _flight_error(refs[ref], error)
            progress(images_per_flight(cfg))
    finally:
        if started:
            ray.shutdown()


def ray_flight(
    capture: Capture, cfg_dict: dict, seed: int, spec: FlightSpec, out: str
) -> UserError | None:
    """The Ray task: capture one flight; return (not raise) a deterministic ``UserError``."""
    try:
        capture(config.from_dict(cfg_dict), seed, spec, Path(out), _ignore)
    except UserError as e:
        return e
    return None


# --------------------------------------------------------------------------- dispatch
def _run_local(cfg, seed, flights, out, workers, address, progress) -> None:
    if address:
        raise UserError("--address is for --backend ray")
    run_local(cfg, seed, flights, out, workers, progress)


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
    progress: Progress = _ignore,
) -> None:
    """Render ``flights`` into ``out`` with the named backend."""
    if backend not in BACKENDS:
        raise UserError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    BACKENDS[backend](cfg, seed, flights, out, workers, address, progress)
