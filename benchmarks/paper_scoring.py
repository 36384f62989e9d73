"""The paper benchmark's scoring: a test set, and the scorer that keeps every row's frames
for the paired intervals, with the recall of what only the ego's neighbours see."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from devkit.dataset import CoUAVs
from devkit.evaluate import bev_iou
from devkit.uncertainty import Resampling, bootstrap_ap
from model.results import evidence
from model.results.rows import ResultRow
from model.runtime.data import CachedFeatures
from model.scoring import evaluation
from model.scoring.infer import Setting, predict

CPU = torch.device("cpu")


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


def recall_by_sight(predictions, visible, iou: float = 0.5) -> dict[str, float]:
    """Recall at IoU ``iou`` (every kept detection) of three groups of GT: seen by the ego's own
    cameras; seen only by a neighbour's (another agent of the sample); seen by no camera of the
    sample's agents. And the shares of the last two among all GT."""
    hit = {"own": [0, 0], "neighbours": [0, 0], "unseen": [0, 0]}
    for p in predictions:
        swarm = set().union(*(visible[(p.sample_token, uav)] for uav in p.agent_ids))
        for uav, det, gt, tokens in zip(
            p.agent_ids, p.detections, p.gt_boxes, p.gt_tokens, strict=True
        ):
            if len(gt) == 0:
                continue
            found = np.zeros(len(gt), bool)
            if len(det.boxes):
                found = (bev_iou(det.boxes.double().numpy(), gt) >= iou).any(axis=0)
            for token, ok in zip(tokens, found, strict=True):
                group = "unseen" if token not in swarm else "neighbours"
                if token in visible[(p.sample_token, uav)]:
                    group = "own"
                hit[group][0] += int(ok)
                hit[group][1] += 1
    total = sum(count for _, count in hit.values())
    return {
        "recall_own": hit["own"][0] / max(1, hit["own"][1]),
        "recall_neighbour_only": hit["neighbours"][0] / max(1, hit["neighbours"][1]),
        "recall_unseen": hit["unseen"][0] / max(1, hit["unseen"][1]),
        "neighbour_only_share": hit["neighbours"][1] / max(1, total),
        "unseen_share": hit["unseen"][1] / max(1, total),
    }


def edges(predictions) -> float:
    """Directed edges sender → receiver that carried bytes, per sample (every round counted
    once: an edge is a pair that talked)."""
    pairs = [
        len({(c.sender, c.receiver) for c in p.comm if c.honest_bytes > 0}) for p in predictions
    ]
    return float(np.mean(pairs)) if pairs else 0.0


@dataclass(frozen=True)
class TestSet:
    """One test set: its DATAROOT, the feature cache, the flight tags, ego-visible GT and
    (``seen``) the GT some camera of each sample's swarm shows (:func:`evaluation.swarm_seen`)."""

    name: str
    root: Path
    source: CachedFeatures
    tags: dict
    visible: dict
    seen: dict | None = None


class Scorer:
    """Scores settings on test sets; keeps every row's frames for the paired intervals."""

    def __init__(self, resamples: int):
        self.resampling = Resampling(resamples=resamples)
        self.scored: list[evidence.Scored] = []
        self.samples: list[list[str]] = []  # the sample tokens of each scored row

    def score(
        self,
        detector,
        cfg,
        test: TestSet,
        setting: Setting,
        *,
        run: str,
        variant: str = "",
        cached: bool = True,
        keep: set[str] | None = None,
    ) -> ResultRow:
        """The row of one setting with its AP@0.5 interval, the recall split and the directed
        edges that carried bytes per sample (``edges``) as extras; ``keep``: the sample tokens
        scored (default every sample of the test set)."""
        start = time.perf_counter()
        features = test.source if cached else None
        stream = predict(detector, cfg, test.root, "test", setting, device=CPU, features=features)
        if keep is not None:
            stream = (p for p in stream if p.sample_token in keep)
        row, predictions = evaluation.score(
            stream, test.tags, cfg.model.method, setting, variant=variant, run=run, seen=test.seen
        )
        frames = [
            f for p in predictions for f in evaluation.frames_of(p, test.tags[p.sample_token])
        ]
        rng = np.random.default_rng([len(self.scored), 2022])
        interval = bootstrap_ap(frames, rng, self.resampling)
        extras = row.extras | recall_by_sight(predictions, test.visible)  # AP over seen GT
        extras |= {
            "ap50_low": interval.low,
            "ap50_high": interval.high,
            "edges": edges(predictions),
        }
        row = replace(row, test_set=test.name, extras=extras)
        self.scored.append(evidence.Scored(row, frames))
        self.samples.append([p.sample_token for p in predictions])
        print(
            f"  {test.name:<10} {row.title:<16} {run:<5} b={setting.budget:<6g} "
            f"r={setting.rounds} filter={'on' if setting.smoothing else 'off'} "
            f"noise={setting.loc_noise_m:g}: AP50 {100 * row.ap50:.2f} "
            f"[{100 * interval.low:.2f}, {100 * interval.high:.2f}] "
            f"comm {row.paper_log2_bytes:.2f}{' blind' if setting.blind_ego else ''} "
            f"({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
        return row


def make_test_set(
    name: str, root: Path, source: CachedFeatures | None, min_pixels: int, *, seen: bool = False
) -> TestSet:
    """``seen``: also score every row on the GT some camera of the swarm shows
    (``ap50_seen`` ... in its extras)."""
    return TestSet(
        name,
        root,
        source,
        evaluation.flight_tags(root, None),
        ego_only_visible(root, "test", min_pixels),
        evaluation.swarm_seen(root, "test", None) if seen else None,
    )
