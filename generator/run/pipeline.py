"""Scenes → files: the generation run, resume, shards and merge.

Unit of work is the flight (:mod:`generator.run.capture`), run by a backend
(:mod:`generator.run.backends`); each flight leaves a fragment of records. Tables are written
last, from the fragments, so a killed run resumes by redoing only the flights without a fragment.
A resume, and a merge, must share the run's identity (:mod:`generator.run.identity`).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from coperception_uavs.core import config, io
from coperception_uavs.core.config import FlightSpec, GenerationConfig
from coperception_uavs.core.errors import ConfigError, DatasetError, DiskFullError
from generator.export import layout
from generator.export import nuscenes_writer as writer
from generator.run import backends, identity
from generator.scene import flight
from generator.scene.rig import build_rig

RUN_FILE = "run.json"
SHARD_FILE = "shard.json"


# --------------------------------------------------------------------------- the run
def identity_differences(out: str | Path, cfg: GenerationConfig, seed: int) -> list[str]:
    """What differs between the run recorded in ``out`` and this one (empty: none recorded, or
    the same identity); ``--resume`` refuses a run for which this is not empty."""
    run_file = Path(out) / layout.WORK_DIR / RUN_FILE
    if not run_file.exists():
        return []
    return identity.differences(io.read_json(run_file), identity.run_identity(cfg, seed))


def _prepare_root(out: Path, ident: dict[str, Any], resume: bool, shard) -> None:
    """Create DATAROOT or check that it holds this very run; refuse anything else."""
    work = out / layout.WORK_DIR
    run_file = work / RUN_FILE
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out} exists and is not a directory")
    if run_file.exists():
        differs = identity.differences(io.read_json(run_file), ident)
        if differs:
            raise DatasetError(
                f"{out} holds a run of another identity ({'; '.join(differs)}); "
                "resume it under the same one, or choose another --out"
            )
        if not resume:
            raise DatasetError(
                f"{out} already holds (part of) this dataset; pass --resume to continue"
            )
        _check_shard(out, shard)
        io.remove_partials(out)
        return
    if work.is_dir() and not any(p for p in out.iterdir() if p != work):
        shutil.rmtree(work)  # a run killed before it wrote run.json: only its own leftovers
    if out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out} is not empty and holds no cpuav dataset; choose an empty --out")
    io.write_json(work / SHARD_FILE, {"shard": list(shard) if shard else None})
    io.write_json(run_file, ident)  # last: run.json marks a started run


def _check_shard(out: Path, shard) -> None:
    path = out / layout.WORK_DIR / SHARD_FILE
    recorded = io.read_json(path)["shard"] if path.exists() else None
    if recorded != (list(shard) if shard else None):
        raise DatasetError(f"{out} was started with --shard {recorded}, not {shard}")


def check_flights(cfg: GenerationConfig, seed: int, flights: Sequence[FlightSpec]) -> None:
    """Plan every flight's swarm in this process before anything is written or dispatched
    (towns and swarms only: no traffic, nothing rendered).

    :raises ConfigError: naming the first flight whose swarm the town has no room for.
    """
    for spec in flights:
        try:
            flight.plan_swarm(cfg, seed, spec)
        except ConfigError as e:
            raise ConfigError(e.key, f"{e.message} ({spec.name})") from None


def _todo(out: Path, flights: Sequence[FlightSpec]) -> list[FlightSpec]:
    return [f for f in flights if not layout.fragment_path(out, f).exists()]


def generate(
    cfg: GenerationConfig,
    seed: int,
    out: Path,
    workers: int = 1,
    resume: bool = False,
    shard: tuple[int, int] | None = None,
    backend: str = "local",
    address: str | None = None,
    on_progress: Callable[[int, int], object] | None = None,
) -> str:
    """Generate the dataset (or one shard of it) under ``out``; return a one-line summary.

    ``on_progress(done, total)`` is called as images of the flights still to do are written.
    """
    out = Path(out)
    plan = config.flight_plan(cfg)
    flights = plan[shard[0] :: shard[1]] if shard else plan
    if not flights:
        raise DatasetError(
            f"shard {shard[0]}/{shard[1]} holds no flight (the plan has {len(plan)})"
        )
    check_flights(cfg, seed, flights)
    ident = identity.run_identity(cfg, seed)
    _prepare_root(out, ident, resume, shard)
    todo = _todo(out, flights)
    start = time.perf_counter()
    rig = build_rig(cfg.rig)
    try:
        if todo:
            backends.run(
                backend,
                cfg,
                seed,
                todo,
                out,
                workers,
                address,
                _cumulative(on_progress, len(todo) * backends.images_per_flight(cfg)),
            )
        version_dir = writer.write_tables(
            out, cfg, seed, flights, rig, identity.environment_of(ident)
        )
    except DiskFullError as e:
        raise DiskFullError(f"{e}; free some space, then rerun with --resume") from None
    n_images = len(flights) * backends.images_per_flight(cfg)
    took = time.perf_counter() - start
    return (
        f"wrote {len(flights)} flights, {len(flights) * cfg.dataset.samples_per_flight} samples, "
        f"{n_images} images to {version_dir} ({len(todo)} flights rendered in {took:.1f} s)"
    )


def _cumulative(
    on_progress: Callable[[int, int], object] | None, total: int
) -> Callable[[int], None]:
    """A backend's per-batch progress (images just written) as ``on_progress(done, total)``."""
    done = 0

    def advance(n: int) -> None:
        nonlocal done
        done += n
        if on_progress is not None:
            on_progress(done, total)

    return advance


def merge(parts: Sequence[Path], out: Path) -> str:
    """Join shard parts into the dataset a single run of the same config and seed writes.

    The dataset is assembled in ``.<out name>.merging`` beside ``out`` and renamed onto ``out`` at
    the end, so a killed merge leaves no half dataset under the final name (the next merge into
    ``out`` removes the leftover folder).
    """
    parts = [Path(p) for p in parts]
    identities = [_part_identity(part) for part in parts]
    for part, ident in zip(parts[1:], identities[1:], strict=True):
        differs = identity.differences(identities[0], ident)
        if differs:
            raise DatasetError(
                f"{part} and {parts[0]} are parts of runs of different identities "
                f"({'; '.join(differs)}); refusing to merge"
            )
    cfg, seed = config.from_dict(identities[0]["config"]), identities[0]["seed"]
    plan = config.flight_plan(cfg)
    owner = _fragment_owners(parts, plan)
    missing = [f.name for f in plan if f.index not in owner]
    if missing:
        raise DatasetError(
            f"parts lack {len(missing)} flights (first: {missing[0]}); merge needs all"
        )
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out} is not empty; merge writes into a new directory")
    staging = out.with_name(f".{out.name}.merging")
    if staging.exists():
        shutil.rmtree(staging)  # left by a killed merge
    try:
        for part in sorted(set(owner.values()), key=parts.index):
            _copy_files(part, staging)
        io.write_json(staging / layout.WORK_DIR / SHARD_FILE, {"shard": None})
        io.write_json(staging / layout.WORK_DIR / RUN_FILE, identities[0])
        env = identity.environment_of(identities[0])
        writer.write_tables(staging, cfg, seed, plan, build_rig(cfg.rig), env)
        staging.replace(out)  # onto a missing or empty directory: atomic on POSIX
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return f"merged {len(parts)} parts ({len(plan)} flights) into {out / cfg.dataset.version}"


def _part_identity(part: Path) -> dict[str, Any]:
    run_file = part / layout.WORK_DIR / RUN_FILE
    if not run_file.is_file():
        raise DatasetError(f"{part} is not a cpuav dataset part (no {layout.WORK_DIR}/{RUN_FILE})")
    return io.read_json(run_file)


def _fragment_owners(parts: Sequence[Path], plan: Sequence[FlightSpec]) -> dict[int, Path]:
    owner: dict[int, Path] = {}
    for spec in plan:
        for part in parts:
            if layout.fragment_path(part, spec).exists():
                owner.setdefault(spec.index, part)
    return owner


def _copy_files(part: Path, out: Path) -> None:
    """Copy pictures, maps and fragments (not the tables, which merge writes anew)."""
    for sub in ("samples", "sweeps", "bev", "maps", f"{layout.WORK_DIR}/flights"):
        src = part / sub
        if src.is_dir():
            shutil.copytree(src, out / sub, dirs_exist_ok=True)
