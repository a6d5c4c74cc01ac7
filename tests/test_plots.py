"""The OpenCV charts: panel grid geometry, and bars where the values are."""

from __future__ import annotations

import cv2
import numpy as np

from vswarm_train.plots import MARGIN, PANEL, histogram_panels, line_panels


def test_line_panels_grid(tmp_path):
    line_panels(tmp_path / "r.png", [1, 2, 3], {f"s{k}": [1.0, None, 3.0] for k in range(5)})
    img = cv2.imread(str(tmp_path / "r.png"))
    assert img.shape == (2 * PANEL[1], 4 * PANEL[0], 3)  # 5 panels: 4 columns, 2 rows


def test_histogram_bar_sits_over_the_values(tmp_path):
    """All 100 values at 0.25: the only bar is in bin 7 of 30, full height."""
    histogram_panels(tmp_path / "h.png", {"x": np.full(100, 0.25)})
    img = cv2.imread(str(tmp_path / "h.png"))
    green = (img[:, :, 1] > 120) & (img[:, :, 0] < 100) & (img[:, :, 2] < 100)
    green[PANEL[1] - MARGIN :] = False  # empty bins draw on the baseline only
    xs = np.nonzero(green.any(0))[0]
    width = (PANEL[0] - 10 - MARGIN) / 30
    assert xs.min() >= MARGIN + 7 * width - 1 and xs.max() <= MARGIN + 8 * width + 1
    assert green[:, xs[0]].sum() >= PANEL[1] - 2 * MARGIN - 2
