"""The method registry (docs/architecture.md, "How to add a method"): every registered method
trains one step, scores one frame and appears in every table; its declared capabilities hold."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from model.config import HeadConfig, RunConfig, TrainConfig
from model.methods.registry import METHODS, build_detector, method, plan_for_budget, spec_of
from model.results import doc_tables
from model.results.report import report
from model.results.rows import table3_rows
from model.results.tables import format_table
from model.runtime.data import EncoderFeatures
from model.scoring.infer import detect
from model.training.objective import TrainingObjective
from tests.model.conftest import random_inputs, small_model_config
from tests.result_rows import result_row

AGENTS = 3


def _batch(agents: int = AGENTS) -> dict:
    """One collaborative sample as the dataset's collate gives it, with one box per agent."""
    inputs = random_inputs(agents)
    size = 16  # the small config's cells per side
    heatmap = torch.zeros(agents, 3, size, size)
    heatmap[:, 0, 8, 8] = 1.0
    item = {
        "images": inputs.images,
        "intrinsics": inputs.intrinsics,
        "cam2ego": inputs.cam2ego,
        "ego2global": inputs.ego2global,
        "heatmap": heatmap,
        "offset": torch.zeros(agents, 4, 2),
        "log_size": torch.zeros(agents, 4, 3),
        "rot": torch.zeros(agents, 4, 2),
        "z": torch.zeros(agents, 4, 1),
        "indices": torch.full((agents, 4), 8 * size + 8, dtype=torch.long),
        "mask": torch.tensor([[1, 0, 0, 0]] * agents, dtype=torch.bool),
    }
    return {"sample_token": ["t0"], **{k: v[None] for k, v in item.items()}}


@pytest.mark.parametrize("name", list(METHODS))
def test_every_method_trains_one_step_scores_one_frame_and_appears_in_every_table(
    name: str,
) -> None:
    torch.manual_seed(0)
    cfg = RunConfig(model=small_model_config(name), train=TrainConfig(steps=1))
    detector = build_detector(cfg.model)
    assert spec_of(detector) is METHODS[name]
    objective = TrainingObjective(detector, 1.0, EncoderFeatures())
    before = {n: p.detach().clone() for n, p in detector.named_parameters()}
    optimizer = torch.optim.Adam(detector.parameters(), lr=1e-2)
    loss, _ = objective(_batch(), [plan_for_budget(detector, 1.0, 1)])
    assert math.isfinite(float(loss.detach()))
    loss.backward()
    optimizer.step()
    changed = [n for n, p in detector.named_parameters() if not torch.equal(p, before[n])]
    assert any(n.startswith("head.") for n in changed), name

    detector.eval()
    inputs = random_inputs(AGENTS, seed=1)
    with torch.inference_mode():
        features = detector.encoder(
            inputs.images, inputs.intrinsics, inputs.cam2ego, inputs.ego2global
        )
        boxes, comm = detect(
            detector, features, inputs.ego2global, plan_for_budget(detector, 1.0, 1), HeadConfig()
        )
    assert len(boxes) == AGENTS

    town = {"downtown": {"ap50": 0.25, "num_gt": 1}}
    recall = {"recall_own": 0.5, "recall_neighbour_only": 0.25, "neighbour_only_share": 0.1}
    row = result_row(name, test_set="discipline", breakdowns={"by_town": town}, extras=recall)
    title = METHODS[name].title
    assert f"| {title} |" in format_table([row])
    assert [r.method for r in table3_rows([row])] == [name]
    # the report: Table 3, the three breakdowns and the recall split
    assert report([row], [], {}, plan="", command="").count(f"| {title} |") == 5
    results = doc_tables.Results(Path(), [row], {}, {}, [])
    for table in ("table3", "by_town", "by_altitude", "by_formation", "by_visibility"):
        assert f"| {name} |" in doc_tables.TABLES[table](results), table


@pytest.mark.parametrize("name", list(METHODS))
def test_declared_capabilities_match_what_the_detector_does(name: str) -> None:
    spec = METHODS[name]
    detector = build_detector(small_model_config(name)).eval()
    inputs = random_inputs(AGENTS, seed=2)
    with torch.inference_mode():
        features = detector.encoder(
            inputs.images, inputs.intrinsics, inputs.cam2ego, inputs.ego2global
        )
        # Every peak kept, so that late fusion has boxes to send from an untrained head.
        everything = HeadConfig(score_threshold=0.0)
        _, comm = detect(
            detector, features, inputs.ego2global, plan_for_budget(detector, 1.0, 1), everything
        )
    sent = sum(c.honest_bytes for c in comm)
    assert (sent > 0) == (spec.sends != "nothing"), (name, sent)
    assert hasattr(detector, "detect") == (spec.fuses == "boxes")
    assert hasattr(detector, "smoothing") or not spec.budgeted


def test_an_unknown_method_is_a_config_error_naming_every_registered_one() -> None:
    from coperception_uavs.core.errors import ConfigError

    with pytest.raises(ConfigError, match="allowed: " + ", ".join(METHODS)):
        method("where3comm")


def test_cpuav_methods_prints_one_row_per_registered_method(capsys) -> None:
    from coperception_uavs.cli import main

    assert main(["methods"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")][1:]
    assert [row.split("|")[1].strip() for row in rows] == list(METHODS)
    for row, spec in zip(rows, METHODS.values(), strict=True):
        assert spec.title in row and spec.sends in row
