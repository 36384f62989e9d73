"""Backends: worker recycling, one-line worker failures, progress, and Ray (retries, no retry of a
``UserError``, output identical to local). Test captures stand in for the real one."""

from __future__ import annotations

import functools
import os
import sys
from collections import Counter
from pathlib import Path

import pytest
from test_pipeline import tree_digest

from coperception_uavs.core.config import FlightSpec, GenerationConfig
from coperception_uavs.core.errors import ConfigError, FlightError
from generator.run import backends, pipeline
from generator.run.capture import capture_flight
from tests.conftest import TINY_SEED, tiny_config

FAKE_FLIGHTS = [FlightSpec(i, "downtown", 40.0, "discipline", "wedge") for i in range(10)]


# --------------------------------------------------------------------------- test captures
def record_pid(cfg: GenerationConfig, seed: int, spec: FlightSpec, out: Path, on_sample) -> None:
    """Writes the worker's pid as the flight's only output and reports 3 images."""
    (out / spec.name).write_text(str(os.getpid()))
    on_sample(3)


def fail_flight_1(cfg: GenerationConfig, seed: int, spec: FlightSpec, out: Path, on_sample) -> None:
    if spec.index == 1:
        raise RuntimeError("kaput\nsecond line of the message")


def die(cfg: GenerationConfig, seed: int, spec: FlightSpec, out: Path, on_sample) -> None:
    os._exit(3)


def crash_once_then_capture(marker_dir: Path, cfg, seed, spec, out, on_sample) -> None:
    """The first attempt at each flight dies hard (a lost worker); the retry captures it."""
    marker = marker_dir / spec.name
    if not marker.exists():
        marker_dir.mkdir(parents=True, exist_ok=True)
        marker.touch()
        os._exit(1)
    capture_flight(cfg, seed, spec, out, on_sample)


def count_then_refuse(attempts: Path, cfg, seed, spec, out, on_sample) -> None:
    """Counts its attempts, then fails the way a bad config does (deterministically)."""
    with attempts.open("a") as f:
        f.write("attempt\n")
    raise ConfigError("swarm.clearance_m", "refused by the test")


# --------------------------------------------------------------------------- local
def test_local_workers_are_recycled_every_few_flights(tmp_path: Path) -> None:
    progress: list[int] = []
    backends.run_local(
        tiny_config(), 0, FAKE_FLIGHTS, tmp_path, 2, progress.append, capture=record_pid
    )
    flights_per_pid = Counter((tmp_path / f.name).read_text() for f in FAKE_FLIGHTS)
    assert max(flights_per_pid.values()) <= backends.FLIGHTS_PER_PROCESS
    assert len(flights_per_pid) >= -(-len(FAKE_FLIGHTS) // backends.FLIGHTS_PER_PROCESS)
    assert str(os.getpid()) not in flights_per_pid
    assert sum(progress) == 3 * len(FAKE_FLIGHTS)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_worker_error_is_one_line_naming_the_flight(tmp_path: Path, workers: int) -> None:
    flights = FAKE_FLIGHTS[:3]
    if workers == 1:  # in this process the exception itself comes through
        with pytest.raises(RuntimeError, match="kaput"):
            backends.run_local(tiny_config(), 0, flights, tmp_path, 1, capture=fail_flight_1)
        return
    with pytest.raises(FlightError) as info:
        backends.run_local(tiny_config(), 0, flights, tmp_path, workers, capture=fail_flight_1)
    assert str(info.value) == "flight-0001 failed: RuntimeError: kaput"


def test_a_dead_worker_is_one_line_naming_the_flight(tmp_path: Path) -> None:
    with pytest.raises(FlightError) as info:
        backends.run_local(tiny_config(), 0, FAKE_FLIGHTS[:2], tmp_path, 2, capture=die)
    message = str(info.value)
    assert "\n" not in message and "BrokenProcessPool" in message
    assert message.startswith(("flight-0000 failed", "flight-0001 failed"))


@pytest.mark.parametrize("backend", sorted(backends.BACKENDS))
def test_infeasible_flights_are_refused_before_anything_is_dispatched(
    tmp_path: Path, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    def never(*args, **kwargs) -> None:
        raise AssertionError("a backend was started")

    monkeypatch.setitem(backends.BACKENDS, backend, never)
    cfg = tiny_config()
    cramped = GenerationConfig(
        dataset=cfg.dataset,
        town=type(cfg.town)(extent_m=200.0, texture_m_per_px=0.2),
        swarm=type(cfg.swarm)(num_uavs=2, clearance_m=45.0),
        rig=cfg.rig,
    )
    with pytest.raises(ConfigError, match=r"swarm\.clearance_m.*\(flight-0000\)"):
        pipeline.generate(cramped, seed=TINY_SEED, out=tmp_path / "out", backend=backend)
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- Ray
@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray")
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def test_ray_backend_retries_killed_tasks_and_matches_local(
    ray_cluster, tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    crashes = tmp_path / "crashes"
    capture = functools.partial(crash_once_then_capture, crashes)
    monkeypatch.setitem(
        backends.BACKENDS, "ray", functools.partial(backends.run_ray, capture=capture)
    )
    out = tmp_path / "ray"
    pipeline.generate(tiny_config(), seed=TINY_SEED, out=out, workers=2, backend="ray")
    assert len(list(crashes.iterdir())) == 3  # every flight's first attempt died
    assert tree_digest(out) == tree_digest(tiny_dataset)


def test_ray_does_not_retry_a_user_error(ray_cluster, tmp_path: Path) -> None:
    attempts = tmp_path / "attempts"
    capture = functools.partial(count_then_refuse, attempts)
    with pytest.raises(FlightError) as info:
        backends.run_ray(tiny_config(), 0, FAKE_FLIGHTS[:1], tmp_path, 2, None, capture=capture)
    assert str(info.value) == (
        "flight-0000 failed: config error: swarm.clearance_m: refused by the test"
    )
    assert attempts.read_text().count("attempt") == 1
