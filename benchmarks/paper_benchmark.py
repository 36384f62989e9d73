"""The paper's performance–bandwidth benchmark (Table 3, Fig. 5–6, Table 2) on generated data.

    python benchmarks/paper_benchmark.py --out bench_out            # 81 min on 2 cores (measured)
    python benchmarks/paper_benchmark.py --out bench_quick --quick  # every step, < 15 min

1. Data: training flights from one seed, held-out test flights from another (unseen town
   layouts), all three town styles and altitudes 40/60/80 m, rendered at 400×225.
2. A single-agent detector (``no_collab``: the shared encoder and head) trains end to end.
3. Its encoder is frozen and every sample's BEV features are cached
   (``model.runtime.CachedFeatures``, one cache for every method).
4. Every method — no_collab, late fusion, When2com, V2VNet, DiscoNet, V2X-ViT, Where2comm and
   the fusion ablation (none, +MHA, +SPE, +SCM) — trains its collaboration and head from that
   backbone on the cache (``model.train.train`` with ``train.frozen_encoder``), with the same
   number of steps.
5. All are scored on the test flights: BEV AP@0.3/0.5/0.7, Where2comm over budgets, rounds and
   localisation noise, the Gaussian filter on and off; recall of the vehicles the ego's own
   cameras do not see; the paper's claims checked from the measured rows.

Writes OUT/results.json, OUT/table.md, OUT/report.md and the plots; reruns skip finished steps
(``--report-only`` rewrites the report and the plots from the results).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from coperception_uavs import config as gen_config
from coperception_uavs import io
from devkit import plots
from devkit.dataset import CoUAVs
from devkit.evaluate import bev_iou
from devkit.torch_dataset import CollabDetectionDataset
from generator.run import pipeline
from model import evaluation, train
from model import methods as registry
from model.config import resolve_run_config
from model.infer import Setting, predict
from model.methods import METHODS, build_detector
from model.results import ResultRow, format_table, read_results, table3_rows, write_results
from model.runtime import CachedFeatures, dataset_config

CPU = torch.device("cpu")

log = logging.getLogger("paper_benchmark")

FULL_MAP = tuple(name for name, m in METHODS.items() if m.sends == "full maps")
#: Fusion ablation (paper Table 2): (variant, use_mha, use_spe, use_scm).
ABLATION = (("none", False, False, False), ("+MHA", True, False, False),
            ("+SPE", True, True, False), ("+SCM", True, True, True))  # fmt: skip


@dataclass(frozen=True)
class Plan:
    """Sizes of one benchmark run."""

    train_flights_per_cell: tuple[int, int]  # (discipline, dynamic) per town × altitude
    train_samples: int
    test_flights_per_cell: tuple[int, int]
    test_samples: int
    backbone_steps: int
    collab_steps: int
    budgets: tuple[float, ...]
    rounds: tuple[int, ...]
    loc_noise: tuple[float, ...]
    altitudes: tuple[float, ...] = (40.0, 60.0, 80.0)


FULL = Plan((2, 1), 4, (1, 1), 2, 600, 120, evaluation.DEFAULT_BUDGETS, (1, 2, 3),
            evaluation.DEFAULT_LOC_NOISE)  # fmt: skip
MEDIUM = Plan((1, 1), 4, (1, 0), 2, 200, 40, (0.001, 0.01, 0.1, 1.0), (1, 2, 3), (0.0, 0.6),
              altitudes=(40.0, 80.0))  # fmt: skip
QUICK = Plan((1, 0), 2, (1, 0), 2, 20, 10, (0.01, 0.1, 1.0), (1, 2), (0.0, 0.4),
             altitudes=(40.0, 80.0))  # fmt: skip
PLANS = {"full": FULL, "medium": MEDIUM, "quick": QUICK}


# --------------------------------------------------------------------------- data
def data_config(plan: Plan, train_split: bool) -> gen_config.GenerationConfig:
    discipline, dynamic = plan.train_flights_per_cell if train_split else plan.test_flights_per_cell
    fractions = (1.0, 0.0, 0.0) if train_split else (0.0, 0.0, 1.0)
    return gen_config.resolve(
        "small",
        overrides=[
            f"dataset.version=v1.0-{'train' if train_split else 'test'}",
            f"dataset.altitudes_m={list(plan.altitudes)}",
            f"dataset.discipline_per_cell={discipline}",
            f"dataset.dynamic_per_cell={dynamic}",
            f"dataset.samples_per_flight={plan.train_samples if train_split else plan.test_samples}",
            "dataset.sample_interval_s=3.0",
            f"dataset.split_fractions={list(fractions)}",
            "rig.width=400",
            "rig.height=225",
        ],
    )


def generate(root: Path, cfg: gen_config.GenerationConfig, seed: int, workers: int) -> float:
    start = time.perf_counter()
    print(pipeline.generate(cfg, seed=seed, out=root, workers=workers, resume=True), flush=True)
    return time.perf_counter() - start


# --------------------------------------------------------------------------- models
def run_config(method: str, steps: int, bev_range: float, max_rounds: int = 3,
               backbone: Path | None = None, **fusion: bool):  # fmt: skip
    sets = [f"model.method={method}", f"model.grid.range_m={bev_range}",
            f"train.steps={steps}", f"train.max_rounds={max_rounds}",
            "train.checkpoint_every=100", "train.log_every=10"]  # fmt: skip
    if backbone is not None:  # the collaboration trains on the backbone's cached features
        sets += [f"train.frozen_encoder={backbone}", "train.cache_features=true"]
    sets += [f"model.fusion.{k}={str(v).lower()}" for k, v in fusion.items()]
    return resolve_run_config(overrides=sets)


def train_backbone(root: Path, out: Path, plan: Plan, bev_range: float) -> tuple[Any, float]:
    # one round: the single-agent backbone's fusion only ever sees the ego itself
    cfg = run_config("no_collab", plan.backbone_steps, bev_range, max_rounds=1)
    start = time.perf_counter()
    last = {"t": start}

    def progress(r: train.StepReport) -> None:
        if r.loss is not None and (r.step % 25 == 0 or r.step == r.total_steps):
            now = time.perf_counter()
            print(f"  backbone step {r.step}/{r.total_steps} loss {r.loss:.3f} "
                  f"({now - last['t']:.0f} s)", flush=True)  # fmt: skip
            last["t"] = now

    summary = train.train(root, out, cfg, device="cpu", resume=out.is_dir(), on_step=progress)
    return summary, time.perf_counter() - start


def train_method(name: str, cfg, root: Path, out: Path, source: CachedFeatures,
                 seconds: dict[str, float]):  # fmt: skip
    """``cfg``'s method trained on the frozen backbone's cached features (resumable)."""
    start = time.perf_counter()

    def progress(r: train.StepReport) -> None:
        if r.loss is not None and (r.step % 50 == 0 or r.step == r.total_steps):
            print(f"  {name} step {r.step}/{r.total_steps} loss {r.loss:.3f}", flush=True)

    summary = train.train(root, out, cfg, device="cpu", resume=out.is_dir(), features=source,
                          on_step=progress)  # fmt: skip
    seconds[name] = time.perf_counter() - start
    return summary.detector.eval()


# --------------------------------------------------------------------------- scoring
def ego_only_visible(root: Path, split: str, min_pixels: int) -> dict[tuple[str, int], set[str]]:
    """(sample token, uav) → annotation tokens the UAV's own cameras show with ≥ min_pixels."""
    db = CoUAVs(root)
    out: dict[tuple[str, int], set[str]] = {}
    for token in (t for scene in db.split(split) for t in db.samples(scene)):
        for agent in db.agents(token):
            seen: set[str] = set()
            for view in agent.cameras.values():
                for rec in db.image_annotations(view.sample_data_token):
                    if rec["visible_pixels"] >= min_pixels:
                        seen.add(rec["sample_annotation_token"])
            out[(token, agent.uav)] = seen
    return out


def neighbour_only_recall(predictions, visible, iou: float = 0.5) -> dict[str, float]:
    """Recall at IoU ``iou`` (every kept detection) of the GT the ego sees itself and of the GT
    only its neighbours see, and the share of the latter."""
    hit = {"own": [0, 0], "neighbours": [0, 0]}
    for p in predictions:
        for uav, det, gt, tokens in zip(p.agent_ids, p.detections, p.gt_boxes,
                                        p.gt_tokens, strict=True):  # fmt: skip
            if len(gt) == 0:
                continue
            found = np.zeros(len(gt), bool)
            if len(det.boxes):
                found = (bev_iou(det.boxes.double().numpy(), gt) >= iou).any(axis=0)
            for token, ok in zip(tokens, found, strict=True):
                group = "own" if token in visible[(p.sample_token, uav)] else "neighbours"
                hit[group][0] += int(ok)
                hit[group][1] += 1
    total = hit["own"][1] + hit["neighbours"][1]
    return {
        "recall_own": hit["own"][0] / max(1, hit["own"][1]),
        "recall_neighbour_only": hit["neighbours"][0] / max(1, hit["neighbours"][1]),
        "neighbour_only_share": hit["neighbours"][1] / max(1, total),
    }


def score(detector, cfg, test, setting, tags, visible, variant: str = "") -> ResultRow:
    """The library's row of one setting (:func:`model.evaluation.score`) on ``test`` (DATAROOT,
    split, the feature cache), with the recall of what the ego sees and of what only its
    neighbours see as extras."""
    root, split, source = test
    stream = predict(detector, cfg, root, split, setting, device=CPU, features=source)
    row, predictions = evaluation.score(stream, tags, cfg.model.method, setting, variant=variant)
    return replace(row, extras=neighbour_only_recall(predictions, visible))


def sweep_rows(detector, cfg, test, plan, tags, visible) -> list[ResultRow]:
    """Rows of every setting the library's evaluator sweeps for this method."""
    sweep = evaluation.Sweep(plan.budgets, plan.rounds, plan.loc_noise)
    rows = []
    spec = registry.method(cfg.model.method)
    for setting in evaluation.settings(spec, sweep, cfg.model.comm):
        r = score(detector, cfg, test, setting, tags, visible)
        rows.append(r)
        print(f"  {r.title:<16} b={setting.budget:<6g} r={setting.rounds} "
              f"filter={'on' if setting.smoothing else 'off'} noise={setting.loc_noise_m:g}: "
              f"AP50 {100 * r.ap50:.2f} AP70 {100 * r.ap70:.2f} "
              f"comm {r.paper_log2_bytes:.2f}", flush=True)  # fmt: skip
    return rows


# --------------------------------------------------------------------------- claims
def _noise_free(rows: list[ResultRow], name: str, rounds: int = 1, smoothing: bool = True):
    """The method's own (not ablation) noise-free rows of one round count and filter."""
    return [r for r in rows if r.method == name and not r.variant and r.loc_noise_m == 0
            and r.rounds == rounds and r.smoothing == smoothing]  # fmt: skip


def _at_full_budget(rows: list[ResultRow], name: str) -> ResultRow | None:
    """The method's one-round, noise-free row at its largest budget (None if it has none)."""
    chosen = _noise_free(rows, name)
    return max(chosen, key=lambda r: r.budget) if chosen else None


def _claim_above_no_collab(w2c, none) -> tuple[str, bool, str]:
    above = [r for r in w2c if r.budget > 0]
    worst = min(above, key=lambda r: r.ap50 - none.ap50)
    return ("Where2comm is above no collaboration at every budget > 0",
            all(r.ap50 > none.ap50 for r in above),
            f"smallest gain {100 * (worst.ap50 - none.ap50):+.2f} AP@0.5 at budget "
            f"{worst.budget:g}")  # fmt: skip


def _claim_cheap_beats_full_maps(rows, w2c) -> tuple[str, bool, str] | None:
    full_maps = [_noise_free(rows, m)[0] for m in FULL_MAP if _noise_free(rows, m)]
    if not full_maps:
        return None
    best = max(full_maps, key=lambda r: r.ap50)
    cheap = [r for r in w2c if r.paper_log2_bytes <= best.paper_log2_bytes - np.log2(100)]
    top = max(cheap, key=lambda r: r.ap50) if cheap else None
    return ("At <= 1/100 of the full-map bytes, Where2comm >= the best full-map baseline",
            bool(top and top.ap50 >= best.ap50),
            f"best full-map {best.title} {100 * best.ap50:.2f} at {best.paper_log2_bytes:.2f}; "
            "Where2comm " + (f"{100 * top.ap50:.2f} at {top.paper_log2_bytes:.2f}"
                             if top else "has no row that cheap"))  # fmt: skip


def _claim_rounds(rows, w2c) -> tuple[str, bool, str]:
    pairs = []
    for rounds in (2, 3):
        for r in _noise_free(rows, "where2comm", rounds):
            one = [o for o in w2c if o.budget == r.budget]
            if one:
                pairs.append(r.ap50 - one[0].ap50)
    evidence = (f"AP@0.5 of 2-3 rounds minus 1 round at the same budget: min "
                f"{100 * min(pairs):+.2f}, mean {100 * np.mean(pairs):+.2f}" if pairs else "n/a")  # fmt: skip
    return ("More rounds are at least as good as fewer at equal bandwidth",
            bool(pairs) and min(pairs) >= 0, evidence)  # fmt: skip


def _claims_ablation(rows) -> list[tuple[str, bool, str]]:
    ablation = {r.variant: r for r in rows if r.method == "where2comm" and r.variant}
    if set(ablation) != {label for label, *_ in ABLATION}:
        return []
    mha, spe, scm = (ablation[k].ap50 for k in ("+MHA", "+SPE", "+SCM"))
    return [("SPE helps", spe > mha, f"+MHA {100 * mha:.2f} → +SPE {100 * spe:.2f}"),
            ("SCM helps", scm > spe, f"+SPE {100 * spe:.2f} → +SCM {100 * scm:.2f}")]  # fmt: skip


def _claim_visibility(full, none) -> tuple[str, bool, str]:
    ours, theirs = full.breakdowns["by_visibility"], none.breakdowns["by_visibility"]
    gains = {
        b: ours[b]["ap50"] - theirs[b]["ap50"]
        for b in ours
        if ours[b]["num_gt"] >= 20
        and ours[b]["ap50"] is not None  # a bin of a few boxes says nothing
    }
    best_bin = max(gains, key=gains.get) if gains else None
    return ("The gain is largest on the low-visibility bins",
            best_bin in ("1", "2") and gains[best_bin] > 0,
            "AP@0.5 gain by visibility bin (bins with >= 20 GT): "
            + (", ".join(f"{b}: {100 * g:+.2f}" for b, g in sorted(gains.items())) or "none"))  # fmt: skip


def claims(rows: list[ResultRow]) -> list[tuple[str, bool, str]]:
    """The paper's claims, each (statement, holds, the measured evidence), decided on rows."""
    none = _noise_free(rows, "no_collab")[0]
    w2c = sorted(_noise_free(rows, "where2comm"), key=lambda r: r.budget)
    full = max(w2c, key=lambda r: r.budget)
    out = [_claim_above_no_collab(w2c, none)]
    out += [c for c in [_claim_cheap_beats_full_maps(rows, w2c)] if c is not None]
    out += [_claim_rounds(rows, w2c), *_claims_ablation(rows), _claim_visibility(full, none)]
    target = full.ap50 - none.ap50
    out.append(("Target: Where2comm at full budget >= no_collab + 8 AP@0.5", target >= 0.08,
                f"{100 * full.ap50:.2f} vs {100 * none.ap50:.2f} ({100 * target:+.2f})"))  # fmt: skip
    if "recall_neighbour_only" in full.extras and "recall_neighbour_only" in none.extras:
        ours, theirs = full.extras, none.extras
        out.append(("Collaboration recovers vehicles only the neighbours see (recall at IoU 0.5)",
                    ours["recall_neighbour_only"] > theirs["recall_neighbour_only"],
                    f"Where2comm {100 * ours['recall_neighbour_only']:.1f} % vs no_collab "
                    f"{100 * theirs['recall_neighbour_only']:.1f} % (share of GT "
                    f"{100 * theirs['neighbour_only_share']:.1f} %)"))  # fmt: skip
    return out


def by_group_table(rows, group: str, methods=("no_collab", "where2comm", "late_fusion")) -> str:
    chosen = {m: _at_full_budget(rows, m) for m in methods}
    chosen = {m: r for m, r in chosen.items() if r is not None}
    keys = sorted({k for r in chosen.values() for k in r.breakdowns.get(group, {})})
    lines = [f"| {group[3:]} | " + " | ".join(chosen) + " | GT |",
             "|---|" + "---:|" * (len(chosen) + 1)]  # fmt: skip
    for k in keys:
        cells = [chosen[m].breakdowns.get(group, {}).get(k, {}).get("ap50") for m in chosen]
        text = ["–" if c is None else f"{100 * c:.2f}" for c in cells]
        gt = next(iter(chosen.values())).breakdowns.get(group, {}).get(k, {}).get("num_gt", 0)
        lines.append(f"| {k} | " + " | ".join(text) + f" | {gt} |")
    return "\n".join(lines)


def recall_table(rows) -> str:
    """Recall at IoU 0.5 of the GT the ego's own cameras see and of the GT only its neighbours
    see, per method (full budget, one round, no noise): a gain in the first comes from a closer
    or better view of what the ego sees already (resolution), in the second from what it cannot
    see (occlusion, or outside its cameras)."""
    methods = ("no_collab", "late_fusion", "where2comm", *FULL_MAP)
    lines = ["| method | recall, seen by the ego | recall, only neighbours see | share of GT only "
             "neighbours see |", "|---|---:|---:|---:|"]  # fmt: skip
    for method in methods:
        r = _at_full_budget(rows, method)
        if r is None or "recall_own" not in r.extras:
            continue
        x = r.extras
        lines.append(f"| {r.title} | {100 * x['recall_own']:.1f} % | "
                     f"{100 * x['recall_neighbour_only']:.1f} % | "
                     f"{100 * x['neighbour_only_share']:.1f} % |")  # fmt: skip
    return "\n".join(lines)


def report(rows, timings: dict[str, float], plan: Plan, args) -> str:
    size = args.size or ("quick" if args.quick else "full")
    lines = ["# Paper benchmark", "", f"Command: `python benchmarks/paper_benchmark.py "
             f"--out {args.out} --size {size}`", ""]  # fmt: skip
    lines += ["## Timings (s)", "", "| step | seconds |", "|---|---:|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in timings.items()]
    lines += ["", f"Backbone: {plan.backbone_steps} end-to-end steps; every method then "
              f"{plan.collab_steps} steps on cached features.", ""]  # fmt: skip
    lines += ["## Table 3 layout (one round, no noise)", "", format_table(table3_rows(rows))]
    ablation = [r for r in rows if r.variant]
    if ablation:
        lines += ["## Fusion ablation (Table 2 layout, full budget)", "", format_table(ablation)]
    for group in ("by_town", "by_altitude", "by_formation", "by_visibility"):
        lines += [f"## AP@0.5 {group.replace('_', ' ')} (full budget, no noise)", "",
                  by_group_table(rows, group), ""]  # fmt: skip
    lines += ["## Occlusion or resolution: recall of what the ego sees and of what it does not",
              "", recall_table(rows), ""]  # fmt: skip
    lines += ["## The paper's claims here", "", "| claim | holds | measured |", "|---|---|---|"]
    lines += [f"| {c} | {'yes' if ok else 'no'} | {ev} |" for c, ok, ev in claims(rows)]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder (resumable)")
    parser.add_argument("--quick", action="store_true", help="every step, small (< 15 min)")
    parser.add_argument(
        "--size",
        choices=tuple(PLANS),
        default=None,
        help="full (default, 81 min measured on 2 cores), medium (fewer data and steps) or quick",
    )
    parser.add_argument("--workers", type=int, default=2, help="generation processes")
    parser.add_argument("--bev-range", type=float, default=96.0, help="BEV square side (m)")
    parser.add_argument(
        "--min-pixels",
        type=int,
        default=5,
        help="pixels (at 400×225) for a camera to count as seeing a vehicle",
    )
    parser.add_argument("--train-seed", type=int, default=1000)
    parser.add_argument("--test-seed", type=int, default=2000)
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="rewrite report.md and the plots from OUT/results.json and OUT/timings.json",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(os.cpu_count() or 1)
    plan = PLANS[args.size or ("quick" if args.quick else "full")]
    out = args.out
    if args.report_only:
        rows = read_results(out / "results.json")
        write_report(rows, json.loads((out / "timings.json").read_text()), plan, args)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    start = time.perf_counter()

    print("[1/5] data", flush=True)
    train_root, test_root = out / "data-train", out / "data-test"
    timings["generate train"] = generate(train_root, data_config(plan, True), args.train_seed,
                                         args.workers)  # fmt: skip
    timings["generate test"] = generate(test_root, data_config(plan, False), args.test_seed,
                                        args.workers)  # fmt: skip

    print("[2/5] single-agent backbone, end to end", flush=True)
    backbone, timings["train backbone"] = train_backbone(
        train_root, out / "run-backbone", plan, args.bev_range
    )
    backbone_dir = out / "run-backbone"

    print("[3/5] cache features", flush=True)
    t = time.perf_counter()
    source = CachedFeatures()
    base = run_config("no_collab", plan.collab_steps, args.bev_range)
    for root, split in ((train_root, "train"), (test_root, "test")):
        dataset = CollabDetectionDataset(root, split, dataset_config(base))
        source.dataset(dataset, backbone.detector.eval(), CPU)
    timings["cache features"] = time.perf_counter() - t
    tags = evaluation.flight_tags(test_root, None)
    visible = ego_only_visible(test_root, "test", args.min_pixels)
    test = (test_root, "test", source)

    print("[4/5] train every method on the cache, [5/5] score", flush=True)
    seconds: dict[str, float] = {}
    rows: list[ResultRow] = []
    trained = {}
    for name in ("no_collab", "where2comm", *FULL_MAP):
        cfg = run_config(name, plan.collab_steps, args.bev_range, backbone=backbone_dir)
        detector = trained[name] = train_method(
            name, cfg, train_root, out / f"run-{name}", source, seconds
        )
        rows += sweep_rows(detector, cfg, test, plan, tags, visible)
        if name == "no_collab":  # late fusion: the same single-agent weights, boxes exchanged
            late_cfg = run_config("late_fusion", plan.collab_steps, args.bev_range)
            late = build_detector(late_cfg.model).eval()
            late.load_state_dict(detector.state_dict(), strict=False)
            rows += sweep_rows(late, late_cfg, test, plan, tags, visible)
    for label, mha, spe, scm in ABLATION:
        cfg = run_config("where2comm", plan.collab_steps, args.bev_range, backbone=backbone_dir,
                         use_mha=mha, use_spe=spe, use_scm=scm)  # fmt: skip
        if all((mha, spe, scm)):  # the full fusion is the Where2comm run itself
            detector = trained["where2comm"]
        else:
            run_dir = out / f"run-w2c-{label.strip('+')}"
            detector = train_method(f"w2c {label}", cfg, train_root, run_dir, source, seconds)
        setting = Setting(1.0, 1, cfg.model.comm.smoothing)
        rows.append(score(detector, cfg, test, setting, tags, visible, variant=label))
    timings.update({f"train {k}": v for k, v in seconds.items()})
    timings["total"] = time.perf_counter() - start

    write_results(rows, out)
    io.write_text(out / "timings.json", json.dumps(timings, indent=1) + "\n")
    write_report(rows, timings, plan, args)
    return 0


def write_report(rows, timings: dict[str, float], plan: Plan, args) -> None:
    """OUT/report.md and the plots, from the rows and the timings."""
    plots.write_plots(rows, args.out)  # the plots leave the ablation variants out
    text = report(rows, timings, plan, args)
    io.write_text(args.out / "report.md", text)
    print(text)


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    sys.exit(main())
