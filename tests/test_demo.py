"""The demo's closing lines, on hand-made result rows (the whole demo runs in `make demo`)."""

from __future__ import annotations

import dataclasses

import pytest

from coperception_uavs.cli import demo
from tests.result_rows import result_row

ROW = result_row(
    "where2comm",
    log2=20.0,
    honest_bytes=1e6,
    ap30=0.25,
    ap50=0.125,
    ap70=0.0,
    num_frames=4,
    num_gt=10,
)


def test_the_closing_line_compares_val_with_the_training_split(capsys: pytest.CaptureFixture):
    val = [
        dataclasses.replace(ROW, budget=0.01, ap50=0.5),
        dataclasses.replace(ROW, rounds=2, ap50=0.5),
        dataclasses.replace(ROW, loc_noise_m=0.4, ap50=0.5),
        ROW,
    ]
    train_row = dataclasses.replace(ROW, ap30=0.875, ap50=0.75)
    demo._explain_ap(demo.full_budget_row(val), train_row, 40)
    out = capsys.readouterr().out
    assert "val AP@0.5 12.5, AP@0.3 25.0" in out
    assert "training samples AP@0.5 75.0, AP@0.3 87.5" in out
    assert "40 steps" in out
    assert "shows that the model learns" in out


def test_the_closing_line_says_when_training_shows_no_learning(capsys: pytest.CaptureFixture):
    train_row = dataclasses.replace(ROW, ap50=ROW.ap50 + demo.LEARNING_MARGIN / 2)
    demo._explain_ap(ROW, train_row, 5)
    out = capsys.readouterr().out
    assert "5 steps" in out and "too few steps to show learning" in out
    assert "shows that the model learns" not in out
