"""Signalised crossings: phases that never give crossing approaches green together, amber and
all-red between them, phases nobody waits for skipped, and offsets that make green waves (a
vehicle at the design speed meets fewer reds than with every offset zero)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from coperception_uavs.core.config import TownConfig, TrafficConfig
from coperception_uavs.core.errors import ConfigError
from generator.scene.signals import AMBER, GREEN, RED, SignalController, SignalPlan, plan_signals
from generator.scene.simulation import DT_S
from generator.scene.town import Town, build_town

CFG = TrafficConfig()


@pytest.fixture(scope="module")
def town() -> Town:
    return build_town(
        "downtown", TownConfig(extent_m=480.0, texture_m_per_px=0.5), np.random.default_rng(3)
    )


def _record(plan: SignalPlan, seconds: float, demand: np.ndarray | None, seed: int) -> np.ndarray:
    """Aspects <int: T, L> every ``DT_S`` from t = 0, with the given demand <bool: N, 2> (None:
    a fresh random one every step)."""
    controller, rng = SignalController(plan), np.random.default_rng(seed)
    out = []
    for k in range(round(seconds / DT_S)):
        now = demand if demand is not None else rng.random((len(plan.offset_s), 2)) < 0.5
        out.append(controller.aspects(k * DT_S, now))
    return np.array(out)


def _axis(town: Town) -> np.ndarray:
    """<int: L> 0 for lanes along y, 1 along x, from the lanes' own directions."""
    return np.array([int(abs(lane.direction[0]) > abs(lane.direction[1])) for lane in town.lanes])


def test_crossing_approaches_are_never_green_together(town: Town) -> None:
    plan = plan_signals(town, CFG)
    signalised = np.unique(plan.end_node[plan.phase >= 0])
    assert len(signalised) >= 3
    aspects = _record(plan, 3 * CFG.signal_cycle_s, None, seed=0)
    axis, end = _axis(town), plan.end_node
    for node in signalised:
        lanes = np.flatnonzero(end == node)
        going = aspects[:, lanes] != RED  # [T, lanes at the node]
        both = going[:, axis[lanes] == 0].any(axis=1) & going[:, axis[lanes] == 1].any(axis=1)
        assert not both.any(), f"node {node}: crossing approaches go together"
    unsignalised = plan.phase < 0
    assert np.all(aspects[:, unsignalised] == GREEN)


def test_green_ends_in_amber_then_all_red(town: Town) -> None:
    plan = plan_signals(town, CFG)
    aspects = _record(plan, 4 * CFG.signal_cycle_s, None, seed=1)
    amber_steps, all_red_steps = (
        round(CFG.signal_amber_s / DT_S),
        round(CFG.signal_all_red_s / DT_S),
    )
    ends = 0
    for lane in np.flatnonzero(plan.phase >= 0):
        seq = aspects[:, lane]
        at_node = aspects[:, plan.end_node == plan.end_node[lane]]
        for k in np.flatnonzero((seq[:-1] == GREEN) & (seq[1:] != GREEN)) + 1:
            assert seq[k] == AMBER, "green never turns red without amber"
            if k + amber_steps + all_red_steps > len(seq):
                continue
            assert np.all(seq[k : k + amber_steps] == AMBER)
            red = at_node[k + amber_steps : k + amber_steps + all_red_steps]
            assert np.all(red == RED), "no all-red after amber"
            ends += 1
    assert ends > 20


def test_a_phase_nobody_waits_for_is_skipped(town: Town) -> None:
    plan = plan_signals(town, CFG)
    signalised = plan.phase >= 0
    demand = np.zeros((len(plan.offset_s), 2), dtype=bool)
    demand[:, 0] = True  # only the approaches along y have vehicles
    aspects = _record(plan, 3 * CFG.signal_cycle_s, demand, seed=0)
    late = aspects[round(CFG.signal_cycle_s / DT_S) :]  # once every node has switched to phase 0
    assert np.all(late[:, signalised & (plan.phase == 0)] == GREEN)
    assert np.all(late[:, signalised & (plan.phase == 1)] == RED)


def _reds_met(town: Town, plan: SignalPlan, speed: float) -> tuple[int, int]:
    """(signals met at red or amber, signals passed) after the first one (met at random) by
    vehicles that drive every straight road end to end at ``speed`` (stopping at red until
    green), setting off every 2 s over a cycle, with the fixed-time plan (demand everywhere)."""
    horizon = 8 * plan.cycle_s
    aspects = _record(plan, horizon, np.ones((len(plan.offset_s), 2), dtype=bool), seed=0)
    ahead = {
        lane.id: next(
            (n for n in town.successors[lane.id] if town.lanes[n].direction @ lane.direction > 0.5),
            None,
        )
        for lane in town.lanes
    }
    axes = {(lane.end_node, int(abs(lane.direction[0]) > 0.5)) for lane in town.lanes}
    edge = {n for n in range(len(town.nodes)) if (n, 0) not in axes or (n, 1) not in axes}
    entering = [lane for lane in town.lanes if lane.start_node in edge]
    reds = passed = 0
    for first in entering:
        for depart in np.arange(0.0, plan.cycle_s, 2.0):
            t, lane, met = depart, first.id, 0
            while lane is not None and t < horizon - plan.cycle_s:
                t += (
                    np.linalg.norm(
                        town.nodes[town.lanes[lane].end_node]
                        - town.nodes[town.lanes[lane].start_node]
                    )
                    / speed
                )
                if plan.phase[lane] >= 0:
                    passed, met = passed + (met > 0), met + 1
                    k = int(t / DT_S)
                    if aspects[k, lane] != GREEN:
                        reds += met > 1
                        wait = np.flatnonzero(aspects[k:, lane] == GREEN)
                        t = (k + int(wait[0])) * DT_S if len(wait) else horizon
                lane = ahead[lane]
    return reds, passed


@pytest.mark.parametrize("min_lanes", [4, CFG.signal_min_lanes])
def test_offsets_make_green_waves(town: Town, min_lanes: int) -> None:
    cfg = dataclasses.replace(CFG, signal_min_lanes=min_lanes)
    waves = plan_signals(town, cfg)
    flat = plan_signals(town, dataclasses.replace(cfg, green_wave_mps=0.0))
    assert np.all(flat.offset_s == 0) and np.any(waves.offset_s != 0)
    reds_wave, passed_wave = _reds_met(town, waves, CFG.green_wave_mps)
    reds_flat, passed_flat = _reds_met(town, flat, CFG.green_wave_mps)
    assert min(passed_wave, passed_flat) > 200
    wave, no_wave = reds_wave / passed_wave, reds_flat / passed_flat
    assert wave < 0.9 * no_wave, f"reds met: {wave:.0%} with offsets, {no_wave:.0%} without"


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("signal_cycle_s", 10.0),
        ("signal_cycle_s", 14.0),
        ("signal_amber_s", -1.0),
        ("signal_min_lanes", 0),
        ("green_wave_mps", -2.0),
    ],
)
def test_bad_signal_settings_are_rejected(key: str, value: float) -> None:
    with pytest.raises(ConfigError, match=f"traffic.{key}"):
        dataclasses.replace(CFG, **{key: value})
