"""Ground painting: the blocked, table-driven texture against a direct per-pixel formula."""

from __future__ import annotations

import numpy as np
import pytest

from coperception_uavs import schema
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
