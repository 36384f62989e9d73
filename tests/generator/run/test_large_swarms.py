"""Swarms of 10 and 16 UAVs end to end: the swarm10 preset generates, validates, loads in the
nuscenes-devkit and in the torch dataset, with no two vehicles intersecting, and Where2comm
trains and detects on it with every UAV as an agent."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

matplotlib.use("Agg")

from nuscenes.nuscenes import NuScenes  # noqa: E402

from coperception_uavs.core import config  # noqa: E402
from devkit.dataset import CoUAVs  # noqa: E402
from devkit.torch_dataset import CollabDetectionDataset  # noqa: E402
from devkit.validate import validate  # noqa: E402
from generator.run import pipeline  # noqa: E402
from model.scoring.infer import Setting, load_detector, predict  # noqa: E402
from model.training import train  # noqa: E402
from tests.model.conftest import small_run_config  # noqa: E402

CPU = torch.device("cpu")

#: The swarm10 preset cut to a tiny run: one town and altitude, a discipline and a dynamic
#: flight of 2 keyframes with one sweep between them, small pictures.
SMALL_RUN = (
    "dataset.towns=[downtown]",
    "dataset.altitudes_m=[40]",
    "dataset.discipline_per_cell=1",
    "dataset.samples_per_flight=2",
    "dataset.sweeps_per_sample=1",
    "dataset.split_fractions=[1.0, 0.0, 0.0]",
    "rig.width=320",
    "rig.height=180",
    "town.extent_m=480",
    "town.texture_m_per_px=0.5",
)


def _footprint(box) -> Polygon:
    return Polygon(box.bottom_corners()[:2].T)


@pytest.mark.slow
@pytest.mark.parametrize(("num_uavs", "flights"), [(10, 2), (16, 1)])
def test_large_swarm_generates_validates_and_loads(num_uavs, flights, tmp_path: Path) -> None:
    overrides = (*SMALL_RUN, f"swarm.num_uavs={num_uavs}", f"dataset.max_flights={flights}")
    cfg = config.resolve("swarm10", overrides=overrides)
    root = tmp_path / "dataroot"
    pipeline.generate(cfg, seed=3, out=root)
    report = validate(root)
    assert report.ok, report.format()

    nusc = NuScenes(cfg.dataset.version, str(root), verbose=False)
    assert len(nusc.scene) == flights and len(nusc.sample) == 2 * flights
    assert len(nusc.sample_data) == 3 * flights * 5 * num_uavs
    intersecting = 0
    for sample in nusc.sample:
        assert len(sample["data"]) == 5 * num_uavs
        footprints = [_footprint(nusc.get_box(token)) for token in sample["anns"]]
        assert footprints, "no vehicle annotated"
        intersecting += sum(
            a.intersection(b).area > 1e-6
            for i, a in enumerate(footprints)
            for b in footprints[i + 1 :]
        )
    assert intersecting == 0

    data = CoUAVs(root)
    sample = data.samples(data.flights[0].name)[0]
    assert [agent.uav for agent in data.agents(sample)] == list(range(num_uavs))
    item = CollabDetectionDataset(root, "train")[0]
    assert item["images"].shape[:2] == (num_uavs, 5)
    assert item["ego2global"].shape == (num_uavs, 4, 4)
    assert np.isfinite(item["ego2global"].numpy()).all()

    run = train.train(root, tmp_path / "w2c", small_run_config("where2comm", steps=1), device="cpu")
    detector, run_cfg = load_detector(run.run_dir, CPU)
    first = next(predict(detector, run_cfg, root, "train", Setting(), device=CPU))
    assert first.agent_ids == list(range(num_uavs)) and len(first.detections) == num_uavs


@pytest.mark.slow
def test_every_flight_of_the_swarm10_preset_plans() -> None:
    cfg = config.preset("swarm10")
    assert cfg.swarm.num_uavs == 10
    pipeline.check_flights(cfg, 0, config.flight_plan(cfg))  # raises ConfigError if one cannot
