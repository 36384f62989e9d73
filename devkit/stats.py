"""Dataset statistics: counts per flight parameter and split, categories, visibility, box sizes,
motion states and the swarm's collaboration potential.

:func:`compute` reads the tables through :class:`devkit.dataset.CoUAVs` and returns plain JSON-able
data; :func:`summarise`, :func:`count_by`, :func:`motion_shares` and :func:`collaboration_counts`
are the pure maths; :func:`format_table` and :func:`to_json` render the result.

Collaboration potential (per town, altitude and formation): of the annotated vehicles whose
centre lies in an ego's BEV rectangle (``square_m`` forward by ``width_m`` lateral, 0 = a
square, in the UAV-aligned frame of :func:`geometry.bev_to_global`), the share that only its
neighbours see: no camera of the ego shows the vehicle with at least ``min_pixels`` visible
pixels (image_annotations.json), and some neighbour's camera does. Shares are pooled over every (sample, ego) pair of a cell.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from coperception_uavs.core import geometry, schema
from coperception_uavs.core.errors import DatasetError
from devkit import layouts
from devkit.dataset import CoUAVs, Flight, pose_matrix

#: Flight parameters the counts are broken down by, with the :class:`Flight` field holding each.
GROUPS: dict[str, str] = {
    "by_town": "town",
    "by_formation": "formation",
    "by_altitude": "altitude_m",
}
SIZE_AXES: tuple[str, ...] = ("w", "l", "h")
SPLITS: tuple[str, ...] = ("train", "val", "test")
#: The motion attributes of a vehicle annotation, in table order.
MOTIONS: tuple[str, ...] = ("vehicle.moving", "vehicle.stopped", "vehicle.parked")
#: The classes a vehicle in an ego's square falls into (:func:`collaboration_counts`).
SEEN_BY: tuple[str, ...] = ("ego_sees", "neighbours_only", "nobody")
DEFAULT_MIN_PIXELS, DEFAULT_SQUARE_M = 20, 96.0
#: Cell size of a rectangular potential grid: only containment is asked, to the millimetre.
POTENTIAL_RECTANGLE_M_PER_CELL = 0.001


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


def motion_shares(boxes: Iterable[tuple[str, str | None]]) -> dict[str, dict[str, float]]:
    """Per town (sorted, then ``all``): ``{boxes, moving, stopped, parked}``, the shares of the
    boxes ``(town, motion attribute or None)`` in each :data:`MOTIONS` state."""
    by_town: dict[str, Counter] = {}
    for town, motion in boxes:
        by_town.setdefault(town, Counter())[motion] += 1
        by_town.setdefault("all", Counter())[motion] += 1
    order = [*sorted(t for t in by_town if t != "all"), *(["all"] if by_town else [])]
    out = {}
    for town in order:
        counts = by_town[town]
        total = sum(counts.values())
        out[town] = {"boxes": total} | {
            m.removeprefix("vehicle."): counts[m] / total for m in MOTIONS
        }
    return out


def collaboration_counts(
    inside: np.ndarray, pixels: np.ndarray, ego: int, min_pixels: int
) -> dict[str, int]:
    """How the vehicles in one ego's square are seen: ``{vehicles, ego_sees, neighbours_only,
    nobody}``.

    :param inside: <bool: V> whether each vehicle's centre lies in the ego's BEV square.
    :param pixels: <int: V, A> each vehicle's most visible pixels in one camera of each agent.
    :param ego: the ego's column of ``pixels``.
    """
    pixels = np.asarray(pixels).reshape(len(inside), -1)[np.asarray(inside, dtype=bool)]
    ego_sees = pixels[:, ego] >= min_pixels
    others = np.delete(pixels, ego, axis=1)
    neighbour_sees = (others >= min_pixels).any(axis=1)
    return {
        "vehicles": int(len(pixels)),
        "ego_sees": int(ego_sees.sum()),
        "neighbours_only": int((~ego_sees & neighbour_sees).sum()),
        "nobody": int((~ego_sees & ~neighbour_sees).sum()),
    }


def potential_row(counts: Mapping[str, int], egos: int) -> dict[str, Any]:
    """``counts`` (summed :func:`collaboration_counts`) with ``egos`` and the pooled ``share``."""
    vehicles = counts.get("vehicles", 0)
    share = counts.get("neighbours_only", 0) / vehicles if vehicles else 0.0
    return (
        {"egos": egos, "vehicles": vehicles}
        | {k: counts.get(k, 0) for k in SEEN_BY}
        | {"share": share}
    )


def check_options(min_pixels: int, square_m: float) -> None:
    """:raises ValueError: ``min_pixels`` < 1, or ``square_m`` not a finite positive length."""
    if isinstance(min_pixels, bool) or not isinstance(min_pixels, int) or min_pixels < 1:
        raise ValueError(f"min_pixels must be an integer >= 1, not {min_pixels!r}")
    if not (isinstance(square_m, int | float) and math.isfinite(square_m) and square_m > 0):
        raise ValueError(f"square_m must be a finite length > 0, not {square_m!r}")


# --------------------------------------------------------------------------- from the tables
def compute(
    dataroot: str | os.PathLike,
    version: str | None = None,
    min_pixels: int = DEFAULT_MIN_PIXELS,
    square_m: float = DEFAULT_SQUARE_M,
    layout: str | None = None,
    width_m: float = 0.0,
) -> dict[str, Any]:
    """Statistics of the dataset under ``dataroot`` (JSON-able; see docs/dataset_format.md).

    Without image_annotations.json (the public releases), ``image_boxes``, ``boxes_per_image``
    and ``collaboration`` are None and ``unavailable`` names what is missing.

    :param min_pixels: N of the collaboration potential (visible pixels an ego camera needs).
    :param square_m: forward side of the ego's BEV rectangle of the collaboration potential.
    :param width_m: its lateral side (0 = ``square_m``, a square).
    :param layout: the dataset's layout (:data:`devkit.layouts.LAYOUT_NAMES`); None = detected.
    :raises ValueError: bad ``min_pixels`` or ``square_m`` (:func:`check_options`).
    :raises DatasetError: not a dataset, or its tables do not load.
    """
    check_options(min_pixels, square_m)
    if width_m:
        check_options(min_pixels, width_m)
    ds = CoUAVs(dataroot, version, layout=layout)
    nusc = ds.nusc
    image_records = getattr(nusc, "image_annotations", None)
    flight_of_scene = {f.token: f for f in ds.flights}
    flight_of_sample = {s["token"]: flight_of_scene[s["scene_token"]] for s in nusc.sample}
    visibility = {v["token"]: v["level"] for v in nusc.visibility}
    attribute = {a["token"]: a["name"] for a in nusc.attribute}
    annotations = nusc.sample_annotation
    boxes_per_image = Counter(r["sample_data_token"] for r in image_records or ())
    result: dict[str, Any] = {
        "dataroot": str(ds.dataroot),
        "version": ds.version,
        "layout": ds.layout,
        "unavailable": ds.unavailable,
        "flights": len(nusc.scene),
        "samples": len(nusc.sample),
        "images": len(nusc.sample_data),
        "boxes": len(annotations),
        "instances": len(nusc.instance),
        "image_boxes": None if image_records is None else len(image_records),
        "boxes_per_category": count_by(
            (a["category_name"] for a in annotations), (c["name"] for c in nusc.category)
        ),
        "visibility": count_by(
            (visibility.get(a["visibility_token"], "unknown") for a in annotations),
            (v["level"] for v in nusc.visibility),
        ),
        "boxes_per_image": None
        if image_records is None
        else _drop_n(
            summarise(
                boxes_per_image.get(sd["token"], 0) for sd in nusc.sample_data if sd["is_key_frame"]
            )
        ),
        "box_size": box_size_stats((a["category_name"], a["size"]) for a in annotations),
    }
    tables = (flight_of_scene.values(), flight_of_sample, nusc.sample_data, annotations)
    for group, attr in GROUPS.items():
        order = sorted({getattr(f, attr) for f in flight_of_scene.values()})
        result[group] = _by_flight(lambda f, a=attr: getattr(f, a), order, *tables)
    split_of = {name: split for split in SPLITS for name in ds.split(split)}
    result["by_split"] = _by_flight(lambda f: split_of.get(f.name, "none"), SPLITS, *tables)
    result["motion_by_town"] = motion_shares(
        (flight_of_sample[a["sample_token"]].town, _motion(a, attribute)) for a in annotations
    )
    result["collaboration"] = (
        None
        if image_records is None
        else collaboration_potential(ds, flight_of_sample, min_pixels, square_m, width_m)
    )
    return result


def _drop_n(summary: dict[str, float]) -> dict[str, float]:
    return {k: v for k, v in summary.items() if k in ("mean", "median", "max")}


def _by_flight(
    key: Callable[[Flight], Any],
    order: Iterable[Any],
    flights: Iterable[Flight],
    flight_of_sample: Mapping[str, Flight],
    sample_data: list[dict[str, Any]],
    annotations: list[dict[str, Any]],
) -> dict[str, dict[str, int]]:
    """``{key: {flights, samples, images, boxes}}``: ``order`` first (zeros included), the rest
    of the flights' keys after it."""
    flights = list(flights)
    order = list(order)
    values = [*order, *sorted({key(f) for f in flights} - set(order), key=str)]
    columns = {
        "flights": count_by((key(f) for f in flights), values),
        "samples": count_by((key(f) for f in flight_of_sample.values()), values),
        "images": count_by((key(flight_of_sample[r["sample_token"]]) for r in sample_data), values),
        "boxes": count_by((key(flight_of_sample[r["sample_token"]]) for r in annotations), values),
    }
    return {_key(v): {name: col[str(v)] for name, col in columns.items()} for v in values}


def _key(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _motion(annotation: Mapping[str, Any], attribute: Mapping[str, str]) -> str | None:
    """The :data:`MOTIONS` attribute of a sample_annotation record (None if it has none)."""
    names = [attribute.get(t) for t in annotation["attribute_tokens"]]
    return next((n for n in names if n in MOTIONS), None)


def collaboration_potential(
    ds: CoUAVs,
    flight_of_sample: Mapping[str, Flight],
    min_pixels: int,
    square_m: float,
    width_m: float = 0.0,
) -> dict[str, Any]:
    """``{min_pixels, square_m, width_m, cells: [{town, altitude_m, formation, egos, vehicles,
    ego_sees, neighbours_only, nobody, share}], all: {...}}``, cells sorted by town, altitude,
    formation. ``width_m``: the lateral side (0 = ``square_m``)."""
    width_m = float(width_m or square_m)
    # One cell per side where the sides are equal; millimetre cells otherwise (only containment
    # is asked, and a cell size must divide both sides).
    resolution = square_m if width_m == square_m else POTENTIAL_RECTANGLE_M_PER_CELL
    grid = geometry.Grid(square_m, resolution, width_m=width_m)
    counts: dict[tuple[str, float, str], Counter] = {}
    egos: Counter = Counter()
    for sample in ds.nusc.sample:
        flight = flight_of_sample[sample["token"]]
        cell = (flight.town, flight.altitude_m, flight.formation)
        for ego_counts in _sample_potential(ds, sample, grid, min_pixels):
            counts.setdefault(cell, Counter()).update(ego_counts)
            egos[cell] += 1
    cells = [
        {"town": town, "altitude_m": altitude, "formation": formation}
        | potential_row(counts[(town, altitude, formation)], egos[(town, altitude, formation)])
        for town, altitude, formation in sorted(counts)
    ]
    return {
        "min_pixels": min_pixels,
        "square_m": float(square_m),
        "width_m": width_m,
        "cells": cells,
        "all": potential_row(sum(counts.values(), Counter()), sum(egos.values())),
    }


def _sample_potential(
    ds: CoUAVs, sample: Mapping[str, Any], grid: geometry.Grid, min_pixels: int
) -> list[dict[str, int]]:
    """:func:`collaboration_counts` of every UAV of one sample, in UAV order."""
    row_of = {token: i for i, token in enumerate(sample["anns"])}
    cameras: dict[int, dict[str, str]] = {}  # uav -> direction -> sample_data token
    for channel, sd_token in sample["data"].items():
        direction, uav = layouts.parse_channel(channel)
        cameras.setdefault(uav, {})[direction] = sd_token
    uavs = sorted(cameras)
    pixels = np.zeros((len(row_of), len(uavs)), dtype=np.int64)  # [V, A]
    for column, uav in enumerate(uavs):
        for sd_token in cameras[uav].values():
            for rec in ds.image_annotations(sd_token):
                row = row_of.get(rec["sample_annotation_token"])
                if row is None:
                    raise DatasetError(
                        f"image annotation of sample_data {sd_token} names annotation "
                        f"{rec['sample_annotation_token']} that is not in sample {sample['token']}"
                    )
                pixels[row, column] = max(pixels[row, column], int(rec["visible_pixels"]))
    centres = np.array(
        [ds.nusc.get("sample_annotation", t)["translation"][:2] for t in sample["anns"]],
        dtype=np.float64,
    ).reshape(-1, 2)  # [V, 2]
    out = []
    for column, uav in enumerate(uavs):
        first = min(cameras[uav], key=schema.DIRECTIONS.index)  # the pose CoUAVs.agents uses
        sd = ds.nusc.get("sample_data", cameras[uav][first])
        ego_to_global = pose_matrix(ds.nusc.get("ego_pose", sd["ego_pose_token"]))
        inside = grid.contains(geometry.global_to_bev_points(ego_to_global, centres))
        out.append(collaboration_counts(inside, pixels, column, min_pixels))
    return out


# --------------------------------------------------------------------------- rendering
def to_json(stats: Mapping[str, Any]) -> str:
    return json.dumps(stats, indent=2) + "\n"


def format_table(stats: Mapping[str, Any]) -> str:
    """The statistics as aligned terminal tables."""
    totals = ("flights", "samples", "images", "boxes", "instances", "image_boxes")
    parts = [
        f"dataset {stats['dataroot']} ({stats['version']}, layout {stats['layout']})",
        _table(
            ("total", "count"),
            [(k.replace("_", " "), stats[k]) for k in totals if stats[k] is not None],
        ),
    ]
    if stats["unavailable"]:
        parts[0] += "\nunavailable without our extension tables: " + "; ".join(stats["unavailable"])
    for group in (*GROUPS, "by_split"):
        rows = [[value, *counts.values()] for value, counts in stats[group].items()]
        parts.append(
            _table((group.removeprefix("by_"), "flights", "samples", "images", "boxes"), rows)
        )
    parts.append(_table(("category", "boxes"), list(stats["boxes_per_category"].items())))
    parts.append(_table(("visibility", "boxes"), list(stats["visibility"].items())))
    bpi = stats["boxes_per_image"]
    if bpi is not None:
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
    motion = [m.removeprefix("vehicle.") for m in MOTIONS]
    motion_rows = [
        [town, row["boxes"], *(_percent(row[m]) for m in motion)]
        for town, row in stats["motion_by_town"].items()
    ]
    parts.append(_table(("motion", "boxes", *motion), motion_rows))
    if stats["collaboration"] is not None:
        parts.append(_collaboration_table(stats["collaboration"]))
    return "\n\n".join(parts)


def _collaboration_table(collab: Mapping[str, Any]) -> str:
    columns = ("egos", "vehicles", *SEEN_BY)
    rows = [
        [c["town"], _key(c["altitude_m"]), c["formation"], *(c[k] for k in columns)]
        + [_percent(c["share"])]
        for c in collab["cells"]
    ]
    rows.append(
        ["all", "", "", *(collab["all"][k] for k in columns), _percent(collab["all"]["share"])]
    )
    forward, lateral = collab["square_m"], collab.get("width_m", collab["square_m"])
    area = f"{forward:g} m square" if lateral == forward else f"{forward:g} × {lateral:g} m grid"
    title = (
        f"collaboration potential: vehicles in an ego's {area} that no "
        f"ego camera shows with >= {collab['min_pixels']} px, but a neighbour's does"
    )
    headers = ("town", "altitude", "formation", *(k.replace("_", " ") for k in columns), "share")
    return f"{title}\n{_table(headers, rows)}"


def _percent(share: float) -> str:
    return f"{100 * share:.1f} %"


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
