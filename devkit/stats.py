"""Dataset statistics: counts per flight parameter, categories, visibility, box sizes.

:func:`compute` reads the tables through :class:`devkit.dataset.CoUAVs` and returns plain JSON-able
data; :func:`summarise` and :func:`count_by` are the pure maths; :func:`format_table` and
:func:`to_json` render the result.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from devkit.dataset import CoUAVs

#: Flight parameters the counts are broken down by, with the :class:`Flight` field holding each.
GROUPS: dict[str, str] = {
    "by_town": "town",
    "by_formation": "formation",
    "by_altitude": "altitude_m",
}
SIZE_AXES: tuple[str, ...] = ("w", "l", "h")


# --------------------------------------------------------------------------- pure maths
def summarise(values: Iterable[float]) -> dict[str, float]:
    """``{n, mean, std, min, max, median}`` of ``values`` (zeros when there are none)."""
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return {"n": 0, "mean": 0.0, "std": 0.0, "min": 0.0, "max": 0.0, "median": 0.0}
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "std": float(v.std()),
        "min": float(v.min()),
        "max": float(v.max()),
        "median": float(np.median(v)),
    }


def count_by(keys: Iterable[Any], order: Iterable[Any] = ()) -> dict[str, int]:
    """Occurrences of each key, listing ``order`` first (zeros included), then the rest sorted."""
    counts = Counter(keys)
    first = list(order)
    rest = sorted((k for k in counts if k not in first), key=str)
    return {str(k): counts.get(k, 0) for k in (*first, *rest)}


def box_size_stats(sizes: Iterable[tuple[str, list[float]]]) -> dict[str, dict[str, dict]]:
    """Per category, per axis ``w, l, h``: :func:`summarise` of the box sizes ``(category, [w, l, h])``."""
    by_category: dict[str, list[list[float]]] = {}
    for category, size in sizes:
        by_category.setdefault(category, []).append(size)
    return {
        category: {axis: summarise(row[i] for row in rows) for i, axis in enumerate(SIZE_AXES)}
        for category, rows in sorted(by_category.items())
    }


# --------------------------------------------------------------------------- from the tables
def compute(dataroot: str | os.PathLike, version: str | None = None) -> dict[str, Any]:
    """Statistics of the dataset under ``dataroot`` (JSON-able; see docs/dataset_format.md).

    :raises DatasetError: not a dataset, or its tables do not load.
    """
    ds = CoUAVs(dataroot, version)
    nusc = ds.nusc
    flight_of_scene = {f.token: f for f in ds.flights}
    flight_of_sample = {s["token"]: flight_of_scene[s["scene_token"]] for s in nusc.sample}
    visibility = {v["token"]: v["level"] for v in nusc.visibility}
    annotations = nusc.sample_annotation
    boxes_per_image = Counter(r["sample_data_token"] for r in ds.nusc.image_annotations)
    result: dict[str, Any] = {
        "dataroot": str(ds.dataroot),
        "version": ds.version,
        "flights": len(nusc.scene),
        "samples": len(nusc.sample),
        "images": len(nusc.sample_data),
        "boxes": len(annotations),
        "instances": len(nusc.instance),
        "image_boxes": len(nusc.image_annotations),
        "boxes_per_category": count_by(
            (a["category_name"] for a in annotations), (c["name"] for c in nusc.category)
        ),
        "visibility": count_by(
            (visibility.get(a["visibility_token"], "unknown") for a in annotations),
            (v["level"] for v in nusc.visibility),
        ),
        "boxes_per_image": _drop_n(
            summarise(boxes_per_image.get(sd["token"], 0) for sd in nusc.sample_data)
        ),
        "box_size": box_size_stats((a["category_name"], a["size"]) for a in annotations),
    }
    for group, attr in GROUPS.items():
        result[group] = _by_flight_param(
            attr, flight_of_scene.values(), flight_of_sample, nusc.sample_data, annotations
        )
    return result


def _drop_n(summary: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in summary.items() if k in ("mean", "median", "max")}


def _by_flight_param(
    attr: str,
    flights: Iterable[Any],
    flight_of_sample: Mapping[str, Any],
    sample_data: list[dict[str, Any]],
    annotations: list[dict[str, Any]],
) -> dict[str, dict[str, int]]:
    """``{value: {flights, samples, images, boxes}}`` for one flight parameter."""
    flights = list(flights)
    order = sorted({getattr(f, attr) for f in flights})
    columns = {
        "flights": count_by((getattr(f, attr) for f in flights), order),
        "samples": count_by((getattr(f, attr) for f in flight_of_sample.values()), order),
        "images": count_by(
            (getattr(flight_of_sample[r["sample_token"]], attr) for r in sample_data), order
        ),
        "boxes": count_by(
            (getattr(flight_of_sample[r["sample_token"]], attr) for r in annotations), order
        ),
    }
    return {_key(v): {name: col[str(v)] for name, col in columns.items()} for v in order}


def _key(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


# --------------------------------------------------------------------------- rendering
def to_json(stats: Mapping[str, Any]) -> str:
    return json.dumps(stats, indent=2) + "\n"


def format_table(stats: Mapping[str, Any]) -> str:
    """The statistics as aligned terminal tables."""
    totals = ("flights", "samples", "images", "boxes", "instances", "image_boxes")
    parts = [
        f"dataset {stats['dataroot']} ({stats['version']})",
        _table(("total", "count"), [(k.replace("_", " "), stats[k]) for k in totals]),
    ]
    for group in GROUPS:
        rows = [[value, *counts.values()] for value, counts in stats[group].items()]
        parts.append(
            _table((group.removeprefix("by_"), "flights", "samples", "images", "boxes"), rows)
        )
    parts.append(_table(("category", "boxes"), list(stats["boxes_per_category"].items())))
    parts.append(_table(("visibility", "boxes"), list(stats["visibility"].items())))
    bpi = stats["boxes_per_image"]
    parts.append(
        _table(
            ("per image", "mean", "median", "max"),
            [["boxes", bpi["mean"], bpi["median"], bpi["max"]]],
        )
    )
    size_rows = [
        [category, axis, s["mean"], s["std"], s["min"], s["max"]]
        for category, axes in stats["box_size"].items()
        for axis, s in axes.items()
    ]
    parts.append(_table(("box size [m]", "axis", "mean", "std", "min", "max"), size_rows))
    return "\n\n".join(parts)


def _table(headers: Iterable[str], rows: Iterable[Iterable[Any]]) -> str:
    """Left-aligned first column, right-aligned numbers, a rule under the header."""
    cells = [list(headers)] + [[_cell(v) for v in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(cells[0]))]
    lines = [
        "  ".join(
            c.ljust(w) if i == 0 else c.rjust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in cells
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _cell(value: Any) -> str:
    return f"{value:.2f}" if isinstance(value, float) else str(value)
