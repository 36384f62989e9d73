"""CenterNet target encoding (and decoding) in the BEV grid."""

from __future__ import annotations

import numpy as np

from devkit.targets import draw_gaussian, gaussian_radius


def test_gaussian_peak_is_one_even_at_the_border() -> None:
    heatmap = np.zeros((10, 12), np.float32)
    for row, col in [(0, 0), (9, 11), (4, 5)]:
        draw_gaussian(heatmap, row, col, radius=3)
        assert heatmap[row, col] == 1.0
    assert int((heatmap == 1).sum()) == 3 and heatmap.max() == 1.0
    assert gaussian_radius(9.0, 3.6, 0.7) > 0
