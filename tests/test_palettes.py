"""The colours of the figures: semantic classes and UAVs that a reader tells apart (pairwise
distances in CIELAB, ΔE 1994), labels that stay inside the image, lines that show on a ground
of their own colour, and legend strips that name every entry."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from coperception_uavs.core import drawing, schema
from coperception_uavs.core.drawing import LegendEntry

#: Below this ΔE 1994, two flat colours side by side read as one to many eyes.
DISTINCT = 20.0


def _lab(rgb) -> np.ndarray:
    """CIELAB (D65) of sRGB colours <..., 3> in 0..255."""
    c = np.asarray(rgb, float) / 255
    c = np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = c @ m.T / [0.95047, 1.0, 1.08883]
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack(
        [116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1
    )


def delta_e94(a, b) -> float:
    """ΔE 1994 (graphic arts weights, symmetric: the chroma's geometric mean)."""
    (l1, a1, b1), (l2, a2, b2) = _lab(a), _lab(b)
    c1, c2 = np.hypot(a1, b1), np.hypot(a2, b2)
    dh2 = max((a1 - a2) ** 2 + (b1 - b2) ** 2 - (c1 - c2) ** 2, 0.0)
    c = np.sqrt(c1 * c2)
    return float(
        np.sqrt((l1 - l2) ** 2 + ((c1 - c2) / (1 + 0.045 * c)) ** 2 + dh2 / (1 + 0.015 * c) ** 2)
    )


def _closest(colours: dict) -> tuple[float, str, str]:
    return min(
        (delta_e94(colours[p], colours[q]), p, q) for p, q in itertools.combinations(colours, 2)
    )


def test_the_distance_is_zero_for_one_colour_and_large_for_black_and_white() -> None:
    assert delta_e94((10, 200, 30), (10, 200, 30)) == 0
    assert delta_e94((0, 0, 0), (255, 255, 255)) == pytest.approx(100, abs=0.1)


@pytest.mark.parametrize("classes", [schema.SEMANTIC_CLASSES, schema.BEV_CLASSES])
def test_semantic_classes_are_pairwise_distinct(classes) -> None:
    distance, p, q = _closest({c.name: c.color for c in classes})
    assert distance >= DISTINCT, (p, q, distance)


@pytest.mark.parametrize("uavs", [5, 10, 16])
def test_uav_colours_are_pairwise_distinct_up_to_16_uavs(uavs: int) -> None:
    distance, p, q = _closest({k: drawing.uav_colour(k) for k in range(uavs)})
    assert distance >= DISTINCT, (p, q, distance)


@pytest.mark.parametrize("anchor", [(0, 0), (199, 0), (0, 99), (199, 99), (100, 50), (195, 3)])
def test_a_label_stays_inside_the_image(anchor: tuple[int, int]) -> None:
    image = np.zeros((100, 200, 3), np.uint8)
    x0, y0, x1, y1 = drawing.label(image, "UAV 15", anchor)
    assert 0 <= x0 < x1 < 200 and 0 <= y0 < y1 < 100
    assert x1 - x0 > 40 and (image[y0 + 1 : y1, x0 + 1 : x1] == 255).all(-1).mean() > 0.5
    assert (image[:, :x0] == 0).all() and (image[:, x1 + 1 :] == 0).all()  # nothing outside it


def test_a_line_shows_on_a_ground_of_its_own_colour() -> None:
    sidewalk = schema.SEMANTIC_CLASSES[schema.SEM["sidewalk"]].color
    image = np.full((60, 60, 3), sidewalk, np.uint8)
    drawing.outlined_polyline(image, np.array([[5, 30], [55, 30]]), sidewalk, 2)
    column = image[:, 30]
    assert max(delta_e94(px, sidewalk) for px in column) > 50  # its black edge


def test_a_legend_names_every_entry_below_the_image_and_wraps() -> None:
    image = np.zeros((50, 300, 3), np.uint8)
    entries = [
        LegendEntry(f"class {i}", drawing.uav_colour(i), ("patch", "line")[i % 2])
        for i in range(12)
    ]
    shown = drawing.with_legend(image, entries, "title:")
    assert shown.shape[1] == 300 and shown.shape[0] > 50 + 3 * 26  # several rows
    assert (shown[:50] == 0).all()
    strip = shown[50:]
    for entry in entries:
        assert (strip == entry.rgb).all(-1).sum() >= 6, entry
