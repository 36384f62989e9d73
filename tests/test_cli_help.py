"""``cpuav``: every option documented; ``stats`` options; errors stay one line whatever the path."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from coperception_uavs import cli


def _parsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return {"cpuav": parser} | dict(sub.choices)


def test_every_option_of_every_subcommand_has_help():
    parsers = _parsers()
    assert set(parsers) >= {
        "generate",
        "merge",
        "validate",
        "preview",
        "render",
        "stats",
        "train",
        "evaluate",
        "demo",
    }
    undocumented = [
        f"{name} {'/'.join(a.option_strings) or a.dest}"
        for name, parser in parsers.items()
        for a in parser._actions
        if not isinstance(a, argparse._HelpAction) and not (a.help and a.help.strip())
    ]
    assert undocumented == []
    (sub,) = [a for a in parsers["cpuav"]._actions if isinstance(a, argparse._SubParsersAction)]
    assert all(choice.help and choice.help.strip() for choice in sub._choices_actions)


def test_stats_option_defaults_are_the_library_defaults():
    from devkit import stats

    args = cli.build_parser().parse_args(["stats", "DATAROOT"])
    assert (args.min_pixels, args.square_m) == (stats.DEFAULT_MIN_PIXELS, stats.DEFAULT_SQUARE_M)


@pytest.mark.parametrize(
    "option",
    [
        ["--min-pixels", "0"],
        ["--min-pixels", "2.5"],
        ["--square-m", "nan"],
        ["--square-m", "inf"],
        ["--square-m", "1e999"],
        ["--square-m", "-3"],
        ["--square-m", "wide"],
    ],
)
def test_bad_stats_options_are_one_line(option: list[str], capsys: pytest.CaptureFixture[str]):
    assert cli.main(["stats", "DATAROOT", *option]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert option[0] in line


def test_stats_json_carries_the_new_parts(tiny_dataset: Path, capsys: pytest.CaptureFixture[str]):
    argv = ["stats", str(tiny_dataset), "--json", "--min-pixels", "5", "--square-m", "50"]
    assert cli.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["collaboration"]["min_pixels"], out["collaboration"]["square_m"]) == (5, 50.0)
    assert set(out["by_split"]) == {"train", "val", "test"}
    assert {"downtown", "suburb", "all"} <= set(out["motion_by_town"])
    assert cli.main(["stats", str(tiny_dataset)]) == 0
    table = capsys.readouterr().out
    assert "collaboration potential" in table and "96 m square" in table and "parked" in table


@pytest.mark.parametrize(
    "path", ["a\nb", "line\rreturn", "sep\u2028arator", "x" * 300, "deep/" + "y" * 300 + "/z"]
)
@pytest.mark.parametrize("command", ["validate", "stats"])
def test_any_path_fails_in_one_line(
    command: str, path: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    """Line breaks in a path are escaped; a name the system refuses (too long) is one line too."""
    assert cli.main([command, str(tmp_path / path)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
