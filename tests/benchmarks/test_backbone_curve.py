"""benchmarks/backbone_curve.py: a bad override stops it before any work; a run of the quick
plan names its runs by their override, and a rerun scores the finished runs as they are."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks import backbone_curve


def test_a_bad_override_exits_2_before_any_work(tmp_path: Path, capsys) -> None:
    data, out = tmp_path / "data", tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        backbone_curve.main(["--data", str(data), "--out", str(out), "--set", "model.grid.nope=1"])
    assert exit_.value.code == 2
    assert "--set:" in capsys.readouterr().err
    assert not data.exists() and not out.exists()


@pytest.mark.slow
def test_a_rerun_scores_the_finished_runs_as_they_are(tmp_path: Path) -> None:
    data, out, results = tmp_path / "data", tmp_path / "out", tmp_path / "results"
    argv = ["--data", str(data), "--out", str(out), "--results", str(results), "--size", "quick"]
    argv += ["--steps", "2", "--set", "model.grid.m_per_cell=4", "--resamples", "20"]
    assert backbone_curve.main(argv) == 0
    run = out / "run-backbone-2-m_per_cell=4"
    assert json.loads((run / "config.json").read_text())["model"]["grid"]["m_per_cell"] == 4.0
    first = json.loads((results / "curve.json").read_text())["points"]
    assert first[0]["train_s"] > 0 and first[0]["row"]["run"] == "2steps m_per_cell=4"
    weights = (run / "checkpoint.pt").read_bytes()
    assert backbone_curve.main(argv) == 0
    again = json.loads((results / "curve.json").read_text())["points"]
    assert again[0]["train_s"] is None and (run / "checkpoint.pt").read_bytes() == weights
    assert again[0]["row"]["ap50"] == first[0]["row"]["ap50"]
    timings = json.loads((results / "timings.json").read_text())
    assert "train backbone 2 steps m_per_cell=4" not in timings  # nothing trained this time
    assert "score backbone 2 steps m_per_cell=4" in timings
