"""Property-based fuzzing of the bad-input contract (DESIGN.md, issue 11 "Bad input").

Config files, ``--set`` overrides and ``cpuav`` argument vectors for every subcommand, generated
with hypothesis. The properties:

- every failure is a :class:`UserError` (config errors name their key); through
  :func:`cli.main` it is exactly one line on stderr with exit status 2 and no traceback;
- every valid config round-trips through YAML unchanged, and is usable: its dataset version is a
  folder name, its flight plan is of a workable size, its integers fit 64 bits.

No fuzz case starts a long job: generation and previews are stubbed, and every dataset, part
and checkpoint path points into a scratch folder that holds no dataset, so readers fail fast.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import math
import os
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from coperception_uavs import cli, config, config_io, schema
from coperception_uavs.errors import ConfigError, UserError
from model import config as model_config
from model.methods import METHODS

FUZZ = settings(
    deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
#: ``CPUAV_FUZZ_SCALE=20 pytest tests/test_fuzz.py`` hunts 20 times longer (default: ~800 cases).
SCALE = int(os.environ.get("CPUAV_FUZZ_SCALE", "1"))
#: Keys a ConfigError may name besides a section of the input.
GENERIC_KEYS = ("<root>", "--config", "--set", "--preset", "preset")
INT64 = 2**63

# --------------------------------------------------------------------------- value strategies
#: Text as argv or YAML can carry it (no NUL; lone surrogates only as in undecodable argv bytes).
TEXT = st.text(
    st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12
)
NUMBERS = st.one_of(
    st.integers(min_value=-5, max_value=5),
    st.integers(),
    st.sampled_from([2**63, 2**64, -(2**63) - 1, 10**30, 10**400, -(10**400)]),
    st.floats(),  # NaN and ±inf included
    st.floats(min_value=-1e3, max_value=1e3),
)
SCALARS = st.one_of(st.none(), st.booleans(), NUMBERS, TEXT)
ANY_YAML = st.recursive(
    SCALARS,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(TEXT | st.integers(), inner, max_size=4)
    ),
    max_leaves=8,
)
#: Names a string field may hold validly (the registries); ``_near`` adds each field's default.
NAMES = (
    *schema.TOWN_STYLES,
    *schema.FORMATION_SHAPES,
    *schema.DETECTION_CLASSES,
    *schema.VEHICLE_TYPES,
    *METHODS,
    *model_config.LIFTINGS,
    *model_config.SELECTIONS,
    "train",
    "val",
    "v1.0-fuzz",
)


def _near(hint: Any, default: Any) -> st.SearchStrategy:
    """Mostly plausible values for a field of type ``hint`` (``default`` its default): in and
    out of range, of the wrong length, of the wrong type."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _section(hint)
    if hint is bool:
        return st.booleans() | st.sampled_from([0, 1, "yes", None])
    if hint is int:
        base = default if isinstance(default, int) else 0
        odd = st.sampled_from([True, 2.0, 2.5, "3", 2**63, 10**30, -(10**30)])
        return st.integers(base - 3, base + 3) | st.integers(-1, 10**6) | st.integers() | odd
    if hint is float:
        base = abs(default) if isinstance(default, int | float) else 1.0
        odd = st.sampled_from([math.nan, math.inf, -math.inf, 10**400, True, "1.0", 1e308])
        return st.floats(-2 * base - 1, 2 * base + 1) | st.integers(-3, int(3 * base) + 3) | odd
    if hint is str:
        return st.sampled_from(sorted({*NAMES, default})) | TEXT
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            first = default[0] if default else None
            item = _near(args[0], first)
            return (
                st.lists(item, max_size=4) | st.just(list(default)) | st.lists(item, max_size=300)
            )
        exact = st.tuples(*(_near(a, d) for a, d in zip(args, default, strict=True))).map(list)
        return exact | st.lists(_near(args[0], default[0]), max_size=len(args) + 1)
    if origin is dict:
        keys = st.sampled_from(sorted(default)) | TEXT
        return st.dictionaries(keys, _near(float, 0.5), max_size=5)
    return ANY_YAML


def _plausible(hint: Any, default: Any) -> st.SearchStrategy:
    """Values close to a field's default, of its type: mostly valid."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _section(hint)
    if hint is bool:
        return st.booleans()
    if hint is int:
        return st.integers(default, default + 2)
    if hint is float:
        return st.floats(0.8 * default, 1.2 * default) if default else st.just(0.0)
    if origin is tuple and typing.get_args(hint)[-1] is Ellipsis:
        if not default:  # an empty default (e.g. "the preset's range"): stay empty
            return st.just([])
        return st.lists(st.sampled_from(default), min_size=1, max_size=len(default), unique=True)
    if origin is tuple:
        return st.tuples(
            *(_plausible(a, d) for a, d in zip(typing.get_args(hint), default, strict=True))
        ).map(list)
    if origin is dict:
        return st.dictionaries(st.sampled_from(sorted(default)), st.floats(0.1, 1.0), min_size=1)
    return st.just(default)


def _value(hint: Any, default: Any) -> st.SearchStrategy:
    """A field's value: plausible half the time, else near (often out of range or of the wrong
    shape), rarely anything at all."""
    choices = (_plausible(hint, default), _near(hint, default), ANY_YAML)
    return st.integers(0, 9).flatmap(lambda i: choices[0 if i < 5 else 1 if i < 9 else 2])


def _fields(cls: type, prefix: str = "") -> dict[str, tuple[Any, Any]]:
    """Every leaf field of a config class, by dotted key: (type hint, default)."""
    defaults, hints = cls(), typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        hint, default = hints[f.name], getattr(defaults, f.name)
        key = f"{prefix}{f.name}"
        out |= (
            _fields(hint, f"{key}.") if dataclasses.is_dataclass(hint) else {key: (hint, default)}
        )
    return out


def _section(cls: type) -> st.SearchStrategy:
    """A partial mapping of the config dataclass ``cls``: some fields, rarely an unknown key."""
    defaults = cls()
    hints = typing.get_type_hints(cls)
    optional = {
        f.name: _value(hints[f.name], getattr(defaults, f.name)) for f in dataclasses.fields(cls)
    }
    known = st.fixed_dictionaries({}, optional=optional)
    unknown = st.dictionaries(TEXT, ANY_YAML, max_size=1)
    with_unknown = st.tuples(known, unknown).map(lambda kv: {**kv[0], **kv[1]})
    return st.integers(0, 9).flatmap(lambda i: with_unknown if i == 0 else known)


def _root(cls: type) -> st.SearchStrategy:
    return st.integers(0, 19).flatmap(lambda i: ANY_YAML if i == 0 else _section(cls))


FIELDS = _fields(config.GenerationConfig) | _fields(model_config.RunConfig)
DEEP = st.integers(1, 3000).map(lambda n: "[" * n + "]" * n)
RAW_VALUES = st.one_of(
    TEXT,
    st.sampled_from(["nan", ".nan", ".inf", "-.inf", "1e400", "1.0e+400", "9" * 400, "true",
                     "[1, 2]", "[1, 2, 3]", "[]", "{}", "{a: 1}", "[downtown", "!!python/none",
                     "null", "~", "0x10", "1_000", "2001-01-01", "[[[1]]]", "'quoted'"]),
    ANY_YAML.map(lambda v: yaml.safe_dump(v, default_flow_style=True).strip()),
    DEEP,
)  # fmt: skip


def _yaml_text(value: Any) -> str:
    """``value`` as YAML flow text, the way a user writes it after ``--set key=``."""
    return (
        yaml.safe_dump(value, default_flow_style=True, width=math.inf).removesuffix("...\n").strip()
    )


def _override(key: str) -> st.SearchStrategy:
    hint, default = FIELDS[key]
    return _value(hint, default).map(lambda v: f"{key}={_yaml_text(v)}")


#: ``--set`` texts: a field and a value for it, half the time plausible; or any key and value.
OVERRIDES = st.integers(0, 9).flatmap(
    lambda i: (
        st.sampled_from(sorted(FIELDS)).flatmap(_override)
        if i < 7
        else st.tuples(st.sampled_from(sorted(FIELDS)) | TEXT, RAW_VALUES).map("=".join)
        if i < 9
        else TEXT
    )
)


# --------------------------------------------------------------------------- checks
@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scratch folder holding no dataset: an empty folder, a file, YAML files good and bad."""
    root = tmp_path_factory.mktemp("fuzz")
    (root / "empty").mkdir()
    (root / "file.txt").write_text("not a dataset\n")
    (root / "good.yaml").write_text("swarm: {num_uavs: 2}\n")
    (root / "bad.yaml").write_text("dataset: [unclosed\n")
    (root / "list.yaml").write_text("- 1\n- 2\n")
    (root / "deep.yaml").write_text("a: " + "[" * 5000 + "]" * 5000 + "\n")
    return root


def _check_user_error(error: UserError, data: Any = None) -> None:
    """One line that names what was wrong; a ConfigError names a key, one of the sections of
    ``data`` (the input, when known) or the input itself (``--config``, ``--set``, ...)."""
    event("refused")
    text = str(error)
    assert text.strip() and "\n" not in text, text
    if isinstance(error, ConfigError):
        assert error.key and text.startswith(f"config error: {error.key}: "), text
    if isinstance(error, ConfigError) and data is not None:
        names = {n for k in data for n in (str(k), repr(k))} if isinstance(data, dict) else set()
        named = any(error.key == n or error.key.startswith(f"{n}.") for n in names)
        assert named or error.key in GENERIC_KEYS, (text, names)


def _ints(value: Any) -> list[int]:
    if isinstance(value, dict):
        return [i for v in value.values() for i in _ints(v)]
    if isinstance(value, list):
        return [i for v in value for i in _ints(v)]
    return [value] if isinstance(value, int) and not isinstance(value, bool) else []


def _check_generation_config(cfg: config.GenerationConfig, workspace: Path) -> None:
    """Round trip through dicts and YAML, and usable: a folder name, a workable flight plan."""
    event("valid")
    data = config_io.to_dict(cfg)
    assert config.from_dict(data) == cfg
    path = workspace / "round_trip.yaml"
    config.save_yaml(cfg, path)
    assert config.from_dict(config_io.load_yaml(path)) == cfg
    assert config_io.to_dict(config.from_dict(config_io.load_yaml(path))) == data
    (workspace / "versions" / cfg.dataset.version).mkdir(parents=True, exist_ok=True)
    ds = cfg.dataset
    planned = len(ds.towns) * len(ds.altitudes_m) * (ds.discipline_per_cell + ds.dynamic_per_cell)
    assert planned <= 10**6
    assert all(abs(i) < INT64 for i in _ints(data))


def _check_run_config(cfg: model_config.RunConfig) -> None:
    event("valid")
    data = model_config.run_config_to_dict(cfg)
    assert model_config.run_config_from_dict(data) == cfg
    text = yaml.safe_dump(data, sort_keys=False)
    assert model_config.run_config_from_dict(yaml.safe_load(text)) == cfg
    assert all(abs(i) < INT64 for i in _ints(data))


# --------------------------------------------------------------------------- config files
@settings(FUZZ, max_examples=160 * SCALE)
@given(data=_root(config.GenerationConfig), preset=st.sampled_from([None, "tiny", "paper", "huge"]))
def test_generation_config_files(data: Any, preset: str | None, workspace: Path):
    path = workspace / "fuzz.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    try:
        cfg = config.resolve(preset, path)
    except UserError as e:
        _check_user_error(e, data)
    else:
        _check_generation_config(cfg, workspace)


@settings(FUZZ, max_examples=100 * SCALE)
@given(data=_root(model_config.RunConfig))
def test_run_config_files(data: Any, workspace: Path):
    path = workspace / "fuzz_run.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    try:
        cfg = model_config.resolve_run_config(path)
    except UserError as e:
        _check_user_error(e, data)
    else:
        _check_run_config(cfg)


@settings(FUZZ, max_examples=40 * SCALE)
@given(
    content=st.integers(0, 9).flatmap(
        lambda i: (
            DEEP.map(lambda s: f"dataset: {s}\n".encode())
            if i == 0
            else st.binary(max_size=40)
            if i < 4
            else TEXT.map(str.encode)
        )
    )
)
def test_config_file_bytes(content: bytes, workspace: Path):
    """Any bytes at all as a config file: a config, or one ConfigError."""
    path = workspace / "bytes.yaml"
    path.write_bytes(content)
    for resolve in (
        lambda: config.resolve(None, path),
        lambda: model_config.resolve_run_config(path),
    ):
        try:
            resolve()
        except UserError as e:
            _check_user_error(e)


# --------------------------------------------------------------------------- --set overrides
@settings(FUZZ, max_examples=160 * SCALE)
@given(overrides=st.lists(OVERRIDES, min_size=1, max_size=3))
def test_set_overrides(overrides: list[str], workspace: Path):
    sections = {o.split("=", 1)[0].split(".")[0]: None for o in overrides}
    try:
        cfg = config.resolve("tiny", None, overrides)
    except UserError as e:
        _check_user_error(e, sections)
    else:
        _check_generation_config(cfg, workspace)
    try:
        run_cfg = model_config.resolve_run_config(None, overrides)
    except UserError as e:
        _check_user_error(e, sections)
    else:
        _check_run_config(run_cfg)


# --------------------------------------------------------------------------- cpuav argv
def _subparsers() -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


COMMANDS = tuple(_subparsers())


def _values(workspace: Path, action: argparse.Action) -> st.SearchStrategy:
    """Argument values: right and wrong numbers, shards, lists, choices, paths, overrides, junk."""
    paths = [str(workspace / p) for p in ("empty", "missing", "file.txt", "good.yaml",
                                          "bad.yaml", "list.yaml", "deep.yaml")]  # fmt: skip
    words = ["0", "1", "3", "-1", "2.5", "nan", "inf", "-inf", "1e999", "9" * 30, "", " ",
             "0/1", "1/2", "2/2", "-1/3", "3/0", "0,0.1,1", "1,2,3", "1,nan", "a,b", ",",
             "tiny", "paper", "enormous", "local", "cpu", "cuda", "auto", "val", "flight-0000",
             "swarm.num_uavs=3", "swarm.num_uavs=-1", "dataset.towns=[nowhere]", "a=b",
             "model.comm.rounds=9", "train.steps=.nan", "\udcff", "-", "a\nb", "x" * 300]  # fmt: skip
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
    "content", [b"a: " + b"[" * 5000 + b"]" * 5000, b"swarm: {num_uavs: \xff}", b"\x00\x81"]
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
