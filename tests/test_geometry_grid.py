"""Rectangular :class:`coperception_uavs.core.geometry.Grid`: shape, cell ↔ metric, containment."""

from __future__ import annotations

import numpy as np
import pytest

from coperception_uavs.core import geometry

#: The paper's feature map at 1 m: 192 rows (forward, x) × 352 columns (lateral, y).
PAPER = geometry.Grid(192.0, 1.0, width_m=352.0)


def test_rectangle_shape_and_square_default() -> None:
    assert PAPER.shape == (192, 352) and (PAPER.rows, PAPER.cols) == (192, 352)
    assert PAPER.num_cells == 192 * 352 and not PAPER.is_square
    with pytest.raises(ValueError, match="not square"):
        _ = PAPER.size
    with pytest.raises(ValueError, match="not square"):
        _ = PAPER.half
    square = geometry.Grid(96.0, 1.0)
    assert square.width_m == 96.0 and square.shape == (96, 96) and square.size == 96
    assert square == geometry.Grid(96.0, 1.0, width_m=96.0)
    assert PAPER.reach_m == pytest.approx(np.hypot(96.0, 176.0))
    with pytest.raises(ValueError, match="m_per_cell"):
        geometry.Grid(192.0, 10.0, width_m=8.0)


def test_forward_left_rectangle_centres_by_hand() -> None:
    # row r: x = 96 - (r + 0.5); column c: y = 176 - (c + 0.5)
    assert PAPER.centre_coordinates()[[0, 95, 96, 191]].tolist() == [95.5, 0.5, -0.5, -95.5]
    cols = PAPER.column_centre_coordinates()
    assert len(cols) == 352 and cols[[0, 175, 176, 351]].tolist() == [175.5, 0.5, -0.5, -175.5]
    centres = PAPER.cell_centres()
    assert centres.shape == (192, 352, 2)
    assert centres[0, 0].tolist() == [95.5, 175.5] and centres[191, 351].tolist() == [-95.5, -175.5]
    assert centres[10, 300].tolist() == [96 - 10.5, 176 - 300.5]
    np.testing.assert_array_equal(PAPER.to_cells([[95.5, -175.5]]), [[0.5, 351.5]])


def test_north_up_rectangle_by_hand() -> None:
    grid = geometry.Grid(192.0, 2.0, "north_up", width_m=352.0)  # rows along y, cols along x
    assert grid.shape == (96, 176)
    # cell (r, c): x = -176 + (c + 0.5)·2, y = 96 - (r + 0.5)·2
    assert grid.to_xy([[0.5, 0.5]]).tolist() == [[-175.0, 95.0]]
    assert grid.cell_centres()[95, 175].tolist() == [175.0, -95.0]
    assert grid.column_centre_coordinates()[[0, 175]].tolist() == [-175.0, 175.0]
    rows, cols = grid.cell_of(np.array([[175.9, -95.9], [-176.0, 96.0 - 1e-9]]))
    assert rows.tolist() == [95, 0] and cols.tolist() == [175, 0]


@pytest.mark.parametrize("layout", geometry.GRID_LAYOUTS)
def test_rectangle_round_trips(layout: str) -> None:
    rng = np.random.default_rng(11)
    res = float(rng.uniform(0.2, 2.0))
    grid = geometry.Grid(res * 40, res, layout, width_m=res * 136)
    lo = -np.array([grid.range_m, grid.width_m]) / 2
    if layout == "north_up":  # rows along y, columns along x
        lo = lo[::-1]
    xy = rng.uniform(lo, -lo, size=(2000, 2)) * (1 - 1e-9)
    np.testing.assert_allclose(grid.to_xy(grid.to_cells(xy)), xy, atol=1e-9)
    rows, cols = grid.cell_of(xy)
    assert rows.min() >= 0 and rows.max() < grid.rows and cols.min() >= 0 and cols.max() < grid.cols
    centres = grid.cell_centres()[rows, cols]
    assert np.all(np.abs(centres - xy) <= res / 2 + 1e-9)
    assert grid.contains(xy).all()


def test_rectangle_contains_its_own_extent_only() -> None:
    # forward extent ±96 m, lateral ±176 m: a point 150 m to the left is inside, 150 m ahead not
    points = np.array(
        [
            [0.0, 150.0],
            [150.0, 0.0],
            [95.9, -175.9],
            [-96.0, 0.0],
            [96.0, 0.0],
            [0.0, 176.0],
            [0.0, -176.0],
        ]
    )
    # cells span [0, rows) × [0, cols): the forward (+x) and left (+y) edges are in, the others out
    assert PAPER.contains(points).tolist() == [True, False, True, False, True, True, False]
    turned = geometry.Grid(352.0, 1.0, width_m=192.0)  # 352 forward × 192 lateral
    assert turned.contains(points).tolist() == [False, True, False, True, True, False, False]
