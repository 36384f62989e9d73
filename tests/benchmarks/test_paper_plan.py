"""The paper benchmark trains the collaboration with the swarm it is scored on."""

from __future__ import annotations

import pytest

from benchmarks.paper_benchmark import PLANS, run_config
from model.runtime.data import dataset_config


@pytest.mark.parametrize("size", sorted(PLANS))
def test_every_plan_trains_the_collaboration_on_every_agent_of_a_sample(size: str) -> None:
    plan = PLANS[size]
    cfg = run_config("where2comm", plan.collab_steps, agents=plan.collab_agents, plan=plan)
    assert cfg.train.max_agents == 0
    assert dataset_config(cfg).max_agents is None  # every agent, as scoring takes them
