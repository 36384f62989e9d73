"""What the OpenCV figures of the generator and the devkit share: a colour per UAV, labels that
stay readable and inside the image, lines that show on any ground, and legend strips.

Colours are RGB ``(r, g, b)`` tuples of ints in 0..255 and images <uint8: H, W, 3> RGB, drawn in
place unless a function says it returns a new image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

#: One colour per UAV (UAV k gets ``UAV_COLOURS[k % 16]``): chosen greedily, each the farthest
#: in CIELAB (ΔE 1994) from those before it, so the first ones differ most; every pair of the
#: 16 lies at least 24 ΔE apart (tests/test_palettes.py).
UAV_COLOURS: tuple[tuple[int, int, int], ...] = (
    (0, 136, 204),
    (238, 238, 0),
    (221, 0, 17),
    (221, 221, 221),
    (0, 136, 51),
    (0, 255, 255),
    (255, 0, 221),
    (119, 119, 119),
    (255, 170, 153),
    (170, 136, 0),
    (221, 187, 255),
    (85, 221, 119),
    (0, 170, 170),
    (68, 85, 255),
    (170, 102, 119),
    (102, 204, 255),
)
OUTLINE = (0, 0, 0)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_PAD = 3  # pixels between a label's text and the edge of its box
_SWATCH, _ROW_H, _GAP = 16, 26, 18  # legend: swatch side, row height, space after an entry


def uav_colour(uav: int) -> tuple[int, int, int]:
    """The colour of UAV ``uav`` in every figure."""
    return UAV_COLOURS[uav % len(UAV_COLOURS)]


def outlined_polyline(
    image: np.ndarray, points: np.ndarray, rgb, thickness: int = 2, closed: bool = False
) -> None:
    """A line through pixel ``points`` <n, 2> (x, y) in ``rgb`` over a black line two pixels
    wider, so that it shows on a ground of its own colour."""
    pts = [np.round(points).astype(np.int32)]
    cv2.polylines(image, pts, closed, OUTLINE, thickness + 2, cv2.LINE_AA)
    cv2.polylines(image, pts, closed, tuple(int(v) for v in rgb), thickness, cv2.LINE_AA)


def label(
    image: np.ndarray,
    text: str,
    anchor: tuple[int, int],
    offset: tuple[int, int] = (10, -10),
    scale: float = 0.5,
) -> tuple[int, int, int, int]:
    """Black ``text`` on a white box beside pixel ``anchor`` (x, y): up and right of it by
    ``offset``, mirrored to the other side where it would leave the image, then shifted into
    the image. Returns the box (x0, y0, x1, y1), inclusive, inside the image."""
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    box_w, box_h = w + 2 * _PAD, h + base + 2 * _PAD
    height, width = image.shape[:2]
    x0 = anchor[0] + offset[0]
    if x0 + box_w > width:
        x0 = anchor[0] - offset[0] - box_w
    y1 = anchor[1] + offset[1]
    if y1 - box_h < 0:
        y1 = anchor[1] - offset[1] + box_h
    x0 = int(np.clip(x0, 0, max(0, width - box_w)))
    y0 = int(np.clip(y1 - box_h, 0, max(0, height - box_h)))
    x1, y1 = min(width, x0 + box_w) - 1, min(height, y0 + box_h) - 1
    cv2.rectangle(image, (x0, y0), (x1, y1), (255, 255, 255), -1)
    cv2.rectangle(image, (x0, y0), (x1, y1), OUTLINE, 1)
    cv2.putText(image, text, (x0 + _PAD, y0 + _PAD + h), _FONT, scale, OUTLINE, 1, cv2.LINE_AA)
    return x0, y0, x1, y1


@dataclass(frozen=True)
class LegendEntry:
    """One entry of a legend: ``kind`` ``"patch"`` (a filled square: a class colour) or
    ``"line"`` (a line sample: a footprint, a box, a track)."""

    name: str
    rgb: tuple[int, int, int]
    kind: str = "patch"


def with_legend(image: np.ndarray, entries: Sequence[LegendEntry], title: str = "") -> np.ndarray:
    """A new image: ``image`` over a white strip naming every entry with its swatch, entries
    flowing left to right and onto further rows where the image's width is used up."""
    width = image.shape[1]
    placed, x, row = [], 8, 0
    if title:
        x += cv2.getTextSize(title, _FONT, 0.45, 1)[0][0] + _GAP
    for entry in entries:
        size = _SWATCH + 6 + cv2.getTextSize(entry.name, _FONT, 0.45, 1)[0][0]
        if x + size > width - 8 and x > 8:
            x, row = 8, row + 1
        placed.append((entry, x, row))
        x += size + _GAP
    strip = np.full(((row + 1) * _ROW_H + 6, width, 3), 255, dtype=np.uint8)
    if title:
        cv2.putText(strip, title, (8, 20), _FONT, 0.45, OUTLINE, 1, cv2.LINE_AA)
    for entry, x, row in placed:
        top, rgb = row * _ROW_H + 6, tuple(int(v) for v in entry.rgb)
        if entry.kind == "line":
            y = top + _SWATCH // 2
            cv2.line(strip, (x, y), (x + _SWATCH, y), OUTLINE, 5, cv2.LINE_AA)
            cv2.line(strip, (x, y), (x + _SWATCH, y), rgb, 3, cv2.LINE_AA)
        else:
            cv2.rectangle(strip, (x, top), (x + _SWATCH, top + _SWATCH), rgb, -1)
            cv2.rectangle(strip, (x, top), (x + _SWATCH, top + _SWATCH), OUTLINE, 1)
        origin = (x + _SWATCH + 6, top + _SWATCH - 3)
        cv2.putText(strip, entry.name, origin, _FONT, 0.45, OUTLINE, 1, cv2.LINE_AA)
    return np.concatenate([image, strip], axis=0)
