"""Runs named in evaluate's output: a label per checkpoint, table rows and plot legend entries
that say which run they came from where several runs share a method."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from devkit import plots
from model.results.rows import ResultRow, naming
from model.results.tables import format_table
from model.scoring.evaluation import run_labels


def _row(method: str, run: str, ap50: float, log2_bytes: float, **kw) -> ResultRow:
    values = dict(
        method=method,
        budget=1.0 if method == "where2comm" else 0.0,
        rounds=1,
        smoothing=True,
        selection="topk",
        threshold=None,
        loc_noise_m=0.0,
        paper_log2_bytes=log2_bytes,
        honest_bytes=2**log2_bytes if log2_bytes else 0.0,
        honest_log2_bytes=log2_bytes + 0.5 if log2_bytes else 0.0,
        ap30=ap50,
        ap50=ap50,
        ap70=ap50,
        num_frames=4,
        num_gt=10,
        run=run,
    )
    return ResultRow(**{**values, **kw})


#: Two runs of Where2comm (a budget sweep each), one of the no-collaboration baseline.
ROWS = [
    *(_row("where2comm", "w2c", ap, b, budget=f) for ap, b, f in ((0.3, 12, 0.1), (0.4, 16, 1))),
    *(
        _row("where2comm", "w2c-long", ap, b, budget=f)
        for ap, b, f in ((0.5, 12, 0.1), (0.6, 16, 1))
    ),
    _row("no_collab", "base", 0.2, 0.0),
]


def test_checkpoints_are_labelled_by_their_run_folder() -> None:
    given = ["runs/w2c/checkpoint.pt", "runs/w2c-long", "old/a/checkpoint.pt", "new/a"]
    assert run_labels(given) == ["w2c", "w2c-long", "old-a", "new-a"]
    assert run_labels(["best.pt", "best.pt"]) == [
        f"{Path.cwd().name}-best",
        f"{Path.cwd().name}-best-2",
    ]
    assert all("/" not in label for label in run_labels(["/abs/x/w2c", "/abs/y/w2c"]))


def test_rows_of_several_runs_of_one_method_are_named_by_their_run() -> None:
    name = naming(ROWS)
    assert [name(r) for r in ROWS] == [
        "Where2comm (w2c)",
        "Where2comm (w2c)",
        "Where2comm (w2c-long)",
        "Where2comm (w2c-long)",
        "No Collaboration",
    ]
    table = format_table(ROWS).splitlines()[2:]
    assert [line.split(" | ")[0] for line in table] == [f"| {name(r)}" for r in ROWS]
    single = [replace(r, run="w2c") for r in ROWS if r.method == "where2comm"][:1]
    assert format_table(single).splitlines()[2].startswith("| Where2comm | 0.1 |")


def test_each_run_has_its_own_legend_entry_and_colour(tmp_path: Path, monkeypatch) -> None:
    legends = {}
    save = plots._save

    def spy(plt, fig, ax, path, xlabel):
        save(plt, fig, ax, path, xlabel)
        handles, labels = ax.get_legend_handles_labels()
        legends[path.name] = dict(zip(labels, handles, strict=True))

    monkeypatch.setattr(plots, "_save", spy)
    plots.write_plots(ROWS, tmp_path, name=naming(ROWS))
    tradeoff = legends["tradeoff.png"]
    assert {"Where2comm (w2c)", "Where2comm (w2c-long)", "No Collaboration (sends nothing)"} <= set(
        tradeoff
    )
    runs = [tradeoff[f"Where2comm ({run})"].get_color() for run in ("w2c", "w2c-long")]
    assert runs[0] != runs[1]
    assert {"Where2comm (w2c), 1 round", "Where2comm (w2c-long), 1 round"} <= set(
        legends["multiround.png"]
    )
