"""Ground painting: the blocked, table-driven texture against a direct per-pixel formula."""

from __future__ import annotations

import numpy as np
import pytest

from coperception_uavs.core import schema
from generator.scene import ground
from generator.scene.ground import Road, paint_ground

ROADS = ([Road(-20.0, 1, True, 3.0), Road(25.0, 2, False, 4.0)], [Road(5.0, 1, False, 3.0)])
RECTS = [((30.0, 45.0, 20.0, 40.0), schema.SEM["parking"])]
TERRAIN = (92, 128, 64)


def _reference_texture(classes: np.ndarray, x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """The texture's definition, pixel by pixel in int arithmetic: class colour + (smooth noise
    truncated + fine noise) x amplitude (2 on terrain), 16 darker on sidewalk joints."""
    rng = np.random.default_rng(seed)
    size, cell = classes.shape[0], 24
    knots = -(-size // cell) + 1
    coarse = rng.uniform(-9.0, 9.0, size=(knots, knots)).astype(np.float32)
    fine = rng.integers(-5, 6, size=(size, size), dtype=np.int8)
    pos = (np.arange(size) + 0.5) / cell
    i0 = np.minimum(pos.astype(int), knots - 2)
    w = (pos - i0).astype(np.float32)
    interp = np.zeros((size, knots), dtype=np.float32)
    interp[np.arange(size), i0], interp[np.arange(size), i0 + 1] = 1 - w, w
    smooth = (interp @ coarse @ interp.T).astype(np.int16)
    colours = {schema.SEM[n]: c for n, c in ground._GROUND_RGB.items()}
    colours[schema.SEM["terrain"]] = TERRAIN
    joints = np.logical_or.outer(np.mod(y, 1.5) < 0.08, np.mod(x, 1.5) < 0.08)
    out = np.zeros((size, size, 3), dtype=np.uint8)
    for r in range(size):
        for c in range(size):
            k = int(classes[r, c])
            noise = (int(smooth[r, c]) + int(fine[r, c])) * (2 if k == schema.SEM["terrain"] else 1)
            if joints[r, c] and k == schema.SEM["sidewalk"]:
                noise -= 16
            base = colours.get(k, (0, 0, 0))
            out[r, c] = [min(max(v + noise, 0), 255) for v in base]
    return out


def test_texture_follows_its_definition() -> None:
    size, extent = 120, 96.0
    classes, rgb = paint_ground(ROADS, extent, size, True, TERRAIN, RECTS, np.random.default_rng(4))
    res = extent / size
    x = -extent / 2 + (np.arange(size) + 0.5) * res
    y = extent / 2 - (np.arange(size) + 0.5) * res
    assert {schema.SEM["sidewalk"], schema.SEM["roadway"], schema.SEM["parking"]} <= set(
        np.unique(classes)
    )
    np.testing.assert_array_equal(rgb, _reference_texture(classes, x, y, 4))


@pytest.mark.parametrize("rows", [1, 7, 1000])
def test_blocks_do_not_change_the_ground(rows: int, monkeypatch: pytest.MonkeyPatch) -> None:
    size, extent = 150, 120.0
    expected = paint_ground(ROADS, extent, size, False, TERRAIN, RECTS, np.random.default_rng(9))
    monkeypatch.setattr(ground, "_BLOCK_ROWS", rows)
    got = paint_ground(ROADS, extent, size, False, TERRAIN, RECTS, np.random.default_rng(9))
    for a, b in zip(expected, got, strict=True):
        np.testing.assert_array_equal(a, b)


def test_crossing_corners_are_rounded_by_the_curb_radius() -> None:
    """At each corner of a crossing, a pixel beyond both curbs is carriageway exactly where it
    lies within the curb radius of both and outside the quarter circle tangent to both curbs
    (a per-pixel computation), and the pixels along each curb are carriageway or sidewalk as
    before."""
    ns, ew = Road(0.0, 1, False, 3.0), Road(0.0, 2, False, 4.0)
    size, extent = 200, 60.0  # 0.3 m pixels
    classes, _ = paint_ground(
        ([ns], [ew]), extent, size, False, TERRAIN, [], np.random.default_rng(0)
    )
    res, radius = extent / size, ground.CURB_RADIUS_M
    carriage = {schema.SEM["roadway"], schema.SEM["lane_marking"]}
    checked = {True: 0, False: 0}
    for r in range(size):
        for c in range(size):
            x, y = -extent / 2 + (c + 0.5) * res, extent / 2 - (r + 0.5) * res
            dc, dr = abs(x) - ns.carriage_hw, abs(y) - ew.carriage_hw
            if not (0 <= dc < radius and 0 <= dr < radius):
                continue  # not in a corner square of the rounding
            rounded = (radius - dc) ** 2 + (radius - dr) ** 2 > radius**2
            is_carriage = int(classes[r, c]) in carriage
            assert is_carriage == rounded, (x, y)
            assert is_carriage or classes[r, c] == schema.SEM["sidewalk"], (x, y)
            checked[rounded] += 1
    assert min(checked.values()) > 20  # both sides of each arc were seen
