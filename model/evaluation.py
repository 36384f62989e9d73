"""``cpuav evaluate``: a checkpoint swept over communication settings, scored by
:mod:`devkit.evaluate`, written as results.json, predictions.json, table.md and plots.

Sweeps (one row per setting):

- Where2comm: every budget at 1, 2 and 3 rounds (Gaussian filter on), every budget at 1 round
  with the filter off, and the localisation-noise sweep at the full budget;
- no_collab: one row per noise level (its budget is zero by construction);
- any baseline: one row per noise level (full maps, or boxes for late fusion).

A row's communication is per frame (one sample, every ego): the paper's bytes summed over all
messages sent in every round and on every edge of the graph, as ``comm_log2_bytes`` = log2 of
their mean over frames, and ``comm_total_bytes``, the mean honest total (indices and request
maps included).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from coperception_uavs import io
from devkit import plots
from devkit.dataset import CoUAVs
from devkit.evaluate import FrameDetections, evaluate_frames, log2_bytes, write_results
from model.config import RunConfig
from model.infer import SamplePrediction, Setting, global_boxes, load_detector, predict

#: Budgets (fractions of the H·W cells per message) of the default sweep: 0.1 % to all.
DEFAULT_BUDGETS = (0.001, 0.003, 0.01, 0.03, 0.1, 0.2, 0.5, 1.0)
DEFAULT_ROUNDS = (1, 2, 3)
DEFAULT_LOC_NOISE = (0.0, 0.2, 0.4, 0.6)
#: Methods whose rows vary with the budget and the rounds.
BUDGETED = ("where2comm",)


@dataclass(frozen=True)
class Sweep:
    """What to sweep; the first budget·rounds·noise of each list is not special — the
    default setting (for predictions.json) is the full budget, one round, no noise."""

    budgets: tuple[float, ...] = DEFAULT_BUDGETS
    rounds: tuple[int, ...] = DEFAULT_ROUNDS
    loc_noise: tuple[float, ...] = DEFAULT_LOC_NOISE
    smoothing_off: bool = True


def settings(method: str, sweep: Sweep) -> list[Setting]:
    """Every setting a checkpoint of ``method`` is evaluated at, without repeats, in order."""
    out: list[Setting] = []
    if method in BUDGETED:
        out += [Setting(b, r) for r in sweep.rounds for b in sweep.budgets]
        if sweep.smoothing_off:
            out += [Setting(b, 1, smoothing=False) for b in sweep.budgets]
        out += [Setting(max(sweep.budgets), 1, loc_noise_m=n) for n in sweep.loc_noise]
    else:
        out += [Setting(1.0, 1, loc_noise_m=n) for n in sweep.loc_noise]
    unique: list[Setting] = []
    for s in out:
        if s not in unique:
            unique.append(s)
    return unique


def default_setting(method: str, sweep: Sweep) -> Setting:
    return Setting(max(sweep.budgets) if method in BUDGETED else 1.0, 1)


@dataclass(frozen=True)
class FlightTags:
    altitude_m: float
    formation: str
    town: str


def flight_tags(data: str | Path, version: str | None) -> dict[str, FlightTags]:
    """sample token → the tags of its flight (for the AP breakdowns)."""
    db = CoUAVs(data, version=version)
    out: dict[str, FlightTags] = {}
    for flight in db.flights:
        tags = FlightTags(flight.altitude_m, flight.formation, flight.town)
        out.update({token: tags for token in db.samples(flight.name)})
    return out


def frames_of(prediction: SamplePrediction, tags: FlightTags) -> list[FrameDetections]:
    """One :class:`FrameDetections` per ego of a sample."""
    return [
        FrameDetections(
            pred_boxes=det.boxes.double().numpy(),
            pred_scores=det.scores.double().numpy(),
            pred_classes=det.classes.numpy(),
            gt_boxes=np.asarray(gt, dtype=np.float64),
            gt_classes=np.asarray(classes),
            gt_visibility=np.asarray(visibility).astype(str),
            altitude_m=tags.altitude_m,
            formation=tags.formation,
            town=tags.town,
        )
        for det, gt, classes, visibility in zip(
            prediction.detections,
            prediction.gt_boxes,
            prediction.gt_classes,
            prediction.gt_visibility,
            strict=True,
        )  # fmt: skip
    ]


def make_row(method: str, setting: Setting, metrics: dict, comm: Sequence[tuple[int, int]]) -> dict:
    paper = [p for p, _ in comm]
    honest = [h for _, h in comm]
    mean_paper = float(np.mean(paper)) if paper else 0.0
    row = {
        "method": method,
        "budget": setting.budget,
        "rounds": setting.rounds,
        "smoothing": setting.smoothing,
        "loc_noise": setting.loc_noise_m,
        "comm_log2_bytes": log2_bytes(mean_paper),
        "comm_total_bytes": float(np.mean(honest)) if honest else 0.0,
        "ap30": metrics["ap30"],
        "ap50": metrics["ap50"],
        "ap70": metrics["ap70"],
        "num_frames": metrics["num_frames"],
        "num_gt": metrics["num_gt"],
    }
    for group in ("by_visibility", "by_altitude", "by_formation", "by_town"):
        row[group] = {k: {m: v.get(m) for m in ("ap50", "ap70", "num_gt")}
                      for k, v in metrics[group].items()}  # fmt: skip
    return row


def _predictions_json(
    method: str, setting: Setting, cfg: RunConfig, predictions: Iterable[SamplePrediction]
) -> dict[str, Any]:
    half = cfg.model.grid.range_m / 2
    results = {
        p.sample_token: {
            str(uav): global_boxes(det, pose, cfg.model.classes)
            for uav, det, pose in zip(p.agent_ids, p.detections, p.ego2global_true, strict=True)
        }
        for p in predictions
    }
    meta = {"method": method, "budget": setting.budget, "rounds": setting.rounds,
            "bev_range_m": [-half, half, -half, half]}  # fmt: skip
    return {"meta": meta, "results": results}


def _evaluate_setting(
    detector: nn.Module,
    cfg: RunConfig,
    setting: Setting,
    data: str | Path,
    split: str,
    tags: dict[str, FlightTags],
    context: dict[str, Any],
    on_sample: Callable[[int], None],
) -> tuple[dict[str, Any], list[SamplePrediction]]:
    """The row of one setting, and its per-sample predictions."""
    frames: list[FrameDetections] = []
    comm: list[tuple[int, int]] = []
    predictions: list[SamplePrediction] = []
    stream = predict(detector, cfg, data, split, setting, **context)
    for done, prediction in enumerate(stream, start=1):
        frames += frames_of(prediction, tags[prediction.sample_token])
        comm.append((sum(s.paper_bytes for s in prediction.comm),
                     sum(s.honest_bytes for s in prediction.comm)))  # fmt: skip
        predictions.append(prediction)
        on_sample(done)
    return make_row(cfg.model.method, setting, evaluate_frames(frames), comm), predictions


def evaluate_checkpoints(
    checkpoints: Sequence[str | Path],
    data: str | Path,
    out_dir: str | Path,
    *,
    split: str = "val",
    sweep: Sweep | None = None,
    device: str = "auto",
    version: str | None = None,
    on_progress: Callable[[str, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Evaluate every checkpoint over its sweep; write the results into ``out_dir``
    (predictions.json holds the first checkpoint's default setting).

    ``on_progress(description, samples_done)`` is called after each sample.
    """
    from model.runtime import resolve_device

    sweep = sweep if sweep is not None else Sweep()
    torch_device = resolve_device(device)
    out = Path(out_dir)
    tags = flight_tags(data, version)
    context = {"device": torch_device, "version": version}
    rows: list[dict[str, Any]] = []
    for index, path in enumerate(checkpoints):
        detector, cfg = load_detector(path, torch_device)
        method = cfg.model.method
        for setting in settings(method, sweep):
            label = f"{method} b={setting.budget:g} r={setting.rounds} n={setting.loc_noise_m:g}"

            def on_sample(done: int, label: str = label) -> None:
                if on_progress is not None:
                    on_progress(label, done)

            row, predictions = _evaluate_setting(
                detector, cfg, setting, data, split, tags, context, on_sample
            )
            rows.append(row)
            if index == 0 and setting == default_setting(method, sweep):
                payload = _predictions_json(method, setting, cfg, predictions)
                io.write_json(out / "predictions.json", payload)
    write_results(rows, out)
    plots.write_plots(rows, out)
    return rows


def summary_table(rows: Sequence[dict[str, Any]]) -> str:
    """The Markdown table the command prints (the paper's Table 3 layout)."""
    from devkit.evaluate import format_table, table3_rows

    return format_table(table3_rows([r for r in rows if r.get("smoothing", True)]))


def parse_floats(text: str) -> tuple[float, ...]:
    """``0,0.2,0.4`` → (0.0, 0.2, 0.4) (for the command line)."""
    values = tuple(float(v) for v in text.split(",") if v.strip())
    if not values or not all(math.isfinite(v) and v >= 0 for v in values):
        raise ValueError(f"expected comma-separated non-negative numbers, got {text!r}")
    return values
