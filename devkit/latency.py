"""What a latency costs in space: how far the moving vehicles of a sample travelled in the Δ
before it, from their annotation tracks (each instance's boxes at the keyframes, chained by
``prev``/``next``; sweeps carry no annotations, so a time between keyframes is interpolated
linearly along the track)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from devkit.dataset import FRAME_TOLERANCE_MS, CoUAVs

#: The attribute of a vehicle that drives (not parked, not stopped) at the sample.
MOVING = "vehicle.moving"


def track_centre(db: CoUAVs, ann_token: str, time_us: float) -> np.ndarray | None:
    """<float64: 3> the centre of an annotation's instance at ``time_us`` (µs), along its track
    backwards from that annotation: the annotation there (within the frame tolerance), else the
    linear interpolation between the two around it; None before the track begins."""
    tolerance_us = FRAME_TOLERANCE_MS * 1000.0
    later = db.nusc.get("sample_annotation", ann_token)
    while True:
        later_us = db.nusc.get("sample", later["sample_token"])["timestamp"]
        if abs(later_us - time_us) <= tolerance_us:
            return np.asarray(later["translation"], dtype=np.float64)
        if not later["prev"] or later_us < time_us:
            return None
        earlier = db.nusc.get("sample_annotation", later["prev"])
        earlier_us = db.nusc.get("sample", earlier["sample_token"])["timestamp"]
        if earlier_us <= time_us:
            share = (time_us - earlier_us) / (later_us - earlier_us)
            a, b = (np.asarray(r["translation"], dtype=np.float64) for r in (earlier, later))
            return a + share * (b - a)
        later = earlier


def moving_displacements(db: CoUAVs, sample_tokens: Iterable[str], latency_ms: float) -> np.ndarray:
    """<float64: n> metres between each moving vehicle's box centre at a sample (attribute
    :data:`MOVING` there) and its centre ``latency_ms`` before, over ``sample_tokens``; a
    vehicle whose track begins later than t − Δ is left out."""
    moving = {a["token"] for a in db.nusc.attribute if a["name"] == MOVING}
    out = []
    for token in sample_tokens:
        sample = db.nusc.get("sample", token)
        for ann_token in sample["anns"]:
            ann = db.nusc.get("sample_annotation", ann_token)
            if not moving.intersection(ann["attribute_tokens"]):
                continue
            before = track_centre(db, ann_token, sample["timestamp"] - latency_ms * 1000.0)
            if before is not None:
                out.append(float(np.linalg.norm(np.asarray(ann["translation"]) - before)))
    return np.asarray(out, dtype=np.float64)
