"""The config machinery every config family shares: nested frozen dataclasses from partial
mappings (each error a :class:`ConfigError` naming its key), YAML files and ``--set a.b=c``
overrides, and the plain-dict form for YAML and JSON sidecars."""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from coperception_uavs.core.errors import ConfigError


def require(ok: bool, key: str, message: str) -> None:
    """A config check: ``ConfigError(key, message)`` unless ``ok``."""
    if not ok:
        raise ConfigError(key, message)


def require_choices(values: Iterable[str], allowed: tuple[str, ...], key: str) -> None:
    """At least one value, each one of ``allowed``."""
    values = tuple(values)
    require(len(values) > 0, key, f"must not be empty; allowed: {', '.join(allowed)}")
    for v in values:
        require(v in allowed, key, f"unknown value {v!r}; allowed: {', '.join(allowed)}")


def to_dict(cfg: Any) -> Any:
    """Plain nested dict/list form of a config (for YAML and generation.json)."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, tuple | list):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg


def _coerce(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"expected a mapping, got {value!r}")
        return build_dataclass(hint, value, key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"expected a list, got {value!r}")
        args = typing.get_args(hint)
        item = args[0]
        if len(args) > 1 and args[1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(key, f"expected {len(args)} values, got {len(value)}")
            return tuple(_coerce(v, a, key) for v, a in zip(value, args, strict=True))
        return tuple(_coerce(v, item, key) for v in value)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(key, f"expected a mapping, got {value!r}")
        _, vt = typing.get_args(hint)
        return {str(k): _coerce(v, vt, f"{key}.{_key_label(k)}") for k, v in value.items()}
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {value!r}")
        if not -_INT_LIMIT < value < _INT_LIMIT:  # every consumer (numpy, torch) takes int64
            raise ConfigError(key, f"expected an integer within ±2**63, got {value}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(key, f"expected a number, got {value!r}")
        if isinstance(value, int) and not -_INT_LIMIT < value < _INT_LIMIT:
            raise ConfigError(key, f"expected a number within ±2**63, got {value}")
        if not math.isfinite(value):
            raise ConfigError(key, f"expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {value!r}")
        return value
    return value


#: Integers of a config stay below 2**63 in magnitude: 64-bit signed in numpy and torch.
_INT_LIMIT = 2**63


def _key_label(key: Any) -> str:
    """A key as an error names it: itself when it is a plain name, else its repr (one line)."""
    return key if isinstance(key, str) and key.replace("_", "a").isalnum() else repr(key)


def build_dataclass(cls: type, data: Mapping[str, Any], prefix: str = "") -> Any:
    """An instance of the (nested) config dataclass ``cls`` from a partial mapping; every error
    is a :class:`ConfigError` naming the key (``prefix.key``)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        full = f"{prefix}.{_key_label(key)}" if prefix else _key_label(key)
        if key not in names:
            raise ConfigError(full, f"unknown key; allowed: {', '.join(sorted(names))}")
        kwargs[key] = _coerce(value, hints[key], full)
    return cls(**kwargs)


def config_from_dict(cls: type, data: Mapping[str, Any] | None) -> Any:
    """A config of the dataclass ``cls`` from a (partial) nested mapping of its sections;
    missing keys take their defaults."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError("<root>", "a config must be a mapping of sections")
    return build_dataclass(cls, data)


def layered(
    base: Mapping[str, Any], config_path: str | Path | None, overrides: Iterable[str]
) -> dict[str, Any]:
    """The one order of every config front-end: ``base`` (a preset, CLI flags), then the YAML
    file, then each ``--set`` override."""
    data = dict(base)
    if config_path is not None:
        data = merge_dicts(data, load_yaml(config_path))
    for text in overrides:
        data = merge_dicts(data, parse_override(text))
    return data


def merge_dicts(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in update.items():
        out[k] = (
            merge_dicts(out[k], v)
            if isinstance(v, Mapping) and isinstance(out.get(k), Mapping)
            else v
        )
    return out


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's floats: ``4e-3`` and ``1e5`` are numbers (YAML 1.1,
    which PyYAML follows, reads them as strings, so ``--set train.lr=4e-3`` was refused)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _load(text: str) -> Any:
    return yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: no arbitrary objects


def load_yaml(path: str | Path) -> dict[str, Any]:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError("--config", f"cannot read {path}: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise ConfigError("--config", f"{path} is not UTF-8 text (byte {e.start})") from None
    try:
        data = _load(text)
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise ConfigError("--config", f"malformed YAML in {path}{where}") from None
    except RecursionError:
        raise ConfigError("--config", f"{path} nests too deeply to read") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError("--config", f"{path} must hold a mapping of sections")
    return dict(data)


def parse_override(text: str) -> dict[str, Any]:
    """``section.key=value`` (value in YAML syntax) as a nested dict."""
    if "=" not in text:
        raise ConfigError("--set", f"expected section.key=value, got {text!r}")
    path, raw = text.split("=", 1)
    keys = path.strip().split(".")
    if len(keys) < 2 or not all(keys):
        raise ConfigError("--set", f"expected section.key=value, got {text!r}")
    key = ".".join(_key_label(k) for k in keys)
    shown = repr(raw) if len(raw) <= 60 else f"{raw[:40]!r}... ({len(raw)} characters)"
    try:
        value = _load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        raise ConfigError(key, f"cannot parse value {shown}") from None
    except RecursionError:
        raise ConfigError(key, f"value {shown} nests too deeply to read") from None
    out: dict[str, Any] = {keys[-1]: value}
    for k in reversed(keys[:-1]):
        out = {k: out}
    return out
