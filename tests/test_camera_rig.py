"""The camera rig in one place (docs/architecture.md, "How to add a camera"): one more entry in
``schema.RIG`` gives a dataset with that camera on every UAV, read back by the devkit and the
torch dataset with one more view, mounted as the entry says."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coperception_uavs.core import geometry, schema
from tests.conftest import TINY_SEED, tiny_config

#: A sixth camera: forward, 20° below the horizon ("NOSE" has no "_", as channel names need).
NOSE = schema.CameraMount("NOSE", 0.0, -20.0)


@pytest.fixture(scope="module")
def six_camera_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from generator.run import pipeline

    rig = (*schema.RIG, NOSE)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(schema, "RIG", rig)
        patch.setattr(schema, "DIRECTIONS", tuple(m.direction for m in rig))
        patch.setattr(schema, "RIG_MOUNTS", {m.direction: (m.yaw_deg, m.pitch_deg) for m in rig})
        cfg = tiny_config()
        root = tmp_path_factory.mktemp("six") / "dataroot"
        pipeline.generate(cfg, seed=TINY_SEED, out=root, workers=1)
        yield root


def test_the_rig_is_one_table_that_the_names_and_mounts_follow() -> None:
    assert tuple(m.direction for m in schema.RIG) == schema.DIRECTIONS
    assert {m.direction: (m.yaw_deg, m.pitch_deg) for m in schema.RIG} == schema.RIG_MOUNTS
    assert all("_" not in m.direction for m in schema.RIG)  # channel names split on "_"


def test_one_rig_entry_adds_a_camera_to_every_uav_in_the_written_and_read_dataset(
    six_camera_dataset: Path,
) -> None:
    from devkit.dataset import CoUAVs
    from devkit.torch_dataset import CollabDetectionDataset

    assert schema.RIG[-1] == NOSE  # the patched rig, which the readers parse channels by
    db = CoUAVs(six_camera_dataset)
    sample = db.nusc.sample[0]
    channels = [c for c in sample["data"] if c.startswith("CAM_")]
    assert sorted(channels) == sorted(
        schema.channel_name(m.direction, uav) for uav in range(2) for m in schema.RIG
    )
    agents = db.agents(sample["token"])
    assert [list(a.cameras) for a in agents] == [list(schema.DIRECTIONS)] * 2
    for agent in agents:
        view = agent.cameras["NOSE"]
        expected = geometry.camera_mount_rotation(NOSE.yaw_deg, NOSE.pitch_deg)
        np.testing.assert_allclose(view.cam_to_ego[:3, :3], expected, atol=1e-6)

    item = CollabDetectionDataset(six_camera_dataset, None)[0]
    assert item["images"].shape[:2] == (2, 6) and item["cam2ego"].shape[:2] == (2, 6)
