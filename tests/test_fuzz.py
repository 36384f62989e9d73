"""Property-based fuzzing of the bad-input contract (docs/architecture.md, "Bad input").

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

from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import event, given, settings
from hypothesis import strategies as st

from coperception_uavs.core import config, config_io
from coperception_uavs.core.errors import UserError
from model import config as model_config
from tests.fuzzing import (
    DEEP,
    FUZZ,
    INT64,
    OVERRIDES,
    SCALE,
    TEXT,
    check_user_error,
    config_mapping,
    make_workspace,
)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_workspace(tmp_path_factory.mktemp("fuzz"))


# --------------------------------------------------------------------------- checks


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
@given(
    data=config_mapping(config.GenerationConfig),
    preset=st.sampled_from([None, "tiny", "paper", "huge"]),
)
def test_generation_config_files(data: Any, preset: str | None, workspace: Path):
    path = workspace / "fuzz.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    try:
        cfg = config.resolve(preset, path)
    except UserError as e:
        check_user_error(e, data)
    else:
        _check_generation_config(cfg, workspace)


@settings(FUZZ, max_examples=100 * SCALE)
@given(data=config_mapping(model_config.RunConfig))
def test_run_config_files(data: Any, workspace: Path):
    path = workspace / "fuzz_run.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    try:
        cfg = model_config.resolve_run_config(path)
    except UserError as e:
        check_user_error(e, data)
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
            check_user_error(e)


# --------------------------------------------------------------------------- --set overrides
@settings(FUZZ, max_examples=160 * SCALE)
@given(overrides=st.lists(OVERRIDES, min_size=1, max_size=3))
def test_set_overrides(overrides: list[str], workspace: Path):
    sections = {o.split("=", 1)[0].split(".")[0]: None for o in overrides}
    try:
        cfg = config.resolve("tiny", None, overrides)
    except UserError as e:
        check_user_error(e, sections)
    else:
        _check_generation_config(cfg, workspace)
    try:
        run_cfg = model_config.resolve_run_config(None, overrides)
    except UserError as e:
        check_user_error(e, sections)
    else:
        _check_run_config(run_cfg)
