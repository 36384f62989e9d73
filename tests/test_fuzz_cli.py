"""Property-based fuzzing of ``cpuav``'s argument vectors (docs/architecture.md, "Bad input"):
every subcommand's arguments, right and wrong, give either success or exactly one stderr line
and exit status 2; generation and previews are stubbed, and every path points into a scratch
folder that holds no dataset, so readers fail fast (the config side: tests/test_fuzz.py)."""

from __future__ import annotations

import argparse
import contextlib
import io
from pathlib import Path
from typing import Any

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from coperception_uavs import cli
from coperception_uavs.core import config
from coperception_uavs.core.errors import ConfigError
from model import config as model_config
from tests.fuzzing import (
    FUZZ,
    OVERRIDES,
    SCALE,
    TEXT,
    TOO_DEEP,
    make_workspace,
)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_workspace(tmp_path_factory.mktemp("fuzz"))


# --------------------------------------------------------------------------- cpuav argv
def _subparsers() -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


COMMANDS = tuple(_subparsers())


def _values(workspace: Path, action: argparse.Action) -> st.SearchStrategy:
    """Argument values: right and wrong numbers, shards, lists, choices, paths, overrides, junk."""
    paths = [
        str(workspace / p)
        for p in ("empty", "missing", "file.txt", "good.yaml", "bad.yaml", "list.yaml", "deep.yaml")
    ]
    words = [
        "0",
        "1",
        "3",
        "-1",
        "2.5",
        "nan",
        "inf",
        "-inf",
        "1e999",
        "9" * 30,
        "",
        " ",
        "0/1",
        "1/2",
        "2/2",
        "-1/3",
        "3/0",
        "0,0.1,1",
        "1,2,3",
        "1,nan",
        "a,b",
        ",",
        "tiny",
        "paper",
        "enormous",
        "local",
        "cpu",
        "cuda",
        "auto",
        "val",
        "flight-0000",
        "swarm.num_uavs=3",
        "swarm.num_uavs=-1",
        "dataset.towns=[nowhere]",
        "a=b",
        "model.comm.rounds=9",
        "train.steps=.nan",
        "\udcff",
        "-",
        "a\nb",
        "x" * 300,
    ]
    choices = (
        list(action.choices) if action.choices and not isinstance(action.choices, dict) else []
    )
    relative = TEXT.filter(lambda t: not t.startswith(("-", "/")))  # junk stays in the scratch
    return st.sampled_from(paths + words + choices) | relative


@st.composite
def _argv(draw: st.DrawFn, command: str, workspace: Path) -> list[str]:
    """An argument vector for ``command``: its options (required ones mostly present) with
    drawn values, sometimes an unknown option or a stray word, in a drawn order."""
    groups: list[list[str]] = []
    for action in _subparsers()[command]._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        present = 9 if action.required or not action.option_strings else 5
        if draw(st.integers(0, 9)) >= present:
            continue
        values = _values(workspace, action)
        if action.nargs == 0:
            words = []
        elif action.nargs in ("+", "*"):
            words = draw(st.lists(values, min_size=1, max_size=3))
        elif action.nargs == "?":
            words = draw(st.lists(values, max_size=1))
        else:
            words = [draw(values)]
        flag = draw(st.sampled_from(action.option_strings)) if action.option_strings else None
        groups.append(([flag] if flag else []) + words)
    groups += draw(
        st.lists(
            st.sampled_from([["--bogus"], ["stray"], ["-q"], ["--help"], ["--out"]])
            | st.lists(TEXT, max_size=1),
            max_size=2,
        )
    )
    ordered = draw(st.permutations(groups))
    prefix = draw(st.sampled_from([[], [], ["-v"]]))
    return [*prefix, command, *(w for g in ordered for w in g)]


def _no_generation(cfg: config.GenerationConfig, **kwargs: Any) -> str:
    assert isinstance(cfg, config.GenerationConfig)
    return "stub: generation skipped"


def _no_preview(cfg: config.GenerationConfig, *args: Any) -> list[Path]:
    assert isinstance(cfg, config.GenerationConfig)
    return []


@pytest.fixture(scope="module")
def stubbed_cli(workspace: Path):
    """cli.main with generation and previews stubbed, run inside the scratch folder."""
    from generator.run import pipeline, preview

    with pytest.MonkeyPatch.context() as mp, contextlib.chdir(workspace):
        mp.setattr(pipeline, "generate", _no_generation)
        mp.setattr(preview, "write_preview", _no_preview)
        yield


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as e:  # argparse's --help and --version actions only
            assert e.code == 0 and out.getvalue().startswith(("usage:", "cpuav ")), argv
            assert not err.getvalue(), argv
            return 0, out.getvalue(), ""
    return code, out.getvalue(), err.getvalue()


def _check_cli(argv: list[str]) -> tuple[int, str, str]:
    code, out, err = _run(argv)
    event(f"exit status {code}")
    assert "Traceback" not in err and "Traceback" not in out, argv
    assert code in (0, 1, 2), (argv, code)
    if code == 2:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].strip(), (argv, err)
    return code, out, err


@pytest.mark.parametrize("command", COMMANDS)
@settings(FUZZ, max_examples=24 * SCALE)
@given(data=st.data())
def test_cli_arguments(command: str, data: st.DataObject, workspace: Path, stubbed_cli: None):
    """Drawn options of one subcommand: help, the (stubbed) job, a report, or one line and 2."""
    argv = data.draw(_argv(command, workspace), label="argv")
    code, out, _ = _check_cli(argv)
    if command == "generate" and code == 0 and "usage:" not in out:
        assert "stub: generation skipped" in out


@settings(FUZZ, max_examples=40 * SCALE)
@given(
    argv=st.lists(
        st.sampled_from([*COMMANDS, "--verbose", "-v", "--bogus", "frobnicate"]) | TEXT, max_size=4
    )
)
def test_cli_any_words(argv: list[str], stubbed_cli: None):
    """Any few words after ``cpuav``: commands, flags, junk."""
    _check_cli(argv)


@settings(FUZZ, max_examples=60 * SCALE)
@given(
    preset=st.sampled_from([[], ["--preset", "tiny"], ["--preset", "paper"], ["--preset", "x"]]),
    config_file=st.sampled_from([None, "good.yaml", "bad.yaml", "list.yaml", "deep.yaml", "empty"]),
    overrides=st.lists(OVERRIDES, max_size=3),
    seed=st.sampled_from(["0", "7", "-1", "x", str(2**70)]),
)
def test_cli_generate_configs(
    preset: list[str],
    config_file: str | None,
    overrides: list[str],
    seed: str,
    workspace: Path,
    stubbed_cli: None,
):
    """``cpuav generate`` with config options: one line and exit 2, or the (stubbed) run."""
    argv = ["generate", *preset, "--out", str(workspace / "out"), "--seed", seed]
    argv += ["--config", str(workspace / config_file)] if config_file else []
    argv += [word for text in overrides for word in ("--set", text)]
    code, out, _ = _check_cli(argv)
    assert code == 2 or "stub: generation skipped" in out, argv


# --------------------------------------------------------------------------- what the fuzzer found
@pytest.mark.parametrize(
    "override, key",
    [
        (f"town.extent_m={10**400}", "town.extent_m"),  # was OverflowError (int to float)
        ("traffic.vehicles_per_km_lane=.inf", "traffic.vehicles_per_km_lane"),  # was accepted
        ("traffic.vehicles_per_km_lane=1e6", "traffic.vehicles_per_km_lane"),  # was accepted
        ("annotation.range_m=.nan", "annotation.range_m"),
        ("annotation.bev_range_m=1.0e+300", "annotation.bev_m_per_cell"),  # a 4e300² BEV map
        ("train.seed=18446744073709551616", "train.seed"),  # torch.manual_seed overflowed
        ("dataset.discipline_per_cell=1000000000", "dataset.discipline_per_cell"),  # endless plan
        ("dataset.version=" + "v" * 300, "dataset.version"),  # ENAMETOOLONG at the first write
        ('dataset.version="a\\0b"', "dataset.version"),  # embedded NUL at the first write
        ("dataset.version=-rf", "dataset.version"),
        ("dataset.towns=" + "[" * 3000 + "]" * 3000, "dataset.towns"),  # was RecursionError
        ("swarm.'x'=1", "swarm.\"'x'\""),  # keys that are not plain names are quoted
    ],
)
def test_found_holes_are_config_errors_naming_the_key(override: str, key: str):
    resolve = model_config.resolve_run_config if override.startswith("train") else None
    with pytest.raises(ConfigError) as info:
        if resolve is not None:
            resolve(None, [override])
        else:
            config.resolve("tiny", None, [override])
    assert info.value.key == key and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "content",
    [b"a: " + b"[" * TOO_DEEP + b"]" * TOO_DEEP, b"swarm: {num_uavs: \xff}", b"\x00\x81"],
)
def test_unreadable_config_files_are_config_errors(content: bytes, tmp_path: Path):
    path = tmp_path / "c.yaml"
    path.write_bytes(content)
    for resolve in (
        lambda: config.resolve(None, path),
        lambda: model_config.resolve_run_config(path),
    ):
        with pytest.raises(ConfigError) as info:
            resolve()
        assert info.value.key == "--config" and str(path) in str(info.value)


def test_empty_key_is_named():
    with pytest.raises(ConfigError) as info:
        config.from_dict({"": {}})
    assert str(info.value).startswith("config error: '': unknown key")
