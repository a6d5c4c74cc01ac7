"""Blobs of crafted masks and the choice among them: the box, the skip reasons, the area limits,
continuity, widening."""

from __future__ import annotations

import numpy as np
import pytest

from vswarm_train.boxes import BoxXYXY
from vswarm_train.label.blobs import choose_blob, continuity, find_blobs, widen_to_contrast
from vswarm_train.label.config import LabelConfig, Skip


def _mask(h=200, w=300, rects=()):
    m = np.zeros((h, w), np.uint8)
    for x1, y1, x2, y2 in rects:
        m[y1:y2, x1:x2] = 255
    return m


def test_box_is_undilated_extent_of_fragments():
    """Two fragments 6 px apart (a drone's arms) join under dilation into one blob; the box is
    the extent of the undilated pixels: x 100..129, y 50..59 -> (100, 50, 130, 60)."""
    blobs = find_blobs(_mask(rects=[(100, 50, 112, 60), (118, 52, 130, 58)]), dilate_iterations=5)
    assert len(blobs) == 1
    assert blobs[0].box == BoxXYXY(100, 50, 130, 60)
    assert blobs[0].foreground_px == 12 * 10 + 12 * 6
    assert blobs[0].dilated_box.width > 30  # the dilated blob overestimates by ~iterations px


def test_extent_mask_adds_shadow_pixels_inside_the_blob():
    fg = _mask(rects=[(100, 50, 110, 60)])
    extent = fg.copy()
    extent[50:60, 95:100] = 127  # a translucent rotor KNN calls shadow, beside the body
    extent[150:160, 10:20] = 127  # a shadow elsewhere forms no blob
    (blob,) = find_blobs(fg, 5, extent)
    assert blob.box == BoxXYXY(95, 50, 110, 60)


@pytest.mark.parametrize(
    ("rects", "reason"),
    [
        ([], Skip.NO_BLOB),
        ([(100, 50, 101, 52)], Skip.NO_BLOB),  # 2 px < min_foreground_px: noise
        ([(100, 50, 102, 52)], Skip.TOO_SMALL),  # a 2x2 speck is shorter than min_box_px
        ([(0, 50, 20, 60)], Skip.BORDER),
        ([(100, 50, 104, 70)], Skip.UPRIGHT),  # 4 px wide, 20 tall: a walker, not a drone
        ([(100, 50, 120, 60), (200, 120, 219, 130)], Skip.AMBIGUOUS),
        ([(100, 50, 120, 60), (200, 120, 204, 124)], ""),  # the second blob is much smaller
        # a speck next to the drone: comparable dilated area, a tenth of the pixels: not a rival
        ([(100, 50, 120, 60), (200, 120, 202, 130)], ""),
        # 2x2 specks 6 px apart on two rows 6 px apart, joined by dilation: 40 px, 56x8 box
        (
            [
                (x, 50 + 6 * (k % 2), x + 2, 52 + 6 * (k % 2))
                for k, x in enumerate(range(100, 160, 6))
            ],
            Skip.SCATTERED,
        ),
    ],
)
def test_choose_blob_reasons(rects, reason):
    cfg = LabelConfig(dilate_iterations=6, min_fill=0.1)
    blob, why = choose_blob(find_blobs(_mask(rects=rects), 6), 300, 200, cfg, None)
    assert why == reason
    assert (blob is None) == bool(reason)


def test_area_limits():
    cfg = LabelConfig(dilate_iterations=0, min_area=0.01, max_area=0.5)
    small = find_blobs(_mask(rects=[(100, 50, 110, 60)]), 0)  # 100 px < 1 % of 60,000
    assert choose_blob(small, 300, 200, cfg, None)[1] == Skip.TOO_SMALL
    large = find_blobs(_mask(rects=[(5, 5, 295, 195)]), 0)
    assert choose_blob(large, 300, 200, cfg, None)[1] == Skip.TOO_LARGE


def test_jump_and_size_change_against_previous_box():
    """Previous box 20x10 at centre (110, 55): diagonal 22.4 px, so a jump of more than
    1.5 * 22.4 + 10 = 43.5 px is implausible; a box 2x wider, (40 + 4) / (20 + 4) = 1.83 with
    the 4 px slack, exceeds the 1.8 size ratio; a 4 px tall box after a 10 px one,
    (10 + 4) / (4 + 4) = 1.75, does not (a small drone's mask flickers by a few px)."""
    cfg = LabelConfig(dilate_iterations=2)
    last = BoxXYXY(100, 50, 120, 60)
    near = BoxXYXY(130, 50, 150, 60)  # 30 px away
    far = BoxXYXY(150, 50, 170, 60)  # 50 px away
    wide = BoxXYXY(90, 50, 130, 60)
    assert continuity(near, last, cfg) == ""
    assert continuity(far, last, cfg) == Skip.JUMP
    assert continuity(wide, last, cfg) == Skip.SIZE_CHANGE
    flat = BoxXYXY(100, 53, 120, 57)
    assert continuity(flat, last, cfg) == ""
    assert continuity(flat, last, LabelConfig(size_slack_px=0)) == Skip.SIZE_CHANGE


def test_widen_to_contrast_follows_connected_faint_pixels():
    """Raw box (10, 10)-(20, 20); faint pixels touch it on the right up to x = 24 and a separate
    faint patch sits at x 40..44: the box grows to x2 = 25 only, within a reach of 8 px."""
    contrast = np.zeros((40, 60), bool)
    contrast[12:18, 20:25] = True  # touching the box: a rotor KNN missed
    contrast[12:18, 40:45] = True  # not connected: scene texture
    grown = widen_to_contrast(BoxXYXY(10, 10, 20, 20), (0, 0), contrast, reach=8)
    assert grown == BoxXYXY(10, 10, 25, 20)
    # the crop's origin is respected: the same scene cropped at (5, 3)
    shifted = widen_to_contrast(BoxXYXY(10, 10, 20, 20), (5, 3), contrast[3:, 5:], reach=8)
    assert shifted == grown


def test_tie_between_rivals_goes_to_the_one_that_follows_the_track():
    """Two comparable blobs; the previous box sits next to the first: it is chosen. Without a
    previous box, the frame is ambiguous."""
    cfg = LabelConfig(dilate_iterations=3)
    blobs = find_blobs(_mask(rects=[(100, 50, 112, 58), (200, 120, 211, 128)]), 3)
    assert choose_blob(blobs, 300, 200, cfg, None)[1] == Skip.AMBIGUOUS
    near_second = BoxXYXY(198, 119, 209, 127)
    blob, reason = choose_blob(blobs, 300, 200, cfg, near_second)
    assert reason == "" and blob.box == BoxXYXY(200, 120, 211, 128)


def test_walker_beside_the_drone_neither_wins_nor_makes_it_ambiguous():
    """A walker (4 x 30 px, larger than the drone in dilated area and pixels) and a drone
    (16 x 8 px): the walker is not drone-shaped, so it drops out and the drone is chosen. Alone,
    the walker is skipped as upright."""
    cfg = LabelConfig(dilate_iterations=4)
    walker, drone = (50, 40, 54, 70), (200, 120, 216, 128)
    blobs = find_blobs(_mask(rects=[walker, drone]), 4)
    assert blobs[0].box == BoxXYXY(*walker)  # the walker is the largest blob
    blob, reason = choose_blob(blobs, 300, 200, cfg, None)
    assert reason == "" and blob.box == BoxXYXY(*drone)
    assert choose_blob(find_blobs(_mask(rects=[walker]), 4), 300, 200, cfg, None)[1] == Skip.UPRIGHT
