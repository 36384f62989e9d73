"""model.results.plots and the report: which rows the plots and the report's tables take."""

from __future__ import annotations

from pathlib import Path

from model.results import plots
from model.results.report import report_sections
from model.results.rows import full_budget_rows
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


def test_blind_ego_rows_have_their_own_section_and_stay_out_of_the_sighted_tables() -> None:
    sighted = result_row("where2comm", run="seed0", test_set="discipline", log2=20.0, ap50=0.4)
    blind = result_row(
        "where2comm", run="seed0", test_set="discipline", log2=20.0, ap50=0.1, blind_ego=True
    )
    rows = [sighted, blind]
    assert plots.plotted_rows(rows) == [sighted]
    assert full_budget_rows(rows) == [sighted]
    sections = dict(report_sections(rows))
    assert sections["Table 3 layout (discipline test flights, one round, no noise)"] == [sighted]
    assert [s for h, s in sections.items() if h.startswith("Blind ego")] == [[blind]]
    # a cpuav evaluate --blind-ego run: every row blind, all of them plotted and tabled
    assert plots.plotted_rows([blind]) == [blind] and full_budget_rows([blind]) == [blind]
