"""model.results.plots: the plots draw every run of the headline test set."""

from __future__ import annotations

from pathlib import Path

from model.results import plots
from tests.result_rows import result_row


def test_every_run_of_the_headline_test_set_is_plotted(tmp_path: Path) -> None:
    rows = [
        result_row("where2comm", run="seed0", test_set="discipline", log2=20.0),
        result_row("where2comm", run="seed1", test_set="discipline", log2=20.0),
        result_row("no_collab", run="seed1", test_set="discipline"),
        result_row("where2comm", run="seed0", test_set="dynamic", log2=20.0),
        result_row("late_fusion", log2=15.0),  # cpuav evaluate's rows name no test set
    ]
    assert plots.plotted_rows(rows) == [rows[0], rows[1], rows[2], rows[4]]
    paths = plots.write_plots(rows, tmp_path)
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)
