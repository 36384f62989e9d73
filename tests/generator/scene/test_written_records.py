"""The written ego_pose and sample_annotation records against the scene they come from: the
swarm's poses and the traffic's states at the sample times, recomputed here without rendering.
A constant offset, a swapped quaternion order or a record of the wrong time fails this."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from coperception_uavs.core import config, schema
from coperception_uavs.core.tokens import make_token
from generator.scene.flight import prepare_flight
from tests.conftest import TINY_SEED, tiny_config


@pytest.fixture(scope="module")
def tables(tiny_dataset: Path) -> dict[str, dict[str, dict]]:
    """ego_pose, sample_annotation and sample_data records by token."""
    root = tiny_dataset / tiny_config().dataset.version
    return {
        name: {r["token"]: r for r in json.loads((root / f"{name}.json").read_text())}
        for name in ("ego_pose", "sample_annotation", "sample_data")
    }


def test_records_follow_the_swarm_and_the_traffic(tables: dict[str, dict[str, dict]]) -> None:
    cfg = tiny_config()
    channels = [
        schema.channel_name(d, k) for k in range(cfg.swarm.num_uavs) for d in schema.DIRECTIONS
    ]
    poses = annotations = 0
    for spec in config.flight_plan(cfg):
        scene = prepare_flight(cfg, TINY_SEED, spec)
        for index, t in enumerate(scene.times_s):
            positions, quaternions = scene.swarm.poses(t)
            for channel in channels:
                _, k = schema.parse_channel(channel)
                ego = tables["ego_pose"][
                    make_token(TINY_SEED, "ego_pose", spec.index, index, channel)
                ]
                np.testing.assert_allclose(ego["translation"], positions[k], atol=1e-6)
                np.testing.assert_allclose(ego["rotation"], quaternions[k], atol=1e-9)
                key = (spec.index, index, channel)
                sd = tables["sample_data"][make_token(TINY_SEED, "sample_data", *key)]
                assert sd["ego_pose_token"] == ego["token"] and sd["timestamp"] == ego["timestamp"]
                poses += 1
            state = scene.traffic.state(t)
            centres, rotations = state.centers(scene.traffic.vehicles), state.quaternions()
            for i, vehicle in enumerate(scene.traffic.vehicles):
                token = make_token(
                    TINY_SEED, "sample_annotation", spec.index, index, vehicle.instance
                )
                ann = tables["sample_annotation"].get(token)
                if ann is None:  # not visible in this sample
                    continue
                np.testing.assert_allclose(ann["translation"], centres[i], atol=1e-6)
                np.testing.assert_allclose(ann["rotation"], rotations[i], atol=1e-9)
                np.testing.assert_allclose(ann["size"], vehicle.size, atol=1e-9)
                attribute = make_token(TINY_SEED, "attribute", state.attribute[i])
                assert ann["attribute_tokens"] == [attribute]
                annotations += 1
    assert poses == len(config.flight_plan(cfg)) * cfg.dataset.samples_per_flight * len(channels)
    assert annotations >= 20 and annotations == len(tables["sample_annotation"])
