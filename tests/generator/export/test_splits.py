"""generator.export.nuscenes_writer.assign_splits: flights per split from the fractions; a split
of fraction 0 gets none (a test-only or train-only set is what it says)."""

from __future__ import annotations

from collections import Counter

import pytest

from coperception_uavs.core import config
from generator.export.nuscenes_writer import assign_splits


def _counts(fractions: tuple[float, float, float], flights: int) -> Counter:
    cfg = config.resolve(
        "small",
        overrides=[
            "dataset.towns=[downtown]",
            "dataset.altitudes_m=[40]",
            f"dataset.discipline_per_cell={flights}",
            "dataset.dynamic_per_cell=0",
            f"dataset.split_fractions={list(fractions)}",
        ],
    )
    splits = assign_splits(cfg, seed=3)
    assert len(splits) == len(config.flight_plan(cfg)) == flights
    return Counter(splits.values())


@pytest.mark.parametrize("flights", [1, 2, 3, 18])
def test_a_split_of_fraction_zero_gets_no_flight(flights: int) -> None:
    assert _counts((0.0, 0.0, 1.0), flights) == {"test": flights}
    assert _counts((1.0, 0.0, 0.0), flights) == {"train": flights}
    assert _counts((0.0, 1.0, 0.0), flights) == {"val": flights}
    assert set(_counts((0.0, 0.5, 0.5), flights)) <= {"val", "test"}


def test_fractions_round_and_every_split_of_a_fraction_holds_a_flight() -> None:
    assert _counts((0.7, 0.15, 0.15), 18) == {"train": 12, "val": 3, "test": 3}
    assert _counts((0.7, 0.15, 0.15), 4) == {"train": 2, "val": 1, "test": 1}
    assert _counts((0.9, 0.05, 0.05), 3) == {"train": 1, "val": 1, "test": 1}
    assert _counts((0.5, 0.0, 0.5), 3) == {"train": 1, "test": 2}
