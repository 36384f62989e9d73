"""``collaborate(..., receivers=)``: fusing and decoding the last round for some egos alone
gives exactly those egos' rows of the whole pass, for every method, and the blind and stale
passes built on it keep their results."""

from __future__ import annotations

import pytest
import torch

from model.methods.registry import METHODS, build_detector, plan_for_budget
from tests.model.conftest import random_inputs, small_model_config

A = 4
#: Fusing fewer egos changes the matrix shapes, so float sums may round differently.
TOLERANCE = 1e-5


def _open_detector(name: str) -> torch.nn.Module:
    """A fresh detector whose neighbours weigh in fully (trust offsets at 0), so a wrong row
    of a neighbour's map would show."""
    torch.manual_seed(0)
    detector = build_detector(small_model_config(name)).eval()
    with torch.no_grad():
        for trust in detector.trust_parameters():
            trust.zero_()
    return detector


def _assert_rows(part, whole, rows: list[int], label: str) -> None:
    torch.testing.assert_close(part, whole[rows], atol=TOLERANCE, rtol=0, msg=label)


@pytest.mark.parametrize("rounds", [1, 2])
@pytest.mark.parametrize("name", sorted(METHODS))
def test_the_receivers_rows_are_those_of_the_whole_pass(name: str, rounds: int) -> None:
    detector = _open_detector(name)
    inputs = random_inputs(agents=A, seed=4)
    plan = plan_for_budget(detector, 1.0, rounds)
    with torch.no_grad():
        features = detector.encode(inputs)
        whole = detector.collaborate(features, inputs.ego2global, plan)
        for rows in ([2], [3, 0]):
            part = detector.collaborate(features, inputs.ego2global, plan, torch.tensor(rows))
            for field, maps in part.final._asdict().items():
                _assert_rows(maps, getattr(whole.final, field), rows, field)
            if whole.rounds:
                last, full = part.rounds[-1], whole.rounds[-1]
                _assert_rows(last.attention, full.attention, rows, "attention")
                if full.features is not None:
                    _assert_rows(last.features, full.features, rows, "features")
                assert len(part.comm) == len(whole.comm)
                for got, want in zip(part.comm, whole.comm, strict=True):
                    assert (got.sender, got.receiver, got.honest_bytes) == (
                        want.sender,
                        want.receiver,
                        want.honest_bytes,
                    )
    if name in ("where2comm", "v2vnet", "v2xvit", "disconet", "when2com"):
        # the neighbours did count: an ego's row differs from its single-agent map
        assert not torch.allclose(whole.final.heatmap, whole.single.heatmap, atol=1e-3)
