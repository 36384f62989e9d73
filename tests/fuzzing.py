"""What the property-based fuzz tests share (tests/test_fuzz.py: config files and ``--set``;
tests/test_fuzz_cli.py: ``cpuav`` argument vectors): hypothesis settings, value strategies built
from the config dataclasses, the scratch workspace and the one-line-error check."""

from __future__ import annotations

import dataclasses
import math
import os
import typing
from pathlib import Path
from typing import Any

import yaml
from hypothesis import HealthCheck, event, settings
from hypothesis import strategies as st

from coperception_uavs.core import config, schema
from coperception_uavs.core.errors import ConfigError, UserError
from model import config as model_config
from model.methods.registry import METHODS

FUZZ = settings(
    deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
#: ``CPUAV_FUZZ_SCALE=20 pytest tests/test_fuzz*.py`` hunts 20 times longer (default: ~800 cases).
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
        return st.floats(*sorted((0.8 * default, 1.2 * default))) if default else st.just(0.0)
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


def config_mapping(cls: type) -> st.SearchStrategy:
    return st.integers(0, 19).flatmap(lambda i: ANY_YAML if i == 0 else _section(cls))


FIELDS = _fields(config.GenerationConfig) | _fields(model_config.RunConfig)
#: Flow levels of a YAML file too deep to read: PyYAML's composer recurses per level and stops
#: near 500 at Python's default limit. Deeper files cost more to refuse (its scanner is quadratic
#: in the open levels: 0.8 s at 1,000, 1.4 s at 5,000 against 0.2 s at 600), not more coverage.
TOO_DEEP = 600
DEEP = st.integers(1, TOO_DEEP).map(lambda n: "[" * n + "]" * n)
RAW_VALUES = st.one_of(
    TEXT,
    st.sampled_from(
        [
            "nan",
            ".nan",
            ".inf",
            "-.inf",
            "1e400",
            "1.0e+400",
            "9" * 400,
            "true",
            "[1, 2]",
            "[1, 2, 3]",
            "[]",
            "{}",
            "{a: 1}",
            "[downtown",
            "!!python/none",
            "null",
            "~",
            "0x10",
            "1_000",
            "2001-01-01",
            "[[[1]]]",
            "'quoted'",
        ]
    ),
    ANY_YAML.map(lambda v: yaml.safe_dump(v, default_flow_style=True).strip()),
    DEEP,
)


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


def make_workspace(root: Path) -> Path:
    """``root`` as a scratch folder holding no dataset: an empty folder, a file, YAML files good
    and bad."""
    (root / "empty").mkdir()
    (root / "file.txt").write_text("not a dataset\n")
    (root / "good.yaml").write_text("swarm: {num_uavs: 2}\n")
    (root / "bad.yaml").write_text("dataset: [unclosed\n")
    (root / "list.yaml").write_text("- 1\n- 2\n")
    (root / "deep.yaml").write_text("a: " + "[" * TOO_DEEP + "]" * TOO_DEEP + "\n")
    return root


def check_user_error(error: UserError, data: Any = None) -> None:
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
