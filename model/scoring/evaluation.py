"""``cpuav evaluate``: checkpoints swept over communication settings, scored by
:mod:`devkit.evaluate`, written as results.json, table.md, plots and predictions files.

Sweeps (one row per setting, :func:`settings`):

- a method that sends selected cells (Where2comm, :data:`model.methods.registry.METHODS`): every budget
  at every round count, with the Gaussian filter as the checkpoint was trained; every budget at
  1 round with the filter off (when it is on); the localisation-noise sweep at the full budget;
- any other method: one row per noise level (no budget: nothing, boxes or full maps);
- the zero-budget controls: Where2comm at budget 0 at every round count, and ``no_collab`` at
  every round count above 1, so that what extra rounds add as network depth at zero bytes can
  be netted out of the multi-round gains (the plots leave them out: they send nothing).

Budgets and rounds of an evaluation come from the :class:`Sweep` alone (``cpuav evaluate
--budgets/--rounds``); the selection rule from ``--selection/--threshold``, else the
checkpoint's ``model.comm``. A row's communication is per frame (one sample, every ego): the
paper's bytes summed over all messages sent in every round on every edge, as
``paper_log2_bytes`` = log2 of their mean over frames, and ``honest_bytes`` (and its log2,
``honest_log2_bytes``), the mean of everything that travelled (:mod:`model.communication.messages`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from nuscenes.eval.detection.utils import category_to_detection_name
from torch import nn

from coperception_uavs.core import geometry, io
from devkit import layouts
from devkit.dataset import CoUAVs
from devkit.evaluate import FrameDetections, evaluate_frames
from devkit.targets import Detections, bev_boxes_to_global
from model.communication.messages import log2_bytes
from model.config import DEFAULT_BUDGETS, CommConfig, RunConfig
from model.methods.registry import MethodSpec, method, spec_of
from model.results.outputs import write_results
from model.results.rows import BREAKDOWNS, ResultRow, table3_rows
from model.results.tables import format_table
from model.runtime.checkpoint import LATEST
from model.runtime.data import CachedFeatures
from model.scoring.infer import SamplePrediction, Setting, load_detector, predict
from model.scoring.latency import check_latencies, moving_displacement

DEFAULT_ROUNDS = (1, 2, 3)
DEFAULT_LOC_NOISE = (0.0, 0.2, 0.4, 0.6)
#: Which settings get a predictions file: the default setting of each checkpoint, all, none.


@dataclass(frozen=True)
class Sweep:
    """What to sweep. ``selection``/``threshold`` None: each checkpoint's ``model.comm``. The
    default setting (the one predictions file by default) is the largest budget, one round,
    no noise. ``blind_ego``: every setting with each ego's own cameras dropped.
    ``latency_ms``: the default setting again at each age of the neighbours' messages
    (:mod:`model.scoring.latency`)."""

    budgets: tuple[float, ...] = DEFAULT_BUDGETS
    rounds: tuple[int, ...] = DEFAULT_ROUNDS
    loc_noise: tuple[float, ...] = DEFAULT_LOC_NOISE
    smoothing_off: bool = True
    selection: str | None = None
    threshold: float | None = None
    predictions: str = "default"
    blind_ego: bool = False
    latency_ms: tuple[float, ...] = ()


def _base_setting(spec: MethodSpec, sweep: Sweep, comm: CommConfig) -> Setting:
    """The default setting of a method whose checkpoint selects by ``comm``."""
    if not spec.budgeted:
        return Setting(1.0, 1, blind_ego=sweep.blind_ego)
    selection = sweep.selection or comm.selection
    threshold = None
    if selection == "threshold":
        threshold = comm.threshold if sweep.threshold is None else sweep.threshold
    return Setting(
        max(sweep.budgets),
        1,
        comm.smoothing,
        selection=selection,
        threshold=threshold,
        blind_ego=sweep.blind_ego,
    )


def settings(spec: MethodSpec, sweep: Sweep, comm: CommConfig) -> list[Setting]:
    """Every setting a checkpoint of ``spec`` selecting by ``comm`` is evaluated at, without
    repeats, in order."""
    base = _base_setting(spec, sweep, comm)
    out: list[Setting] = []
    if spec.budgeted:
        out += [replace(base, budget=b, rounds=r) for r in sweep.rounds for b in sweep.budgets]
        if sweep.smoothing_off and comm.smoothing:
            out += [replace(base, budget=b, smoothing=False) for b in sweep.budgets]
    out += [replace(base, loc_noise_m=n) for n in sweep.loc_noise]
    out += [replace(base, latency_ms=d) for d in sweep.latency_ms]
    if spec.budgeted:
        out += [replace(base, budget=0.0, rounds=r) for r in sweep.rounds]
    elif spec.sends == "nothing":
        out += [replace(base, rounds=r) for r in sweep.rounds if r > 1]
    return list(dict.fromkeys(out))


@dataclass(frozen=True)
class FlightTags:
    altitude_m: float
    formation: str
    town: str


def flight_tags(
    data: str | Path, version: str | None, layout: str | None = None
) -> dict[str, FlightTags]:
    """sample token → the tags of its flight (for the AP breakdowns)."""
    db = CoUAVs(data, version=version, layout=layout)
    out: dict[str, FlightTags] = {}
    for flight in db.flights:
        tags = FlightTags(flight.altitude_m, flight.formation, flight.town)
        out.update({token: tags for token in db.samples(flight.name)})
    return out


def split_size(data: str | Path, split: str, version: str | None, layout: str | None = None) -> int:
    """Samples of ``split`` (what one setting's evaluation goes through)."""
    db = CoUAVs(data, version=version, layout=layout)
    return sum(len(db.samples(scene)) for scene in db.split(split))


#: The most memory an evaluation keeps a checkpoint's F⁽⁰⁾ of the whole split in, to encode each
#: sample once for all the checkpoint's settings rather than once per setting.
FEATURE_CACHE_BYTES = 2 * 1024**3


def split_agents(
    data: str | Path, split: str, version: str | None, layout: str | None = None
) -> int:
    """Agents summed over the samples of ``split`` (how many F⁽⁰⁾ maps the split has)."""
    db = CoUAVs(data, version=version, layout=layout)
    return sum(len(db.agents(t)) for scene in db.split(split) for t in db.samples(scene))


def shared_features(
    detector: nn.Module, cfg: RunConfig, settings_count: int, agents: int
) -> CachedFeatures | None:
    """A feature cache that every setting of ``detector`` shares, or None (encode per setting).

    F⁽⁰⁾ depends on a sample's images alone (localisation noise moves poses, not features), so
    the settings of one checkpoint see the same features; caching them is exact. None for a
    single setting, for early fusion (its features depend on the other agents' poses), and when
    the ``agents`` maps of the split (:func:`split_agents`) would exceed
    :data:`FEATURE_CACHE_BYTES`.
    """
    if settings_count < 2 or not spec_of(detector).shareable_features:
        return None
    grid = cfg.model.grid.grid()
    size = agents * cfg.model.encoder.bev_channels * grid.rows * grid.cols * 4  # float32
    return CachedFeatures() if size <= FEATURE_CACHE_BYTES else None


#: The minimum visible pixels of a box in one camera for that camera to see it.
MIN_SEEN_PIXELS = 1


def swarm_seen(
    data: str | Path, split: str, version: str | None, layout: str | None = None
) -> dict[str, set[str]] | None:
    """sample token → the annotation tokens that some camera of the sample's agents shows
    (at least :data:`MIN_SEEN_PIXELS` visible pixels, image_annotations.json); None where no
    image of the split has a 2D annotation, or the dataset has none (UAV3D): nothing can be said."""
    db = CoUAVs(data, version=version, layout=layout)
    if not db.has_image_annotations:
        return None
    out = {
        token: {
            rec["sample_annotation_token"]
            for agent in db.agents(token)
            for view in agent.cameras.values()
            for rec in db.image_annotations(view.sample_data_token)
            if rec["visible_pixels"] >= MIN_SEEN_PIXELS
        }
        for scene in db.split(split)
        for token in db.samples(scene)
    }
    return out if any(out.values()) else None


def seen_only(frame: FrameDetections, tokens: Sequence[str], seen: set[str]) -> FrameDetections:
    """``frame`` with only the GT whose annotation token (``tokens``, in GT order) is in
    ``seen``; the predictions unchanged (a detection of a box that no camera shows is a false
    positive there)."""
    keep = np.array([t in seen for t in tokens], dtype=bool).reshape(-1)
    return replace(
        frame,
        gt_boxes=frame.gt_boxes[keep],
        gt_classes=frame.gt_classes[keep],
        gt_visibility=frame.gt_visibility[keep],
    )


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
        )
    ]


def frame_bytes(prediction: SamplePrediction) -> tuple[int, int]:
    """(paper bytes, honest bytes) of one sample: every message of every round and edge."""
    return sum(c.paper_bytes for c in prediction.comm), sum(c.honest_bytes for c in prediction.comm)


def make_row(
    method_name: str,
    setting: Setting,
    metrics: Mapping[str, Any],
    comm: Sequence[tuple[int, int]],
    *,
    variant: str = "",
    run: str = "",
    extras: Mapping[str, float] | None = None,
) -> ResultRow:
    """The row of one setting from its metrics (:func:`devkit.evaluate.evaluate_frames`) and
    the (paper, honest) bytes of each frame (:func:`frame_bytes`)."""
    paper = float(np.mean([p for p, _ in comm])) if comm else 0.0
    honest = float(np.mean([h for _, h in comm])) if comm else 0.0
    breakdowns = {
        group: {
            k: {m: v.get(m) for m in ("ap50", "ap70", "num_gt")} for k, v in metrics[group].items()
        }
        for group in BREAKDOWNS
    }
    return ResultRow(
        method=method_name,
        budget=setting.budget,
        rounds=setting.rounds,
        smoothing=setting.smoothing,
        selection=setting.selection,
        threshold=setting.threshold,
        loc_noise_m=setting.loc_noise_m,
        blind_ego=setting.blind_ego,
        latency_ms=setting.latency_ms,
        paper_log2_bytes=log2_bytes(paper),
        honest_bytes=honest,
        honest_log2_bytes=log2_bytes(honest),
        ap30=metrics["ap30"],
        ap50=metrics["ap50"],
        ap70=metrics["ap70"],
        num_frames=metrics["num_frames"],
        num_gt=metrics["num_gt"],
        variant=variant,
        run=run,
        breakdowns=breakdowns,
        extras=dict(extras or {}),
    )


def score(
    predictions: Iterable[SamplePrediction],
    tags: Mapping[str, FlightTags],
    method_name: str,
    setting: Setting,
    *,
    variant: str = "",
    run: str = "",
    on_sample: Callable[[], None] | None = None,
    seen: Mapping[str, set[str]] | None = None,
) -> tuple[ResultRow, list[SamplePrediction]]:
    """The one scorer: the row of a stream of predictions made at ``setting``, and the
    predictions themselves (for the predictions file and further measurements). AP is over
    every GT box; with ``seen`` (:func:`swarm_seen`) the row's extras add AP over the boxes
    that some camera of the sample's agents shows (``ap30_seen``, ``ap50_seen``,
    ``ap70_seen``, ``num_gt_seen``)."""
    frames: list[FrameDetections] = []
    visible: list[FrameDetections] = []
    comm: list[tuple[int, int]] = []
    kept: list[SamplePrediction] = []
    for prediction in predictions:
        own = frames_of(prediction, tags[prediction.sample_token])
        frames += own
        if seen is not None:
            shown = seen[prediction.sample_token]
            visible += [
                seen_only(f, t, shown) for f, t in zip(own, prediction.gt_tokens, strict=True)
            ]
        comm.append(frame_bytes(prediction))
        kept.append(prediction)
        if on_sample is not None:
            on_sample()
    extras = {}
    if seen is not None:
        metrics = evaluate_frames(visible)
        extras = {f"{k}_seen": metrics[k] for k in ("ap30", "ap50", "ap70", "num_gt")}
    row = make_row(
        method_name, setting, evaluate_frames(frames), comm, variant=variant, run=run, extras=extras
    )
    return row, kept


# --------------------------------------------------------------------------- predictions file
def detection_boxes(
    detections: Detections,
    ego2global: np.ndarray,
    classes: Sequence[str],
    sample_token: str,
    ego: int,
) -> list[dict[str, Any]]:
    """One ego's boxes as nuScenes detection results (``DetectionBox`` fields, global frame,
    size [w, l, h], quaternion wxyz) plus the ``ego`` (UAV index) that detected them. Velocity
    is not estimated: (0, 0). Full float precision, so the boxes map back exactly."""
    centers, wlh, quats = bev_boxes_to_global(detections.boxes.double().numpy(), ego2global)
    return [
        {
            "sample_token": sample_token,
            "translation": [float(v) for v in c],
            "size": [float(v) for v in s],
            "rotation": [float(v) for v in geometry.quat_normalize(q)],
            "velocity": [0.0, 0.0],
            "detection_name": category_to_detection_name(classes[int(k)]),
            "detection_score": float(score),
            "attribute_name": "",
            "ego": ego,
        }
        for c, s, q, k, score in zip(
            centers,
            wlh,
            quats,
            detections.classes.tolist(),
            detections.scores.tolist(),
            strict=True,
        )
    ]


def predictions_json(
    predictions: Iterable[SamplePrediction],
    cfg: RunConfig,
    setting: Setting,
    run: str,
    layout: str = layouts.OURS,
) -> dict[str, Any]:
    """nuScenes detection results (``{"meta", "results": {sample_token: [box, ...]}}``) of one
    setting: every ego's boxes placed with its true pose, each tagged with its ``ego``, in the
    frame in which the dataset's ``layout`` stores its boxes (:func:`layouts.detections_from_ours`)."""
    results: dict[str, list[dict[str, Any]]] = {}
    for p in predictions:
        boxes = results.setdefault(p.sample_token, [])
        for uav, det, pose in zip(p.agent_ids, p.detections, p.ego2global_true, strict=True):
            ours = detection_boxes(det, pose, cfg.model.classes, p.sample_token, int(uav))
            boxes += layouts.detections_from_ours(ours, layout)
    grid = cfg.model.grid.grid()
    half_x, half_y = grid.range_m / 2, grid.width_m / 2  # forward (rows), lateral (columns)
    meta = {
        "use_camera": True,
        "use_lidar": False,
        "use_radar": False,
        "use_map": False,
        "use_external": False,
        "method": cfg.model.method,
        "run": run,
        "layout": layout,
        "setting": asdict(setting) | {"slug": setting.slug},
        "grid_extent_m": [-half_x, half_x, -half_y, half_y],
        "velocity": "not estimated (0, 0)",
    }
    return {"meta": meta, "results": results}


def run_labels(checkpoints: Sequence[str | Path]) -> list[str]:
    """A distinct label per checkpoint, fit for a folder name: its run folder's name (a file's
    own name, but the folder's for a run's checkpoint file); where two are alike, led by their
    parent folder's name ("a-w2c" beside "b-w2c"); still alike, "-2", "-3", ..."""
    runs = [Path(p).parent if Path(p).name == LATEST else Path(p) for p in checkpoints]
    names = [(r.stem if r.suffix == ".pt" else r.name) or r.absolute().name for r in runs]
    labels, seen = [], Counter[str]()
    for name, run in zip(names, runs, strict=True):
        parent = run.absolute().parent.name
        label = f"{parent}-{name}" if names.count(name) > 1 and parent else name
        seen[label] += 1
        labels.append(label if seen[label] == 1 else f"{label}-{seen[label]}")
    return labels


def evaluate_checkpoints(
    checkpoints: Sequence[str | Path],
    data: str | Path,
    out_dir: str | Path,
    *,
    split: str = "val",
    sweep: Sweep | None = None,
    device: str = "auto",
    version: str | None = None,
    layout: str | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> list[ResultRow]:
    """Evaluate every checkpoint over its sweep; write results.json, table.md, the plots and
    ``predictions/<run>/<setting>.json`` (``model.config.PREDICTIONS``) into ``out_dir``. Each
    row has AP over every GT box and, where the dataset has 2D annotations, over the boxes some
    camera of the sample's agents shows (:func:`score`).

    ``layout`` names the dataset's layout (None: detected); ``on_progress(frames_done,
    frames_total)`` is called after each frame: one sample at one setting of one checkpoint.
    """
    from model.runtime.data import resolve_device

    sweep = sweep if sweep is not None else Sweep()
    torch_device = resolve_device(device)
    out = Path(out_dir)
    layout = layouts.of_dataset(data, version, layout)[0]
    check_latencies(sweep.latency_ms, data, version, layout)
    tags = flight_tags(data, version, layout)
    seen = swarm_seen(data, split, version, layout)
    loaded = [load_detector(path, torch_device) for path in checkpoints]
    plan = [
        (label, detector, cfg, s)
        for label, (detector, cfg) in zip(run_labels(checkpoints), loaded, strict=True)
        for s in settings(method(cfg.model.method), sweep, cfg.model.comm)
    ]
    size = split_size(data, split, version, layout)
    total, done = len(plan) * size, [0]

    def tick() -> None:
        done[0] += 1
        if on_progress is not None:
            on_progress(done[0], total)

    count = Counter(label for label, *_ in plan)
    agents = split_agents(data, split, version, layout) if max(count.values(), default=0) > 1 else 0
    caches = {
        label: shared_features(detector, cfg, count[label], agents)
        for label, (detector, cfg) in zip(run_labels(checkpoints), loaded, strict=True)
    }
    rows: list[ResultRow] = []
    for label, detector, cfg, setting in plan:
        stream = predict(
            detector,
            cfg,
            data,
            split,
            setting,
            device=torch_device,
            version=version,
            layout=layout,
            features=caches[label],
        )
        row, predictions = score(
            stream, tags, cfg.model.method, setting, run=label, on_sample=tick, seen=seen
        )
        if setting.latency_ms:
            late = {"latency_skipped_samples": size - len(predictions)}
            for _ in range(size - len(predictions)):
                tick()  # a sample without a frame Δ before it is done too
            late |= moving_displacement(data, split, setting.latency_ms, version, layout)
            row = replace(row, extras={**row.extras, **late})
        rows.append(row)
        default = _base_setting(method(cfg.model.method), sweep, cfg.model.comm)
        if sweep.predictions == "all" or (sweep.predictions == "default" and setting == default):
            payload = predictions_json(predictions, cfg, setting, label, layout)
            io.write_json(out / "predictions" / label / f"{setting.slug}.json", payload)
    write_results(rows, out)
    return rows


def summary_table(rows: Sequence[ResultRow]) -> str:
    """The Markdown table the command prints (the paper's Table 3 setting)."""
    return format_table(table3_rows(rows))
