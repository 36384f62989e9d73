"""The written ego_pose and sample_annotation records against the scene recomputed from the
config and seed (``prepare_flight``: towns, traffic and swarm, nothing rendered).

A constant offset in every translation, a swapped quaternion order, a record filed under another
sample or a prev/next chain that skips a sample would each fail here.
"""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from coperception_uavs.core import config, schema
from coperception_uavs.core.tokens import make_token
from generator.scene.flight import FlightScene, prepare_flight
from generator.scene.traffic import STOPPED_MPS
from tests.conftest import TINY_SEED, tiny_config

ATOL = 2e-9  # the writer rounds to 1e-9


def _table(root: Path, name: str) -> dict[str, dict]:
    records = json.loads((root / tiny_config().dataset.version / f"{name}.json").read_text())
    return {r["token"]: r for r in records}


@pytest.fixture(scope="module")
def scenes() -> list[FlightScene]:
    cfg = tiny_config()
    return [prepare_flight(cfg, TINY_SEED, spec) for spec in config.flight_plan(cfg)]


def _timestamp(flight: int, sample: int) -> int:
    """2026-01-01 UTC, flights an hour apart, samples ``sample_interval_s`` apart (µs)."""
    epoch = int(datetime(2026, 1, 1, tzinfo=timezone.utc).timestamp()) * 1_000_000
    return (
        epoch
        + flight * 3_600_000_000
        + round(sample * tiny_config().dataset.sample_interval_s * 1e6)
    )


def _same_rotation(q: list[float], expected: np.ndarray) -> None:
    q = np.asarray(q)
    sign = 1.0 if float(np.dot(q, expected)) >= 0 else -1.0  # q and -q are one rotation
    np.testing.assert_allclose(sign * q, expected, atol=ATOL, rtol=0)


def test_every_ego_pose_is_its_uavs_pose_at_the_sample_time(
    tiny_dataset: Path, scenes: list[FlightScene]
) -> None:
    ego, checked = _table(tiny_dataset, "ego_pose"), 0
    for scene in scenes:
        f = scene.spec.index
        for s, t in enumerate(scene.times_s):
            positions, quaternions = scene.swarm.poses(t)
            for k in range(tiny_config().swarm.num_uavs):
                for direction in schema.DIRECTIONS:
                    channel = schema.channel_name(direction, k)
                    rec = ego[make_token(TINY_SEED, "ego_pose", f, s, channel)]
                    assert rec["timestamp"] == _timestamp(f, s)
                    np.testing.assert_allclose(rec["translation"], positions[k], atol=ATOL, rtol=0)
                    _same_rotation(rec["rotation"], quaternions[k])
                    checked += 1
    assert checked == len(ego)


def test_every_sample_annotation_is_its_vehicle_at_the_sample_time(
    tiny_dataset: Path, scenes: list[FlightScene]
) -> None:
    annotations = _table(tiny_dataset, "sample_annotation")
    attributes = {r["token"]: r["name"] for r in _table(tiny_dataset, "attribute").values()}
    categories = {r["token"]: r["name"] for r in _table(tiny_dataset, "category").values()}
    instances = _table(tiny_dataset, "instance")
    checked = {"moving": 0, "stopped": 0, "parked": 0}
    for scene in scenes:
        f = scene.spec.index
        for s, t in enumerate(scene.times_s):
            states = scene.traffic.state(t)
            for i, vehicle in enumerate(scene.traffic.vehicles):
                rec = annotations.get(
                    make_token(TINY_SEED, "sample_annotation", f, s, vehicle.instance)
                )
                if rec is None:  # no camera saw it
                    continue
                assert rec["sample_token"] == make_token(TINY_SEED, "sample", f, s)
                instance = instances[rec["instance_token"]]
                assert categories[instance["category_token"]] == vehicle.category
                w, length, h = vehicle.size
                np.testing.assert_allclose(rec["size"], [w, length, h], atol=ATOL, rtol=0)
                x, y = states.xy[i]
                np.testing.assert_allclose(rec["translation"], [x, y, h / 2], atol=ATOL, rtol=0)
                yaw = states.yaw[i]
                _same_rotation(rec["rotation"], np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
                (attribute,) = (attributes[a] for a in rec["attribute_tokens"])
                assert attribute == states.attribute[i]
                speed = float(np.linalg.norm(states.velocity[i]))
                motion = (
                    "parked" if vehicle.parked else "moving" if speed >= STOPPED_MPS else "stopped"
                )
                assert attribute == f"vehicle.{motion}", (speed, vehicle.parked)
                checked[motion] += 1
    assert sum(checked.values()) == len(annotations)
    assert checked["moving"] > 0 and checked["parked"] > 0, checked


def test_the_annotation_chain_moves_each_box_with_its_vehicle(
    tiny_dataset: Path, scenes: list[FlightScene]
) -> None:
    """``next`` is the vehicle's next annotation (a later sample of the flight, none skipped), and
    following it moves the box by exactly the vehicle's displacement: the finite-difference
    velocity nuScenes derives is the traffic's."""
    annotations, steps = _table(tiny_dataset, "sample_annotation"), 0
    dt = tiny_config().dataset.sample_interval_s
    sample_at = {
        make_token(TINY_SEED, "sample", scene.spec.index, s): (scene, s)
        for scene in scenes
        for s in range(len(scene.times_s))
    }
    for rec in annotations.values():
        if not rec["next"]:
            continue
        nxt = annotations[rec["next"]]
        (scene, s), (next_scene, s_next) = (
            sample_at[rec["sample_token"]],
            sample_at[nxt["sample_token"]],
        )
        assert nxt["prev"] == rec["token"] and nxt["instance_token"] == rec["instance_token"]
        assert next_scene is scene and s_next > s
        (vehicle,) = (
            v
            for v in scene.traffic.vehicles
            if make_token(TINY_SEED, "instance", scene.spec.index, v.instance)
            == rec["instance_token"]
        )
        f = scene.spec.index
        skipped = [
            make_token(TINY_SEED, "sample_annotation", f, k, vehicle.instance)
            for k in range(s + 1, s_next)
        ]
        assert not set(skipped) & set(annotations)
        i = scene.traffic.vehicles.index(vehicle)
        t, t_next = scene.times_s[s], scene.times_s[s_next]
        assert t_next - t == pytest.approx((s_next - s) * dt, abs=1e-9)
        expected = (scene.traffic.state(t_next).xy[i] - scene.traffic.state(t).xy[i]) / (t_next - t)
        written = np.subtract(nxt["translation"], rec["translation"])[:2] / (t_next - t)
        np.testing.assert_allclose(written, expected, atol=1e-7, rtol=0)
        steps += 1
    assert steps > 0
