"""Typed configs: presets, flight plan, YAML round trip, ``--set`` overrides, clear errors."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from coperception_uavs.core import config, config_io, schema
from coperception_uavs.core.config import GenerationConfig
from coperception_uavs.core.errors import ConfigError, UserError


@pytest.mark.parametrize("name", list(config.PRESETS))
def test_presets_load(name):
    cfg = config.preset(name)
    assert isinstance(cfg, GenerationConfig)
    assert config.resolve(name) == cfg
    assert cfg.swarm.num_uavs == (10 if name == "swarm10" else 5)
    assert (cfg.rig.width, cfg.rig.height, cfg.rig.hfov_deg) == (800, 450, 90.0)


def test_tiny_flight_plan():
    flights = config.flight_plan(config.preset("tiny"))
    assert len(flights) == 3
    assert {f.formation for f in flights} == set(schema.FORMATIONS)
    assert len({f.town for f in flights}) == 2
    assert [f.index for f in flights] == [0, 1, 2]
    assert [f.name for f in flights] == ["flight-0000", "flight-0001", "flight-0002"]
    for f in flights:
        assert (f.shape in schema.FORMATION_SHAPES) == (f.formation == "discipline")
        assert f.shape != "none" or f.formation == "dynamic"


def test_paper_flight_plan():
    flights = config.flight_plan(config.preset("paper"))
    assert len(flights) == 144
    kinds = Counter(f.formation for f in flights)
    assert kinds["discipline"] == 15 * kinds["dynamic"]
    assert {f.town for f in flights} == set(schema.TOWN_STYLES)
    assert {f.altitude_m for f in flights} == {40.0, 60.0, 80.0}
    # Discipline flights cycle through every shape.
    assert set(Counter(f.shape for f in flights if f.formation == "discipline")) == set(
        schema.FORMATION_SHAPES
    )


def test_flight_seeds_are_independent_of_the_plan():
    a = config.flight_seed_sequence(3, 7).generate_state(4)
    np.testing.assert_array_equal(a, config.flight_seed_sequence(3, 7).generate_state(4))
    assert not np.array_equal(a, config.flight_seed_sequence(3, 8).generate_state(4))
    assert not np.array_equal(a, config.flight_seed_sequence(4, 7).generate_state(4))
    town = config.town_seed_sequence(3, "suburb").generate_state(4)
    assert not np.array_equal(town, config.town_seed_sequence(3, "downtown").generate_state(4))


@pytest.mark.parametrize("name", list(config.PRESETS))
def test_yaml_round_trip(name, tmp_path):
    cfg = config.preset(name)
    path = tmp_path / "cfg.yaml"
    config.save_yaml(cfg, path)
    assert config.from_dict(config_io.load_yaml(path)) == cfg
    assert config.resolve(config_path=path) == cfg
    assert not list(tmp_path.glob("*.partial"))


def test_parse_override():
    assert config_io.parse_override("swarm.num_uavs=3") == {"swarm": {"num_uavs": 3}}
    assert config_io.parse_override("dataset.towns=[suburb]") == {"dataset": {"towns": ["suburb"]}}
    assert config_io.parse_override("render.shadows=true") == {"render": {"shadows": True}}
    for bad in ("swarm.num_uavs", "num_uavs=3", "swarm..x=1"):
        with pytest.raises(ConfigError, match="--set"):
            config_io.parse_override(bad)


def test_exponent_floats_are_numbers_as_in_yaml_1_2(tmp_path):
    """PyYAML's YAML 1.1 reads ``4e-3`` as a string; a learning rate written so must still count."""
    from model.config import resolve_run_config

    assert config_io.parse_override("train.lr=4e-3") == {"train": {"lr": 0.004}}
    assert config_io.parse_override("a.b=-2.5E+2") == {"a": {"b": -250.0}}
    assert config_io.parse_override("a.b=1_000") == {"a": {"b": 1000}}  # ints stay ints
    assert config_io.parse_override("a.b=e5") == {"a": {"b": "e5"}}
    assert config_io.parse_override("a.b='4e-3'") == {"a": {"b": "4e-3"}}
    path = tmp_path / "run.yaml"
    path.write_text("train:\n  lr: 5e-4\n")
    assert resolve_run_config(path, overrides=["train.weight_decay=1e-5"]).train.lr == 5e-4
    assert resolve_run_config(overrides=["train.weight_decay=1e-5"]).train.weight_decay == 1e-5


def test_resolve_order(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("swarm:\n  num_uavs: 4\n  speed_mps: 5\n", encoding="utf-8")
    cfg = config.resolve("tiny", path, ["swarm.num_uavs=3", "dataset.towns=[suburb]"])
    assert cfg.swarm.num_uavs == 3  # --set beats the file
    assert cfg.swarm.speed_mps == 5.0 and isinstance(cfg.swarm.speed_mps, float)
    assert cfg.dataset.towns == ("suburb",)
    assert cfg.dataset.version == "v1.0-tiny"  # the preset underneath survives
    assert config.resolve().dataset.version == "v1.0-tiny"  # default preset
    assert config.resolve(config_path=path).dataset.version == GenerationConfig().dataset.version


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("swarm.nope=1", "swarm.nope"),
        ("nope.x=1", "nope"),
        ("swarm.num_uavs=three", "swarm.num_uavs"),
        ("swarm.num_uavs=2.5", "swarm.num_uavs"),
        ("swarm.num_uavs=true", "swarm.num_uavs"),
        ("swarm.speed_mps=[1]", "swarm.speed_mps"),
        ("render.shadows=1", "render.shadows"),
        ("dataset.towns=suburb", "dataset.towns"),
        ("traffic.speed_mps=[1, 2, 3]", "traffic.speed_mps"),
        ("swarm.num_uavs=0", "swarm.num_uavs"),
        ("swarm.num_uavs=-3", "swarm.num_uavs"),
        ("swarm.min_separation_m=50", "swarm.min_separation_m"),
        ("town.extent_m=10", "town.extent_m"),
        ("rig.hfov_deg=170", "rig.hfov_deg"),
        ("dataset.split_fractions=[0.5, 0.5, 0.5]", "dataset.split_fractions"),
        ("dataset.version=../x", "dataset.version"),
        ("traffic.type_weights={plane: 1}", "traffic.type_weights"),
    ],
)
def test_errors_name_the_key(override, key):
    with pytest.raises(ConfigError) as info:
        config.resolve("tiny", overrides=[override])
    assert info.value.key == key
    assert key in str(info.value) and isinstance(info.value, UserError)


def test_unknown_choices_list_allowed_values():
    with pytest.raises(ConfigError, match="dataset.towns") as info:
        config.resolve("tiny", overrides=["dataset.towns=[atlantis]"])
    assert "atlantis" in str(info.value)
    assert all(style in str(info.value) for style in schema.TOWN_STYLES)
    with pytest.raises(ConfigError, match="dataset.shapes") as info:
        config.resolve("tiny", overrides=["dataset.shapes=[blob]"])
    assert all(shape in str(info.value) for shape in schema.FORMATION_SHAPES)
    with pytest.raises(ConfigError, match="--preset") as info:
        config.resolve("huge")
    assert all(name in str(info.value) for name in config.PRESETS)


def test_bad_yaml_files(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("swarm:\n  num_uavs: [1,\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="malformed YAML") as info:
        config.resolve(config_path=bad)
    assert info.value.key == "--config"
    listing = tmp_path / "list.yaml"
    listing.write_text("- 1\n- 2\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="mapping"):
        config.resolve(config_path=listing)
    with pytest.raises(ConfigError, match="cannot read"):
        config.resolve(config_path=tmp_path / "missing.yaml")
    empty = tmp_path / "empty.yaml"
    empty.write_text("", encoding="utf-8")
    assert config.resolve(config_path=empty) == GenerationConfig()


def test_configs_are_frozen():
    cfg = config.preset("tiny")
    with pytest.raises(AttributeError):
        cfg.swarm.num_uavs = 3  # type: ignore[misc]
