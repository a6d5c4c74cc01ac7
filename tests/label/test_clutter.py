"""The clutter map's cells, clearing and reclaiming, on crafted counts and masks."""

from __future__ import annotations

import numpy as np

from vswarm_train.boxes import BoxXYXY
from vswarm_train.label.blobs import touches
from vswarm_train.label.clutter import clear_cells, clutter_cells, reclaim
from vswarm_train.label.config import LabelConfig


def test_clutter_cells_spill_into_neighbours_only_next_to_clutter():
    """Limits 7 onsets / 0.5 share, spill 0.5: cell (1, 1) flickers 8 times (clutter); its
    neighbour (1, 2) 4 times (>= 3.5: spill, so clutter); cell (1, 4), as busy as that neighbour
    but two cells from clutter, is not; nor is (3, 0), busy 30 % of the window (< 0.5), or its
    neighbour (2, 0) of clutter, busy 30 % without flickering (a hovering drone, not foliage);
    (0, 0), busy 60 % of the window, is clutter on its own."""
    onsets = np.zeros((4, 5))
    share = np.zeros((4, 5))
    onsets[1, 1], onsets[1, 2], onsets[1, 4] = 8, 4, 4
    share[3, 0] = share[2, 0] = 0.3
    share[0, 0] = 0.6
    cells = clutter_cells(onsets, share, LabelConfig())
    expected = np.zeros((4, 5), np.uint8)
    expected[1, 1] = expected[1, 2] = expected[0, 0] = 1
    np.testing.assert_array_equal(cells, expected)


def test_clear_cells_and_touches_work_in_frame_pixels():
    """A 40 x 40 crop at frame (20, 10) over 16-px cells: cell (row 1, col 2) covers frame
    x 32..47, y 16..31, i.e. crop x 12..27, y 6..21; only those pixels are zeroed. A box ending
    2 px left of that cell touches it within the 3 px margin, one 5 px away does not."""
    crop = np.full((40, 40), 255, np.uint8)
    cells = np.zeros((4, 5), np.uint8)
    cells[1, 2] = 1
    out = clear_cells(crop, (20, 10), cells)
    assert crop.min() == 255  # a copy
    assert (out == 0).sum() == 16 * 16 and not out[6:22, 12:28].any()
    cleared = (crop > 0) & (out == 0)
    assert touches(BoxXYXY(20, 20, 30, 25), (20, 10), cleared)  # x2 = 30, cell from 32
    assert not touches(BoxXYXY(20, 20, 27, 25), (20, 10), cleared)  # 5 px away


def test_reclaim_grows_over_rarely_busy_cleared_pixels_only():
    """A 30 x 40 crop at frame (10, 20). The box (20, 30, 30, 35) lost its bottom rows to a
    clutter cell: cleared pixels at crop x 12..17, y 15..17 (frame x 22..27, y 35..37), busy
    2 % of the window, so the box grows to y2 = 38. Foliage cleared far off (crop (35, 25),
    busy 60 %) does not matter; the same foliage at crop (19, 16), inside the grown box two
    pixels right of the reclaimed rows, means the cut may hide more drone: None. A pixel there
    busy 8 %, between the grow limit (5 %) and the block limit (10 %), does not stop it."""
    cleared = np.zeros((30, 40), bool)
    share = np.zeros((30, 40))
    cleared[15:18, 12:18], share[15:18, 12:18] = True, 0.02
    cleared[25, 35], share[25, 35] = True, 0.6
    box = BoxXYXY(20, 30, 30, 35)
    grown = BoxXYXY(20, 30, 30, 38)
    assert reclaim(box, (10, 20), cleared, share, 0.05, 0.1, reach=10) == grown
    cleared[16, 19], share[16, 19] = True, 0.08
    assert reclaim(box, (10, 20), cleared, share, 0.05, 0.1, reach=10) == grown
    share[16, 19] = 0.6
    assert reclaim(box, (10, 20), cleared, share, 0.05, 0.1, reach=10) is None
