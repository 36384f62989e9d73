"""The latency axis (``cpuav evaluate --latency-ms``): each neighbour's message made from its
frame and pose Δ before the sample, the ego and its GT at t; on a tiny dataset with sweeps."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from coperception_uavs.core import config
from coperception_uavs.core.errors import UserError
from devkit.dataset import CoUAVs
from devkit.latency import moving_displacements
from devkit.torch_dataset import CollabDatasetConfig, CollabDetectionDataset, read_resized
from model.config import GridConfig, HeadConfig
from model.encoding.inputs import AgentInputs
from model.methods.registry import build_detector, plan_for_budget
from model.results.rows import read_results
from model.scoring import evaluation
from model.scoring.infer import detect, detect_stale
from model.scoring.latency import check_latencies
from model.training import train
from tests.conftest import TINY_OVERRIDES, TINY_SEED
from tests.model.conftest import random_inputs, small_model_config, small_run_config

#: Frames 100 ms apart at the tiny preset's 0.5 s sample interval.
SWEEPS = 4
FRAME_MS = 100


@pytest.fixture(scope="module")
def sweeps_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from generator.run import pipeline

    cfg = config.resolve("tiny", overrides=(*TINY_OVERRIDES, f"dataset.sweeps_per_sample={SWEEPS}"))
    root = tmp_path_factory.mktemp("sweeps") / "dataroot"
    pipeline.generate(cfg, seed=TINY_SEED, out=root, workers=1)
    return root


def _tables(root: Path) -> dict[str, dict[str, dict]]:
    """sample_data and ego_pose records by token, read from the JSON files themselves."""
    (folder,) = [p for p in root.iterdir() if (p / "sample_data.json").is_file()]
    return {
        name: {r["token"]: r for r in json.loads((folder / f"{name}.json").read_text())}
        for name in ("sample_data", "ego_pose", "sample", "sample_annotation", "attribute")
    }


def _earlier(tables: dict, sd_token: str, steps: int) -> dict | None:
    """The sample_data ``steps`` frames before ``sd_token`` along its prev chain."""
    sd = tables["sample_data"][sd_token]
    for _ in range(steps):
        if not sd["prev"]:
            return None
        sd = tables["sample_data"][sd["prev"]]
    return sd


def test_agent_before_is_the_frame_and_pose_latency_ms_earlier(sweeps_root: Path) -> None:
    db = CoUAVs(sweeps_root)
    tables = _tables(sweeps_root)
    assert db.frame_period_ms() == FRAME_MS
    checked = 0
    for scene in db.split("val"):
        first, *later = db.samples(scene)
        assert db.agent_before(first, 0, FRAME_MS) is None  # no sweep before a flight
        for token in later:
            for agent in db.agents(token):
                now = db.agent_before(token, agent.uav, 0)
                assert {d: v.sample_data_token for d, v in now.cameras.items()} == {
                    d: v.sample_data_token for d, v in agent.cameras.items()
                }
                assert db.agent_before(token, agent.uav, 150) is None  # between frames
                for steps in (1, 2, 4, 5):  # the sweeps, then the keyframe before
                    then = db.agent_before(token, agent.uav, steps * FRAME_MS)
                    for direction, view in agent.cameras.items():
                        want = _earlier(tables, view.sample_data_token, steps)
                        got = tables["sample_data"][then.cameras[direction].sample_data_token]
                        assert got["token"] == want["token"]
                        now_us = tables["sample_data"][view.sample_data_token]["timestamp"]
                        assert now_us - got["timestamp"] == steps * FRAME_MS * 1000
                        assert then.cameras[direction].image_path.name == Path(got["filename"]).name
                    pose = tables["ego_pose"][want["ego_pose_token"]]
                    np.testing.assert_allclose(then.ego_to_global[:3, 3], pose["translation"])
                    checked += 1
    assert checked > 0


def test_the_dataset_gives_each_agent_at_t_and_at_t_minus_latency(sweeps_root: Path) -> None:
    cfg = CollabDatasetConfig(image_size=(48, 96), grid_range_m=64.0, grid_m_per_cell=4.0)
    plain = CollabDetectionDataset(sweeps_root, "val", cfg)
    late = CollabDetectionDataset(sweeps_root, "val", replace(cfg, latency_ms=2 * FRAME_MS))
    flights = len(CoUAVs(sweeps_root).split("val"))
    assert late.skipped_samples == flights and len(late) == len(plain) - flights
    assert plain.skipped_samples == 0 and "stale_images" not in plain[0]
    tables = _tables(sweeps_root)
    db = CoUAVs(sweeps_root)
    by_token = {e.sample_token: i for i, e in enumerate(plain.entries)}
    for index, entry in enumerate(late.entries):
        item, fresh = late[index], plain[by_token[entry.sample_token]]
        for key in ("images", "ego2global", "ego2global_true", "heatmap"):
            assert torch.equal(item[key], fresh[key]), key  # the ego and its GT stay at t
        keyframes = [list(a.cameras.values()) for a in db.agents(entry.sample_token)]
        for agent, views in enumerate(entry.stale_tokens):
            for view, token in enumerate(views):
                sd = tables["sample_data"][token]
                now = tables["sample_data"][keyframes[agent][view].sample_data_token]
                assert now["timestamp"] - sd["timestamp"] == 2 * FRAME_MS * 1000
                assert sd["filename"].startswith("sweeps/") and not sd["is_key_frame"]
                path = entry.stale_image_paths[agent][view]
                assert Path(path).name == Path(sd["filename"]).name
                picture = read_resized(path, late._decode_flag, late.image_size)
                expected = torch.from_numpy(picture).permute(2, 0, 1).float() / 255.0
                assert torch.equal(item["stale_images"][agent, view], expected)
            pose = tables["ego_pose"][tables["sample_data"][views[0]]["ego_pose_token"]]
            stale = item["stale_ego2global_true"][agent].double().numpy()
            np.testing.assert_allclose(stale[:3, 3], pose["translation"], atol=1e-3)
            assert not np.allclose(stale, item["ego2global_true"][agent].double().numpy())
            assert torch.equal(
                item["stale_ego2global"][agent], item["stale_ego2global_true"][agent]
            )


@pytest.mark.parametrize(
    "name", ["no_collab", "where2comm", "late_fusion", "v2xvit", "early_fusion"]
)
def test_stale_neighbours_equal_to_fresh_ones_change_nothing(name: str) -> None:
    torch.manual_seed(0)
    detector = build_detector(small_model_config(name)).eval()
    inputs = random_inputs(agents=3)
    head = replace(detector.cfg.head, score_threshold=0.0, max_detections=20)
    plan = plan_for_budget(detector, 1.0, 1)
    with torch.no_grad():
        want, want_comm = detect(detector, detector.encode(inputs), inputs.ego2global, plan, head)
        got, got_comm = detect_stale(detector, inputs, inputs, plan, head)
    for a, b in zip(want, got, strict=True):  # each ego's pass fused for it alone: to rounding
        for field, value in a._asdict().items():
            torch.testing.assert_close(getattr(b, field), value, atol=1e-5, rtol=0, msg=field)
    assert sorted((c.sender, c.receiver) for c in got_comm) == sorted(
        (c.sender, c.receiver) for c in want_comm
    )


@pytest.mark.parametrize("name", ["where2comm", "late_fusion"])
def test_an_ego_hears_its_neighbours_stale_frames_and_sees_its_own_fresh(name: str) -> None:
    torch.manual_seed(0)
    detector = build_detector(small_model_config(name)).eval()
    if name == "where2comm":
        detector.fusion.neighbour_logit.data.zero_()  # the neighbours weigh in fully
    fresh = random_inputs(agents=2, seed=1)
    stale = random_inputs(agents=2, seed=2)
    stale = replace(stale, ego2global=fresh.ego2global + 0.0)
    head = replace(detector.cfg.head, score_threshold=0.0, max_detections=20)
    plan = plan_for_budget(detector, 1.0, 1)

    def ego0(old: AgentInputs) -> torch.Tensor:
        return detect_stale(detector, fresh, old, plan, head)[0][0].scores

    other_own = replace(
        stale, images=torch.cat([torch.rand_like(stale.images[:1]), stale.images[1:]])
    )
    other_neighbour = replace(
        stale, images=torch.cat([stale.images[:1], torch.rand_like(stale.images[1:])])
    )
    with torch.no_grad():
        base = ego0(stale)
        assert torch.equal(ego0(other_own), base)  # its own frame is the one at t
        assert not torch.equal(ego0(other_neighbour), base)  # its neighbour's is the earlier one


def _displacements_from_the_tables(tables: dict, samples: list[str], latency_ms: float) -> list:
    """Each moving vehicle's distance from its centre latency_ms earlier, by np.interp over its
    instance's annotations sorted by time."""
    moving = {t for t, a in tables["attribute"].items() if a["name"] == "vehicle.moving"}
    tracks: dict[str, list[tuple[int, list[float]]]] = {}
    for ann in tables["sample_annotation"].values():
        time = tables["sample"][ann["sample_token"]]["timestamp"]
        tracks.setdefault(ann["instance_token"], []).append((time, ann["translation"]))
    out = []
    for token in samples:
        now = tables["sample"][token]["timestamp"]
        for ann in tables["sample_annotation"].values():
            if ann["sample_token"] != token or not moving & set(ann["attribute_tokens"]):
                continue
            track = sorted(tracks[ann["instance_token"]])
            times = np.array([t for t, _ in track], dtype=float)
            then = now - latency_ms * 1000
            if then < times[0]:
                continue
            centre = [np.interp(then, times, [c[k] for _, c in track]) for k in range(3)]
            out.append(float(np.linalg.norm(np.subtract(ann["translation"], centre))))
    return out


@pytest.mark.parametrize("latency_ms", [100, 200, 500, 1000])
def test_moving_vehicles_travel_what_their_tracks_say(sweeps_root: Path, latency_ms: int) -> None:
    db = CoUAVs(sweeps_root)
    tables = _tables(sweeps_root)
    samples = [t for scene in db.split("train") for t in db.samples(scene)]
    got = moving_displacements(db, samples, latency_ms)
    want = _displacements_from_the_tables(tables, samples, latency_ms)
    assert len(want) > 0 and max(want) > 0
    np.testing.assert_allclose(np.sort(got), np.sort(want), rtol=0, atol=1e-9)


@pytest.fixture(scope="module")
def checkpoint(sweeps_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = small_run_config("where2comm", steps=2)
    head = HeadConfig(head_channels=16, max_detections=20, score_threshold=0.0)
    grid = GridConfig(range_m=64.0, m_per_cell=4.0)
    cfg = replace(cfg, model=replace(cfg.model, head=head, grid=grid))
    run = tmp_path_factory.mktemp("run") / "w2c"
    return train.train(sweeps_root, run, cfg, device="cpu").run_dir


def _evaluate(root: Path, checkpoint: Path, out: Path, *extra: str) -> int:
    from coperception_uavs import cli

    args = ["evaluate", "--data", str(root), "--checkpoint", str(checkpoint), "--out", str(out)]
    args += ["--split", "val", "--budgets", "1", "--rounds", "1", "--loc-noise", "0"]
    return cli.main([*args, "--no-smoothing-sweep", "--device", "cpu", *extra])


def test_cpuav_evaluate_sweeps_the_latency(
    sweeps_root: Path, checkpoint: Path, tmp_path: Path, capsys
) -> None:
    assert _evaluate(sweeps_root, checkpoint, tmp_path / "plain") == 0
    assert _evaluate(sweeps_root, checkpoint, tmp_path / "late", "--latency-ms", "0,100,400") == 0
    printed = capsys.readouterr().out
    assert "Latency (ms)" in printed
    plain = read_results(tmp_path / "plain" / "results.json")  # budget 1 and the 0 control
    rows = read_results(tmp_path / "late" / "results.json")
    assert [r.to_dict() for r in rows if r.latency_ms == 0] == [r.to_dict() for r in plain]
    (full,) = [r for r in plain if r.budget == 1.0]
    late = [r for r in rows if r.latency_ms > 0]
    assert [(r.latency_ms, r.budget) for r in late] == [(100.0, 1.0), (400.0, 1.0)]
    flights = len(CoUAVs(sweeps_root).split("val"))
    agents = 2
    assert f"latency 400 ms: {flights} sample(s) left out" in printed
    assert "moving vehicles travelled" in printed
    samples = [
        t for scene in CoUAVs(sweeps_root).split("val") for t in CoUAVs(sweeps_root).samples(scene)
    ]
    for row in late:
        assert row.extras["latency_skipped_samples"] == flights
        metres = moving_displacements(CoUAVs(sweeps_root), samples, row.latency_ms)
        assert row.extras["moving_vehicles"] == len(metres) > 0
        assert row.extras["moving_displacement_mean_m"] == pytest.approx(np.mean(metres))
        assert row.extras["moving_displacement_max_m"] == pytest.approx(np.max(metres))
        assert row.num_frames == full.num_frames - flights * agents
    assert (tmp_path / "late" / "latency.png").stat().st_size > 0
    assert not (tmp_path / "plain" / "latency.png").exists()


def test_the_progress_counts_the_samples_a_latency_leaves_out(
    sweeps_root: Path, checkpoint: Path, tmp_path: Path
) -> None:
    progress: list[tuple[int, int]] = []
    sweep = evaluation.Sweep(
        budgets=(1.0,), rounds=(1,), loc_noise=(), smoothing_off=False, latency_ms=(400.0,)
    )
    rows = evaluation.evaluate_checkpoints(
        [checkpoint],
        sweeps_root,
        tmp_path,
        split="val",
        sweep=sweep,
        device="cpu",
        on_progress=lambda done, total: progress.append((done, total)),
    )
    assert sorted(r.latency_ms for r in rows) == [0.0] * (len(rows) - 1) + [400.0]
    assert next(r for r in rows if r.latency_ms).extras["latency_skipped_samples"] > 0
    total = len(rows) * evaluation.split_size(sweeps_root, "val", None)
    assert progress == [(k, total) for k in range(1, total + 1)]


@pytest.mark.parametrize("latency", ["150", "-100"])
def test_a_latency_without_a_frame_then_is_refused_before_any_work(
    sweeps_root: Path, tmp_path: Path, capsys, latency: str
) -> None:
    out = tmp_path / "out"
    missing = tmp_path / "no-such-checkpoint"  # refused before any checkpoint is read
    assert _evaluate(sweeps_root, missing, out, f"--latency-ms={latency}") == 2
    line = capsys.readouterr().err.strip()
    assert "\n" not in line and "latency-ms" in line and not out.exists()


def test_a_dataset_without_sweeps_has_only_its_sample_interval(tiny_dataset: Path) -> None:
    with pytest.raises(UserError, match="a frame every 500 ms"):
        check_latencies((0.0, 100.0), tiny_dataset)
    check_latencies((0.0, 500.0, 1000.0), tiny_dataset)  # keyframes: multiples of the interval
    with pytest.raises(UserError, match=">= 0"):
        check_latencies((-100.0,), tiny_dataset)


# --------------------------------------------------------------------------- latency-robust training
def test_latency_robust_training_draws_each_agents_age_from_the_choices(sweeps_root: Path) -> None:
    cfg = CollabDatasetConfig(image_size=(48, 96), grid_range_m=64.0, grid_m_per_cell=4.0)
    choices = (0.0, FRAME_MS, 4.0 * FRAME_MS)
    drawn = CollabDetectionDataset(sweeps_root, "val", replace(cfg, latency_choices_ms=choices))
    plain = CollabDetectionDataset(sweeps_root, "val", cfg)
    assert drawn.skipped_samples == len(CoUAVs(sweeps_root).split("val"))  # first samples
    by_token = {e.sample_token: i for i, e in enumerate(plain.entries)}
    db = CoUAVs(sweeps_root)
    ages = []
    for index, entry in enumerate(drawn.entries):
        item = drawn[index]
        assert torch.equal(item["stale_latency_ms"], drawn[index]["stale_latency_ms"])  # seeded
        fresh = plain[by_token[entry.sample_token]]
        for key in ("images", "ego2global_true", "heatmap"):
            assert torch.equal(item[key], fresh[key]), key  # every ego and its GT at t
        for agent, (uav, age) in enumerate(
            zip(item["agent_ids"].tolist(), item["stale_latency_ms"].tolist(), strict=True)
        ):
            ages.append(age)
            then = db.agent_before(entry.sample_token, uav, age)
            stale = item["stale_ego2global_true"][agent].double().numpy()
            np.testing.assert_allclose(stale, then.ego_to_global, atol=1e-3)
            view = next(iter(then.cameras.values()))
            picture = read_resized(str(view.image_path), drawn._decode_flag, drawn.image_size)
            expected = torch.from_numpy(picture).permute(2, 0, 1).float() / 255.0
            assert torch.equal(item["stale_images"][agent, 0], expected)
    assert set(ages) <= set(choices) and len(set(ages)) >= 2  # drawn per agent
    # Δ = 0 is the agent's own frame and pose at t
    now = CollabDetectionDataset(sweeps_root, "val", replace(cfg, latency_choices_ms=(0.0,)))
    item = now[0]
    assert torch.equal(item["stale_images"], item["images"])
    assert torch.equal(item["stale_ego2global_true"], item["ego2global_true"])
    assert now.skipped_samples == 0 and not item["stale_latency_ms"].any()


def test_latency_robust_training_refuses_what_it_cannot_do() -> None:
    from coperception_uavs.core.errors import ConfigError
    from model.config import TrainConfig

    with pytest.raises(ConfigError, match="train.latency_ms"):
        TrainConfig(latency_ms=(-100.0,))
    with pytest.raises(ConfigError, match="train.latency_ms"):
        TrainConfig(latency_ms=(100.0,), frozen_encoder="run", cache_features=True)
    with pytest.raises(ConfigError, match="latency_choices_ms"):
        CollabDatasetConfig(latency_ms=100.0, latency_choices_ms=(0.0, 100.0))


def test_a_latency_robust_checkpoint_is_scored_at_the_latency_asked_alone(
    sweeps_root: Path, tmp_path: Path
) -> None:
    """Its training's Δ choices stay out of its scoring: at Δ = 0 it scores as the same weights
    trained without them (every message fresh), and a latency sweep runs."""
    cfg = small_run_config("where2comm", steps=1, latency_ms=(0.0, FRAME_MS))
    cfg = replace(cfg, model=replace(cfg.model, grid=GridConfig(range_m=64.0, m_per_cell=4.0)))
    robust = train.train(sweeps_root, tmp_path / "robust", cfg, device="cpu").run_dir
    state = torch.load(robust / "checkpoint.pt", weights_only=False)
    state["config"]["train"]["latency_ms"] = []
    (tmp_path / "plain").mkdir()
    torch.save(state, tmp_path / "plain" / "checkpoint.pt")
    assert _evaluate(sweeps_root, tmp_path / "plain", tmp_path / "fresh_scored") == 0
    assert _evaluate(sweeps_root, robust, tmp_path / "scored", "--latency-ms", "0,100") == 0
    fresh = read_results(tmp_path / "fresh_scored" / "results.json")
    rows = read_results(tmp_path / "scored" / "results.json")
    assert [r.ap50 for r in rows if r.latency_ms == 0] == [r.ap50 for r in fresh]
    assert [r.latency_ms for r in rows if r.latency_ms > 0] == [100.0]


def test_latency_robust_training_trains_one_ego_on_its_neighbours_earlier_frames(
    sweeps_root: Path, tmp_path: Path
) -> None:
    from devkit.torch_dataset import collate
    from model.encoding.inputs import batch_inputs, batch_targets
    from model.runtime.data import EncoderFeatures, dataset_config
    from model.training.objective import TrainingObjective, latency_egos

    cfg = small_run_config("where2comm", steps=2, latency_ms=(0.0, FRAME_MS), seed=1)
    grid = GridConfig(range_m=64.0, m_per_cell=4.0)
    cfg = replace(cfg, model=replace(cfg.model, grid=grid))
    summary = train.train(sweeps_root, tmp_path / "late", cfg, device="cpu")
    losses = [json.loads(line)["loss"] for line in (summary.run_dir / "metrics.jsonl").open()]
    assert losses and all(np.isfinite(losses))
    assert latency_egos(3, cfg.train, [5, 4]) == latency_egos(3, cfg.train, [5, 4])
    assert latency_egos(3, replace(cfg.train, latency_ms=()), [5]) == [None]
    # with every neighbour fresh (the one choice 0) the late ego's loss is its share of the
    # plain loss: the same features, the same fusion, the loss of that ego alone
    fresh_cfg = replace(cfg, train=replace(cfg.train, latency_ms=(0.0,)))
    data = CollabDetectionDataset(sweeps_root, "train", dataset_config(fresh_cfg))
    batch = collate([data[0]])
    detector = build_detector(cfg.model).eval()
    objective = TrainingObjective(detector, 1.0, EncoderFeatures())
    plan = plan_for_budget(detector, 1.0, 1)
    with torch.no_grad():
        ego = len(batch["agent_ids"][0]) - 1  # the last agent: not the first in any order
        late, _ = objective(batch, [plan], None, [ego])
        features = detector.encode(batch_inputs(batch)[0])
        output = detector.collaborate(features, batch["ego2global"][0], plan)
        (target,) = batch_targets(batch, "cpu")
        alone, _ = objective.sample_loss(output, target, ego)
        every, _ = objective.sample_loss(output, target)
    torch.testing.assert_close(late, alone)
    assert not torch.isclose(alone, every)
