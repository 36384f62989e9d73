"""model.scoring.evaluation and model.results (rows, tables, outputs): settings, rows, tables, plots, predictions files, and a
2-step checkpoint evaluated end to end on the tiny dataset."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from nuscenes.eval.common.data_classes import EvalBoxes
from nuscenes.eval.detection.data_classes import DetectionBox

from coperception_uavs.core import io
from devkit import plots
from devkit.dataset import CoUAVs
from devkit.evaluate import FrameDetections, evaluate_frames
from devkit.targets import boxes_to_bev
from devkit.visualize import load_predictions
from model.config import SELECTIONS, CommConfig, GridConfig, HeadConfig
from model.methods.registry import METHODS
from model.results.outputs import write_results
from model.results.rows import ResultRow, read_results, table3_rows
from model.results.tables import format_table
from model.scoring import evaluation
from model.scoring.infer import Setting, load_detector, predict
from model.training import train
from tests.model.conftest import small_run_config
from tests.result_rows import result_row

SWEEP = evaluation.Sweep(budgets=(0.1, 1.0), rounds=(1, 2), loc_noise=(0.0, 0.4))
#: The end-to-end run's smaller sweep: 4 settings and the 2 zero-budget controls.
E2E = evaluation.Sweep(budgets=(0.1, 1.0), rounds=(1, 2), loc_noise=(0.0,), smoothing_off=False)


def test_settings_of_a_budgeted_method_follow_its_config() -> None:
    w2c = METHODS["where2comm"]
    got = evaluation.settings(w2c, SWEEP, CommConfig())
    assert got == [
        Setting(0.1, 1),
        Setting(1.0, 1),
        Setting(0.1, 2),
        Setting(1.0, 2),
        Setting(0.1, 1, smoothing=False),
        Setting(1.0, 1, smoothing=False),
        Setting(1.0, 1, loc_noise_m=0.4),
        Setting(0.0, 1),
        Setting(0.0, 2),
    ]
    # a checkpoint trained without the filter has no filter-off rows, and says so in each row
    unfiltered = evaluation.settings(w2c, SWEEP, CommConfig(smoothing=False))
    assert len(unfiltered) == 7 and not any(s.smoothing for s in unfiltered)
    # threshold selection from the checkpoint's config, or from the command line
    by_config = evaluation.settings(w2c, SWEEP, CommConfig(selection="threshold", threshold=0.2))
    assert {(s.selection, s.threshold) for s in by_config} == {("threshold", 0.2)}
    forced = replace(SWEEP, selection="threshold", threshold=0.05)
    assert {s.threshold for s in evaluation.settings(w2c, forced, CommConfig())} == {0.05}
    topk = replace(SWEEP, selection="topk")
    by_flag = evaluation.settings(w2c, topk, CommConfig(selection="threshold", threshold=0.2))
    assert {(s.selection, s.threshold) for s in by_flag} == {("topk", None)}


@pytest.mark.parametrize("name", ["late_fusion", "v2vnet"])
def test_settings_of_an_unbudgeted_method_are_the_noise_levels(name: str) -> None:
    got = evaluation.settings(METHODS[name], SWEEP, CommConfig(smoothing=False))
    assert got == [Setting(1.0, 1, loc_noise_m=0.0), Setting(1.0, 1, loc_noise_m=0.4)]


def test_the_sweep_has_the_zero_budget_multi_round_controls() -> None:
    sweep = evaluation.Sweep(budgets=(0.1, 1.0), rounds=(1, 2, 3), loc_noise=(0.0,))
    alone = evaluation.settings(METHODS["no_collab"], sweep, CommConfig())
    assert alone == [Setting(1.0, 1), Setting(1.0, 2), Setting(1.0, 3)]
    w2c = evaluation.settings(METHODS["where2comm"], sweep, CommConfig())
    assert [s for s in w2c if s.budget == 0.0] == [Setting(0.0, r) for r in (1, 2, 3)]
    rows = [evaluation.make_row("where2comm", s, _metrics(0.5), [(2**s.rounds, 9)]) for s in w2c]
    rows += [evaluation.make_row("no_collab", s, _metrics(0.4), [(0, 0)]) for s in alone]
    curve = plots._curve(rows)  # what the trade-off plot draws: no control sends anything
    assert curve and all(r.budget > 0 and r.rounds == 1 for r in curve)


def _metrics(ap50: float) -> dict:
    group = {"x": {"ap50": ap50, "ap70": 0.1, "num_gt": 3}}
    return {
        "ap30": 0.9,
        "ap50": ap50,
        "ap70": math.nan,
        "num_frames": 4,
        "num_gt": 30,
        **{g: group for g in ("by_visibility", "by_altitude", "by_formation", "by_town")},
    }


def test_make_row_averages_bytes_over_frames() -> None:
    row = evaluation.make_row(
        "where2comm", Setting(0.1, 2), _metrics(0.5), [(1024, 5000), (3072, 7000)]
    )
    assert row.paper_log2_bytes == 11.0  # log2 of the mean 2048
    assert row.honest_bytes == 6000.0 and row.honest_log2_bytes == pytest.approx(math.log2(6000))
    assert (row.budget, row.rounds, row.smoothing, row.selection) == (0.1, 2, True, "topk")
    assert row.breakdowns["by_town"]["x"]["num_gt"] == 3 and row.title == "Where2comm"
    silent = evaluation.make_row("no_collab", Setting(), _metrics(0.4), [(0, 0)] * 3)
    assert silent.paper_log2_bytes == 0.0 and not silent.budgeted
    ablation = replace(row, variant="+SPE")
    assert ablation.title == "Where2comm +SPE" and ablation.method == "where2comm"


def _row(method: str, ap50: float, log2: float, **kw) -> ResultRow:
    values = dict(ap30=0.8, ap50=ap50, ap70=0.3, num_frames=2, num_gt=10) | kw
    return result_row(method, log2=log2, **values)


ROWS = [
    _row("where2comm", 0.6571, 20.5),
    _row("where2comm", 0.6019, 11.76, budget=0.01),
    _row("where2comm", 0.62, 11.9, budget=0.01, rounds=2),
    _row("where2comm", 0.4, 20.5, loc_noise_m=0.4),
    _row("where2comm", 0.59, 11.7, budget=0.01, smoothing=False),
    _row("no_collab", 0.5767, 0.0, ap70=math.nan),
    _row("no_collab", 0.5, 0.0, loc_noise_m=0.4),
    _row("v2vnet", 0.5982, 29.95),
]


def test_table_labels_every_row_and_results_round_trip(tmp_path: Path) -> None:
    write_results(ROWS, tmp_path)
    loaded = read_results(tmp_path / "results.json")
    assert [r.to_dict() for r in loaded] == [r.to_dict() for r in ROWS]
    assert math.isnan(loaded[5].ap70) and loaded[0] == ROWS[0]
    stored = io.read_json(tmp_path / "results.json")["rows"]
    assert stored[5]["ap70"] is None and stored[0]["paper_log2_bytes"] == 20.5
    table = (tmp_path / "table.md").read_text().splitlines()
    assert "Budget (share of cells)" in table[0] and "AP@0.3 (%)" in table[0]
    assert "Gaussian filter" in table[0] and "Rounds" in table[0]
    assert len(table) == 2 + len(ROWS)
    assert table[2] == "| No Collaboration | – | 1 | – | – | 0 | – | – | 80.00 | 57.67 | – | – |"
    assert table[4].startswith("| V2VNet | – | 1 | – | – | 0 | 29.95 |")
    assert "| Where2comm | 0.01 | 1 | off | top-k | 0 | 11.70 |" in "\n".join(table)
    assert [r.budget for r in table3_rows(ROWS) if r.method == "where2comm"] == [0.01, 1.0]
    assert format_table(table3_rows(ROWS)).count("\n") == 2 + 4


def test_every_selection_rule_has_its_own_table_cell_and_file_name(tmp_path: Path) -> None:
    thresholds = {rule: 0.01 if rule == "threshold" else None for rule in SELECTIONS}
    rows = [result_row("where2comm", selection=r, threshold=t) for r, t in thresholds.items()]
    write_results(rows, tmp_path)
    cells = [line.split(" | ")[4] for line in (tmp_path / "table.md").read_text().splitlines()[2:]]
    assert cells == ["top-k", "> 0.01", "top-k per receiver"]
    slugs = [Setting(0.01, 1, selection=r, threshold=t).slug for r, t in thresholds.items()]
    assert slugs == [
        "b0.01-r1-filter-topk-n0",
        "b0.01-r1-filter-thr0.01-n0",
        "b0.01-r1-filter-rtopk-n0",
    ]


def test_plots_are_written_with_the_ap_axis_from_zero(tmp_path: Path, monkeypatch) -> None:
    limits = []
    save = plots._save

    def spy(plt, fig, ax, path, xlabel):
        save(plt, fig, ax, path, xlabel)
        limits.append((path.name, ax.get_ylim(), len(ax.lines) + len(ax.collections)))

    monkeypatch.setattr(plots, "_save", spy)
    paths = plots.write_plots(ROWS, tmp_path)
    assert [p.name for p in paths] == list(plots.PLOTS)
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name, (bottom, top), drawn in limits:
        assert bottom == 0 and top >= 65.71 and drawn >= 2, name


# --------------------------------------------------------------------------- on the tiny dataset
@pytest.fixture(scope="module")
def checkpoint(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = small_run_config("where2comm", steps=2)
    # an untrained head scores below the default threshold: keep its 20 best peaks per ego
    head = HeadConfig(head_channels=16, max_detections=20, score_threshold=0.0)
    # a 64 m square: the val split's discipline flight keeps its UAVs 40 m apart, so some cells
    # of each land in the other's square (the train split's dynamic UAVs fly ~200 m apart:
    # receiver-aware selection sends them nothing)
    grid = GridConfig(range_m=64.0, m_per_cell=4.0)
    cfg = replace(cfg, model=replace(cfg.model, head=head, grid=grid))
    return train.train(
        tiny_dataset, tmp_path_factory.mktemp("run") / "w2c", cfg, device="cpu"
    ).run_dir


def _frames_from_file(payload: dict, predictions) -> list[FrameDetections]:
    """Frames rebuilt from a predictions file's global boxes, mapped back into each ego's true
    BEV frame, with the ground truth of the predictions they came from."""
    names = {"car": 0, "truck": 1, "bus": 2}
    frames = []
    for p in predictions:
        boxes = payload["results"][p.sample_token]
        for uav, pose, gt, classes, vis in zip(
            p.agent_ids, p.ego2global_true, p.gt_boxes, p.gt_classes, p.gt_visibility, strict=True
        ):
            own = [b for b in boxes if b["ego"] == uav]
            yaw = [2 * math.atan2(b["rotation"][3], b["rotation"][0]) for b in own]
            bev = boxes_to_bev(
                np.array([b["translation"] for b in own]).reshape(-1, 3),
                np.array([b["size"] for b in own]).reshape(-1, 3),
                np.array(yaw),
                pose,
            )
            frames.append(
                FrameDetections(
                    bev,
                    np.array([b["detection_score"] for b in own], float),
                    np.array([names[b["detection_name"]] for b in own], int),
                    gt,
                    classes,
                    np.asarray(vis).astype(str),
                    40.0,
                    "discipline",
                    "t",
                )
            )
    return frames


def test_predictions_file_reproduces_the_row(tiny_dataset: Path, checkpoint: Path) -> None:
    detector, cfg = load_detector(checkpoint, torch.device("cpu"))
    setting = Setting(0.5, 2)
    tags = evaluation.flight_tags(tiny_dataset, None)
    stream = predict(detector, cfg, tiny_dataset, "train", setting, device=torch.device("cpu"))
    row, predictions = evaluation.score(stream, tags, "where2comm", setting)
    payload = evaluation.predictions_json(predictions, cfg, setting, "w2c")
    boxes = EvalBoxes.deserialize(payload["results"], DetectionBox)  # nuscenes-devkit's reader
    assert set(boxes.sample_tokens) == {p.sample_token for p in predictions}
    count = sum(len(d.scores) for p in predictions for d in p.detections)
    assert count > 0 and sum(len(boxes[t]) for t in boxes.sample_tokens) == count
    frames = _frames_from_file(payload, predictions)
    mine = [f for p in predictions for f in evaluation.frames_of(p, tags[p.sample_token])]
    for a, b in zip(frames, mine, strict=True):
        np.testing.assert_allclose(a.pred_boxes, b.pred_boxes, rtol=0, atol=1e-9)
    metrics = evaluate_frames(frames)
    for key in ("ap30", "ap50", "ap70"):
        assert metrics[key] == pytest.approx(getattr(row, key), abs=1e-9, nan_ok=True)


def test_a_checkpoint_evaluated_end_to_end(tiny_dataset: Path, checkpoint: Path, tmp_path: Path):
    progress = []
    rows = evaluation.evaluate_checkpoints(
        [checkpoint],
        tiny_dataset,
        tmp_path,
        split="val",
        sweep=E2E,
        device="cpu",
        on_progress=lambda done, total: progress.append((done, total)),
    )
    settings = evaluation.settings(METHODS["where2comm"], E2E, CommConfig(kernel_size=3))
    assert len(settings) == 6
    assert [(r.budget, r.rounds, r.smoothing, r.loc_noise_m) for r in rows] == [
        (s.budget, s.rounds, s.smoothing, s.loc_noise_m) for s in settings
    ]
    samples = evaluation.split_size(tiny_dataset, "val", None)
    assert progress == [(k, len(settings) * samples) for k in range(1, len(settings) * samples + 1)]
    assert read_results(tmp_path / "results.json")[0].to_dict() == rows[0].to_dict()
    for name in ("table.md", *plots.PLOTS):
        assert (tmp_path / name).stat().st_size > 0
    budgets = {r.budget: r for r in rows if r.rounds == 1 and r.smoothing and r.loc_noise_m == 0}
    assert budgets[1.0].paper_log2_bytes > budgets[0.1].paper_log2_bytes > 0
    # the generator annotates what some camera of the swarm shows: AP over seen GT is AP
    for r in rows:
        assert r.extras["num_gt_seen"] == r.num_gt
        assert r.extras["ap50_seen"] == pytest.approx(r.ap50, nan_ok=True)
    assert "AP@0.5, seen GT (%)" in (tmp_path / "table.md").read_text()
    (file,) = (tmp_path / "predictions").rglob("*.json")
    assert file.parent.name == "w2c" and file.stem == Setting(1.0, 1).slug
    payload = io.read_json(file)
    assert payload["meta"]["setting"]["budget"] == 1.0 and payload["meta"]["use_camera"]
    drawn = load_predictions(file)  # what cpuav render --predictions reads
    assert sum(len(v) for v in drawn.values()) == sum(len(v) for v in payload["results"].values())


def test_settings_sharing_one_encoding_give_the_rows_of_encoding_per_setting(
    tiny_dataset: Path, checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    detector, cfg = load_detector(checkpoint, torch.device("cpu"))
    agents = evaluation.split_agents(tiny_dataset, "val", None)
    assert evaluation.shared_features(detector, cfg, 6, agents) is not None
    assert evaluation.shared_features(detector, cfg, 1, agents) is None
    encoded = []
    real = type(detector).encode
    monkeypatch.setattr(
        type(detector), "encode", lambda self, x: encoded.append(1) or real(self, x)
    )
    sweep = replace(E2E, budgets=(1.0,))  # 4 settings: budgets 1 and 0, 1 and 2 rounds
    shared = evaluation.evaluate_checkpoints(
        [checkpoint], tiny_dataset, tmp_path / "shared", split="val", sweep=sweep, device="cpu"
    )
    samples = evaluation.split_size(tiny_dataset, "val", None)
    assert len(shared) == 4 and len(encoded) == samples  # once per sample, for every setting
    monkeypatch.setattr(evaluation, "FEATURE_CACHE_BYTES", 0)  # too little memory: per setting
    apart = evaluation.evaluate_checkpoints(
        [checkpoint], tiny_dataset, tmp_path / "apart", split="val", sweep=sweep, device="cpu"
    )
    assert len(encoded) == samples + len(apart) * samples
    assert [r.to_dict() for r in shared] == [r.to_dict() for r in apart]


def test_cpuav_evaluate_threshold_selection_then_render(
    tiny_dataset: Path, checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from coperception_uavs import cli

    common = [
        "evaluate",
        "--data",
        str(tiny_dataset),
        "--checkpoint",
        str(checkpoint),
        "--split",
        "train",
        "--budgets",
        "1",
        "--rounds",
        "1",
        "--loc-noise",
        "0",
        "--no-smoothing-sweep",
        "--device",
        "cpu",
    ]
    assert (
        cli.main(
            [*common, "--out", str(tmp_path / "bad"), "--selection", "topk", "--threshold", "0.5"]
        )
        == 2
    )
    assert "--threshold applies to --selection threshold" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    out = tmp_path / "eval"
    assert cli.main([*common, "--out", str(out), "--threshold", "0.3"]) == 0
    frames = 2 * evaluation.split_size(tiny_dataset, "train", None)  # the row and its control
    bar = capsys.readouterr().err.strip().splitlines()[-1]
    assert re.search(rf"\b{frames}/{frames} \[.*(frame/s|s/frame)\]", bar), bar
    row, control = read_results(out / "results.json")
    assert (row.selection, row.threshold) == ("threshold", 0.3)
    assert (control.budget, control.rounds, control.honest_bytes) == (0.0, 1, 0.0)
    assert "> 0.3" in (out / "table.md").read_text()
    (file,) = (out / "predictions").rglob("*.json")
    scene = CoUAVs(tiny_dataset).flights[0].name
    assert (
        cli.main(
            [
                "render",
                str(tiny_dataset),
                "--scene",
                scene,
                "--out",
                str(tmp_path / "render"),
                "--predictions",
                str(file),
            ]
        )
        == 0
    )


def test_cpuav_evaluate_blind_ego_marks_its_rows(
    tiny_dataset: Path, checkpoint: Path, tmp_path: Path
) -> None:
    from coperception_uavs import cli

    out = tmp_path / "blind"
    args = ["evaluate", "--data", str(tiny_dataset), "--checkpoint", str(checkpoint)]
    args += ["--out", str(out), "--split", "val", "--budgets", "1", "--rounds", "1"]
    args += ["--loc-noise", "0", "--no-smoothing-sweep", "--device", "cpu", "--blind-ego"]
    assert cli.main(args) == 0
    rows = read_results(out / "results.json")
    assert rows and all(r.blind_ego for r in rows)
    (file,) = (out / "predictions").rglob("*.json")
    assert file.stem == Setting(1.0, 1, blind_ego=True).slug and file.stem.endswith("-blind")
    assert io.read_json(file)["meta"]["setting"]["blind_ego"] is True
