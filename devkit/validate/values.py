"""Pure checks of single values and of prev/next chains: each returns why something is wrong.

Every function answers ``None`` (or an empty list) when its input is fine, else problem text that
names the value; none of them reads a file.
"""

from __future__ import annotations

from pathlib import PurePosixPath
from typing import Any

import numpy as np

UNIT_QUATERNION_TOL = 1e-6


def finite_vector(values: Any, n: int) -> np.ndarray | None:
    """``values`` as <float64: n> if it is a list of ``n`` finite JSON numbers, else None."""
    if not isinstance(values, list | tuple) or len(values) != n:
        return None
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return None
    v = np.asarray(values, dtype=float)
    return v if np.isfinite(v).all() else None


def field_problem(value: Any, kind: type) -> str | None:
    """Why ``value`` is not of JSON type ``kind`` (bool is no integer; integers are numbers)."""
    if kind is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    return None if ok else f"is {type(value).__name__}, expected {kind.__name__}"


def quaternion_problem(q: Any, tol: float = UNIT_QUATERNION_TOL) -> str | None:
    """Why ``q`` is not a unit quaternion ``[w, x, y, z]`` (None if it is)."""
    v = finite_vector(q, 4)
    if v is None:
        return f"rotation {q!r} is not 4 finite numbers"
    norm = float(np.linalg.norm(v))
    if abs(norm - 1.0) <= tol:
        return None
    return f"rotation {q!r} is not a unit quaternion (norm {norm:.9g})"


def intrinsic_problem(k: Any) -> str | None:
    """Why ``k`` is not a 3×3 camera matrix with positive focal lengths (None if it is)."""
    try:
        m = np.asarray(k, dtype=float)
    except (TypeError, ValueError):
        m = np.zeros(0)
    if m.shape != (3, 3) or not np.isfinite(m).all():
        return f"camera_intrinsic {k!r} is not a finite 3x3 matrix"
    if m[0, 0] <= 0 or m[1, 1] <= 0:
        return f"camera_intrinsic has non-positive focal lengths fx={m[0, 0]:g} fy={m[1, 1]:g}"
    return None


def size_problem(size: Any) -> str | None:
    """Why ``size`` is not three positive finite numbers ``[w, l, h]`` (None if it is)."""
    v = finite_vector(size, 3)
    return None if v is not None and (v > 0).all() else f"size {size!r} is not 3 positive numbers"


def translation_problem(t: Any) -> str | None:
    """Why ``t`` is not three finite numbers (None if it is)."""
    return None if finite_vector(t, 3) is not None else f"translation {t!r} is not 3 finite numbers"


def path_problem(name: Any) -> str | None:
    """Why the file name ``name`` may leave DATAROOT (absolute, ``..``, backslashes), or None."""
    if not isinstance(name, str) or not name:
        return f"file name {name!r} is not a non-empty string"
    path = PurePosixPath(name)
    if path.is_absolute() or "\\" in name or (len(name) > 1 and name[1] == ":"):
        return f"file name {name!r} is not relative to DATAROOT"
    if ".." in path.parts:
        return f"file name {name!r} leaves DATAROOT ('..')"
    return None


def box_inside(box: Any, width: Any, height: Any) -> bool:
    """Whether ``box`` = ``[x1, y1, x2, y2]`` is ordered and lies in a ``width`` × ``height`` image."""
    v = finite_vector(box, 4)
    if v is None or not isinstance(width, int) or not isinstance(height, int):
        return False
    x1, y1, x2, y2 = v
    return 0 <= x1 <= x2 <= width and 0 <= y1 <= y2 <= height


# --------------------------------------------------------------------------- chains
def chain_problems(
    table: str,
    records: list[dict[str, Any]],
    group: str,
    first: str | None = None,
    last: str | None = None,
) -> list[str]:
    """Problems of the prev/next chain that must run once through ``records`` (one group).

    ``first``/``last``: tokens the group's owner records as its ends. Timestamps, where present,
    must increase along the chain.
    """
    by_token = {r["token"]: r for r in records}
    problems = _link_problems(table, records, by_token, group)
    heads = [r["token"] for r in records if r.get("prev") == ""]
    if len(heads) != 1:
        problems.append(f"{table}.json: {group}: {len(heads)} chain starts, expected 1")
        return problems
    order = _walk(heads[0], by_token)
    if len(order) != len(records):
        problems.append(
            f"{table}.json: {group}: chain from {heads[0]} reaches {len(order)} of {len(records)} records"
        )
    stamps = [by_token[t].get("timestamp") for t in order]
    if all(isinstance(s, int) for s in stamps) and any(
        b <= a for a, b in zip(stamps, stamps[1:], strict=False)
    ):
        problems.append(f"{table}.json: {group}: timestamps do not increase along the chain")
    if first is not None and first != heads[0]:
        problems.append(
            f"{table}.json: {group}: recorded first {first} is not the chain start {heads[0]}"
        )
    if last is not None and order and last != order[-1]:
        problems.append(
            f"{table}.json: {group}: recorded last {last} is not the chain end {order[-1]}"
        )
    return problems


def _link_problems(
    table: str, records: list[dict[str, Any]], by_token: dict[str, dict[str, Any]], group: str
) -> list[str]:
    """Links that leave the group or do not link back."""
    problems = []
    for r in records:
        for key, back in (("next", "prev"), ("prev", "next")):
            other = r.get(key)
            if other == "":
                continue
            if other not in by_token:
                problems.append(f"{table}.json: {r['token']}: {key} {other!r} is not in {group}")
            elif by_token[other].get(back) != r["token"]:
                problems.append(
                    f"{table}.json: {r['token']}: {key} {other} does not link back ({back} is "
                    f"{by_token[other].get(back)!r})"
                )
    return problems


def _walk(start: str, by_token: dict[str, dict[str, Any]]) -> list[str]:
    order, seen, token = [], set(), start
    while token in by_token and token not in seen:
        order.append(token)
        seen.add(token)
        token = by_token[token].get("next")
    return order
