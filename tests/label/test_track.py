"""Walkers kept apart from frame to frame."""

from __future__ import annotations

import numpy as np

from vswarm_train.boxes import BoxXYXY
from vswarm_train.label.config import LabelConfig
from vswarm_train.label.track import walker_parts


def test_walker_parts_are_upright_and_near_a_walker_of_the_last_frame():
    """In a crop at (100, 50): an upright 3 x 12 part at crop (5, 5) and a wide 12 x 3 one at
    (20, 5). Last frame's walker box (104, 57)-(107, 69), 2 px off, padded by 0.25 of its
    12.4 px diagonal + 2 = 5.1 px, overlaps both; only the upright part continues it. Padded
    the same, a walker box at x 120-123 reaches only the wide part: nothing continues it."""
    cfg = LabelConfig()
    crop = np.zeros((40, 40), np.uint8)
    crop[5:17, 5:8] = 255
    crop[5:8, 20:32] = 127  # shadow pixels belong to parts too
    crop[6, 21] = crop[6, 24] = crop[6, 27] = 255
    walking, boxes = walker_parts(crop, (100, 50), [BoxXYXY(104, 57, 107, 69)], cfg)
    assert boxes == [BoxXYXY(105, 55, 108, 67)]
    assert walking.sum() == 36 and walking[5:17, 5:8].all()
    walking, boxes = walker_parts(crop, (100, 50), [BoxXYXY(120, 57, 123, 69)], cfg)
    assert boxes == [] and not walking.any()
