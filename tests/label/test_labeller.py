"""Mask-to-box logic on crafted masks, the skip reasons, the clutter map and the size map."""

from __future__ import annotations

import numpy as np
import pytest

from vswarm_train.formats import BoxXYXY, FormatError
from vswarm_train.label.blobs import choose_blob, continuity, find_blobs, touches, widen_to_contrast
from vswarm_train.label.clutter import clear_cells, clutter_cells, reclaim
from vswarm_train.label.config import LabelConfig, Skip, labelled_fps
from vswarm_train.label.labeller import FrameLabeller
from vswarm_train.label.size_map import SizeMap, fit_size_map
from vswarm_train.label.track import walker_parts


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


def _frames(n, flicker: bool, rng):
    """Noisy gray frames: a dark square flying left to right; optionally a patch, larger than the
    square, whose texture changes at random in place (rustling foliage)."""
    for i in range(n):
        img = np.full((240, 320), 180, np.uint8) + rng.integers(0, 3, (240, 320), dtype=np.uint8)
        x = 40 + 3 * i
        img[100:112, x : x + 12] = 40
        if flicker:
            img[180:215, 250:290] = rng.integers(60, 200, (35, 40), dtype=np.uint8)
        yield i, img, BoxXYXY(x, 100, x + 12, 112)


def _square_moved(n, rng, box_at):
    """``_frames`` with the flickering patch, the dark square drawn where ``box_at(i)`` puts it
    in frame i: (x, y, width, height), px."""
    for i, img, _ in _frames(n, True, rng):
        x, y, w, h = box_at(i)
        img[100:112] = img[100:112].clip(170, None)  # undo the square drawn by _frames
        img[y : y + h, x : x + w] = 40
        yield i, img, BoxXYXY(x, y, x + w, y + h)


def label_all(labeller: FrameLabeller, frames) -> list:
    """[(index, decision, truth)] for (index, image, truth) frames, in order."""
    out = []
    for i, img, truth in frames:
        out += [(j, d, t) for (j, t), d in labeller.push(i, img, (i, truth))]
    return out + [(j, d, t) for (j, t), d in labeller.flush()]


def test_flying_square_is_labelled_exactly():
    rng = np.random.default_rng(0)
    lab = FrameLabeller(LabelConfig(dilate_iterations=4, min_area=0.0), fps=10)
    results = label_all(lab, _frames(60, False, rng))
    assert [i for i, _, _ in results] == list(range(60))
    labelled = [(d, t) for _, d, t in results if d.labelled]
    assert len(labelled) >= 40
    assert all(d.box.iou(t) >= 0.5 for d, t in labelled)


def test_flicker_in_place_does_not_win_largest_blob():
    """Without the clutter map the flickering patch (larger than the drone) wins largest blob;
    with it, every label sits on the drone from the first frame after warm-up on (the window is
    centred, so the map knows the patch before the first decision)."""
    rng = np.random.default_rng(1)
    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)
    results = label_all(FrameLabeller(cfg, fps=30), _frames(80, True, rng))
    labelled = [(d, t) for _, d, t in results if d.labelled]
    assert len(labelled) >= 60
    assert all(d.box.iou(t) >= 0.5 for d, t in labelled)
    no_map = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_onsets=1e9, clutter_share=2.0)
    rng = np.random.default_rng(1)
    plain = label_all(FrameLabeller(no_map, fps=30), _frames(80, True, rng))
    wrong = [d for _, d, t in plain if d.labelled and d.box.iou(t) < 0.5]
    assert wrong, "the test scene must fool the plain largest-blob rule"


def test_flood_and_warmup():
    lab = FrameLabeller(LabelConfig(history=5, clutter_seconds=0), fps=10)
    img = np.full((100, 100), 100, np.uint8)
    decisions = [d for i in range(5) for _, d in lab.push(i, img, i)]
    decisions += [
        d for i in range(5, 7) for _, d in lab.push(i, np.full((100, 100), 250, np.uint8), i)
    ]
    decisions += [d for _, d in lab.flush()]
    reasons = [d.reason for d in decisions]
    # KNN calls everything foreground until it holds enough samples; then the warm-up runs on;
    # the sudden brightening floods the frame.
    assert reasons[0] == Skip.FLOOD and reasons[4] == Skip.WARMUP and reasons[5] == Skip.FLOOD
    assert len(reasons) == 7


def test_history_seconds_follows_fps():
    assert LabelConfig(history_seconds=1.0).resolved_history(30) == 30
    assert LabelConfig(history_seconds=1.0).resolved_history(10) == 10
    assert LabelConfig(history=10).resolved_history(30) == 10


def test_size_map_fit_recovers_a_linear_map():
    """Reference sizes made exactly as w = 0.8 raw - 4, h = 0.9 raw + 2: the fit returns them."""
    raw = [BoxXYXY(0, 0, w, h) for w, h in [(20, 10), (40, 30), (60, 35), (100, 80)]]
    ref = [BoxXYXY.from_center_size(*b.center, 0.8 * b.width - 4, 0.9 * b.height + 2) for b in raw]
    m = fit_size_map(raw, ref)
    assert (m.w_scale, m.w_offset, m.h_scale, m.h_offset) == pytest.approx((0.8, -4, 0.9, 2))
    out = m.apply(BoxXYXY(10, 10, 60, 40))
    assert (
        out.center == (35, 25)
        and out.width == pytest.approx(36)
        and out.height == pytest.approx(29)
    )


def test_size_map_fit_keeps_slope_one_when_the_raw_sizes_cannot_tell_a_slope():
    """V_DRONE_034's first 10 labelled frames (rounded to px): raw widths 8 px but one of 9,
    hand-drawn widths 50 41 53 40 52 59 42 41 38 37. The least-squares line through them falls
    by 5.89 px per raw px (w = -5.89 raw + 93.0), set by the one 9 px frame alone: at the clip's
    usual 7 px that gives 52 px against hand boxes of about 36. Left out, that frame leaves no
    slope to fit (its leverage is 1/10 + 0.9^2 / 0.9 = 1), so the line's leave-one-out error is
    unbounded and the offset alone is fitted: w = raw + mean(hand - raw) = raw + 37.2.
    Heights 6 6 5 6 5 6 5 4 5 4 against 45 36 47 35 45 53 37 37 34 33: the line (3.32 raw +
    22.9) predicts each frame left out with a mean squared error of 53.1, the offset alone with
    46.9 (the residuals of hand - raw about their mean 35.0, times 10/9), so h = raw + 35.0."""
    widths = [8, 8, 8, 9, 8, 8, 8, 8, 8, 8]
    heights = [6, 6, 5, 6, 5, 6, 5, 4, 5, 4]
    hand_w = [50, 41, 53, 40, 52, 59, 42, 41, 38, 37]
    hand_h = [45, 36, 47, 35, 45, 53, 37, 37, 34, 33]
    raw = [BoxXYXY(0, 0, w, h) for w, h in zip(widths, heights, strict=True)]
    ref = [BoxXYXY(0, 0, w, h) for w, h in zip(hand_w, hand_h, strict=True)]
    m = fit_size_map(raw, ref)
    assert (m.w_scale, m.w_offset, m.h_scale, m.h_offset) == pytest.approx((1, 37.2, 1, 35.0))


def test_size_map_yaml_round_trip(tmp_path):
    m = SizeMap(1.1, 18.0, 0.7, 20.0)
    m.save(tmp_path / "map.yaml", pairs=10, iou_before=0.4, iou_after=0.7)
    assert SizeMap.load(tmp_path / "map.yaml") == m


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


def _sky_frames(n: int, drone_gray: int):
    """A bright, faintly noisy sky (200) with a 12 x 8 px square of ``drone_gray`` flying right."""
    rng = np.random.default_rng(2)
    for i in range(n):
        img = np.full((240, 320), 200, np.uint8) + rng.integers(0, 3, (240, 320), dtype=np.uint8)
        x = 40 + 4 * i
        img[100:108, x : x + 12] = drone_gray
        yield i, img, BoxXYXY(x, 100, x + 12, 108)


def test_small_dark_drone_against_the_sky_is_not_shadow():
    """A drone at 0.7 of the sky's brightness (140 vs 200: 60 gray levels, far above the
    distance threshold) is "shadow" to KNN with OpenCV's tau = 0.5 (darker by less than 2x), so
    nothing is labelled; with the default tau = 0.9 it is foreground and labelled."""
    base = dict(dilate_iterations=4, min_area=0.0)
    default = label_all(FrameLabeller(LabelConfig(**base), fps=10), _sky_frames(50, 140))
    labelled = [(d, t) for _, d, t in default if d.labelled]
    assert len(labelled) >= 30 and all(d.box.iou(t) >= 0.5 for d, t in labelled)
    opencv = LabelConfig(**base, shadow_threshold=0.5)
    plain = label_all(FrameLabeller(opencv, fps=10), _sky_frames(50, 140))
    assert not any(d.labelled for _, d, _ in plain)
    assert {d.reason for _, d, _ in plain if d.reason not in (Skip.WARMUP, Skip.FLOOD)} == {
        Skip.NO_BLOB
    }


def test_drone_crossing_clutter_is_skipped_not_cut():
    """The square flies through the flickering patch's rows: while it is inside the patch (x 250
    to 290) by more than 4 px its visible part would give a cut box, so none of those frames is
    labelled. A label written while it overlaps the patch less is its whole box (the frame 3 px
    in, IoU 0.92), and every label, the ones reclaimed from the patch's clutter cells included,
    matches it."""
    rng = np.random.default_rng(3)
    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)

    def crossing(n):  # through the patch at y 180..215, x 250..290
        return _square_moved(n, rng, lambda i: (40 + 3 * i, 185, 12, 12))

    results = label_all(FrameLabeller(cfg, fps=30), crossing(90))
    assert not any(d.labelled for _, d, t in results if t.x2 > 254 and t.x1 < 286)
    overlapping = [(d, t) for _, d, t in results if d.labelled and t.x2 > 250 and t.x1 < 290]
    assert all(d.box.iou(t) >= 0.9 for d, t in overlapping)
    labelled = [(d, t) for _, d, t in results if d.labelled]
    assert len(labelled) >= 30
    assert all(d.box.iou(t) >= 0.5 for d, t in labelled)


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


def test_drone_skimming_a_clutter_cell_is_labelled():
    """The square flies along y 165..176 past the flickering patch (y 180..215): its bottom row
    lies in the patch's clutter cells (y 176..191) but 3 px above the patch itself. Clearing
    whole cells cuts that row, so with reclaiming off those frames are skipped as touching
    clutter; reclaimed, they are labelled with the square's exact box."""

    def skimming(rng):
        return _square_moved(90, rng, lambda i: (40 + 3 * i, 165, 12, 12))

    def over_patch_cells(cfg):
        results = label_all(FrameLabeller(cfg, fps=30), skimming(np.random.default_rng(4)))
        return [(d, t) for _, d, t in results if t.x1 >= 240 and t.x2 <= 304]

    base = dict(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)
    cut = over_patch_cells(LabelConfig(**base, clutter_pixel_share=0.0))
    assert {d.reason for d, _ in cut} == {Skip.CLUTTER}
    reclaimed = over_patch_cells(LabelConfig(**base))
    assert len(reclaimed) == len(cut) >= 15
    assert all(d.labelled and d.box.iou(t) >= 0.9 for d, t in reclaimed)


def test_box_cut_by_clutter_is_grown_back_before_the_size_check():
    """A 20 x 6 bar flies along y 174..180, just above the flickering patch (y 180..215, x
    250..290): its lower 4 rows lie in the patch's clutter cells (y 176..191, x 240..303), so
    clearing cuts its box to 2 rows. Without slack, 2 / 6 against the whole bar of the frame
    before is a size change. Checked before reclaiming (as it was), the first cut frame failed,
    its cut box became the track, and the grown-back box of every later frame failed against
    that: none over the patch's cells was labelled. The checks now judge the grown-back box.
    Then the faint pixels restored in the cleared cells grew each of those boxes 4 px down into
    the patch (IoU 0.43, wrong labels); they stay cleared now.

    Out in the open the labels have IoU 0.8 with the bar (KNN learns the dark interior of a
    uniform bar as background, and the box starts 4 px short of its trailing edge), and so do
    these: reclaiming reaches 4 px (half the dilation), the 4 cut rows."""

    def skimming(rng):
        return _square_moved(90, rng, lambda i: (40 + 3 * i, 174, 20, 6))

    cfg = LabelConfig(dilate_iterations=8, min_area=0.0, clutter_seconds=3.0, size_slack_px=0.0)
    results = label_all(FrameLabeller(cfg, fps=30), skimming(np.random.default_rng(5)))
    open_sky = [(d, t) for _, d, t in results if t.x1 >= 150 and t.x2 <= 240]
    over_cells = [(d, t) for _, d, t in results if t.x1 >= 232 and t.x2 <= 285]
    assert len(open_sky) >= 20 and len(over_cells) >= 12
    assert all(d.labelled and d.box.iou(t) >= 0.75 for d, t in open_sky + over_cells)


def test_drone_wholly_inside_clutter_cells_is_followed():
    """An 8 x 8 square flies down x 296..304 at 3 px a frame, past the flickering patch (x
    250..290, y 180..215), inside the patch's clutter-cell column (x 288..303) from y 176 to
    224. Clearing removes all of it there (it was no_blob); the square's pixels are busy for a
    few frames of the window, so put back next to its previous box they form its blob again.
    The window reaches a quarter of the box's diagonal + 2 px, 4.8 px: no patch pixel."""

    def down(rng):
        return _square_moved(70, rng, lambda i: (296, 60 + 3 * i, 8, 8))

    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)
    results = label_all(FrameLabeller(cfg, fps=30), down(np.random.default_rng(7)))
    inside = [(d, t) for _, d, t in results if t.y1 >= 180 and t.y2 <= 224]
    assert len(inside) >= 12
    assert all(d.labelled and d.box.iou(t) >= 0.9 for d, t in inside)


def test_slow_background_learns_pixels_far_from_it_slowly():
    """Frame 0 (gray 180) sets the slow background wherever KNN calls it background (all but
    one foreground pixel at (5, 5)). For 20 more frames KNN calls the same pixels background,
    while a 10 x 10 patch reads 40 (a drone KNN has absorbed) and the rest 185 (a slow drift).
    The patch differs by 140, over the 12-level extent threshold: it is learnt only once KNN
    has called it background for more than its history (10 frames: frames 10..20, 11 updates),
    and then at BACKGROUND_FAR_RATE 0.015: 40 + 140 * 0.985^11 = 158.56 (at 0.05 from frame 1
    on it would be 40 + 140 * 0.95^20 = 90.19, and the drone's past position would stay faint
    after it left). The drift differs by 5 and is learnt at 0.05 from frame 1 on: 185 - 5 *
    0.95^20 = 183.21. The foreground pixel was never background: its background is unknown."""
    lab = FrameLabeller(LabelConfig(), fps=30)
    mask = np.zeros((60, 80), np.uint8)
    mask[5, 5] = 255
    lab.push_mask(0, np.full((60, 80), 180, np.uint8), mask)
    frame = np.full((60, 80), 185, np.uint8)
    frame[30:40, 40:50] = 40
    for i in range(1, 21):
        lab.push_mask(i, frame, mask)
    assert lab.background.mean[35, 45] == pytest.approx(158.56, abs=0.01)
    assert lab.background.mean[50, 10] == pytest.approx(183.21, abs=0.01)
    assert lab.background.known[5, 5] == 0 and lab.background.known[50, 10] == 255


def test_drone_absorbed_for_less_than_the_history_is_not_learnt():
    """A drone hovers over the patch for 11 frames: KNN calls it foreground for 3, then has
    absorbed it (background) for 8, fewer than its history of 10, and the drone flies on. The
    slow background at the patch stays the sky's 180 exactly. It used to learn the drone at
    0.015 a frame, 180 - 140 * (1 - 0.985^8) = 164.0: a faint trail the next box grew over."""
    lab = FrameLabeller(LabelConfig(), fps=30)
    sky, drone = np.full((60, 80), 180, np.uint8), np.full((60, 80), 180, np.uint8)
    drone[30:40, 40:50] = 40
    nothing, on_patch = np.zeros((60, 80), np.uint8), np.zeros((60, 80), np.uint8)
    on_patch[30:40, 40:50] = 255
    lab.push_mask(0, sky, nothing)
    frames = [(drone, on_patch)] * 3 + [(drone, nothing)] * 8 + [(sky, on_patch)] * 2
    for i, (gray, mask) in enumerate(frames, start=1):
        lab.push_mask(i, gray, mask)
    assert lab.background.mean[35, 45] == 180.0


def test_first_frame_drone_is_not_learnt_as_background():
    """KNN calls the whole first frame foreground, and the drone's patch for one frame more;
    then the drone has gone. The patch's slow background is unknown until KNN first calls it
    background, and is then that frame's sky (180), at once. It used to start as the first
    frame KNN did not flood, drone included, and forget the drone at 0.015 a frame."""
    lab = FrameLabeller(LabelConfig(), fps=30)
    sky, drone = np.full((60, 80), 180, np.uint8), np.full((60, 80), 180, np.uint8)
    drone[30:40, 40:50] = 40
    on_patch = np.zeros((60, 80), np.uint8)
    on_patch[30:40, 40:50] = 255
    lab.push_mask(0, drone, np.full((60, 80), 255, np.uint8))
    lab.push_mask(1, drone, on_patch)
    assert lab.background.known[35, 45] == 0
    assert lab.background.mean[10, 10] == 180.0  # known from frame 1 on
    for i in range(2, 6):
        lab.push_mask(i, sky, np.zeros((60, 80), np.uint8))
    assert lab.background.mean[35, 45] == 180.0


def _crafted_flight(
    labeller: FrameLabeller, n: int, box_at, ghost_at=None, walker_at=None, prime: int = 0
) -> list:
    """[(index, decision, truth)] for masks made by hand rather than by KNN: sky 180 and, where
    ``box_at(i)`` puts it ((x, y, w, h) px, or None), a dark drone (40) with mask 255 on it;
    ``ghost_at(i)`` adds mask 255 over sky (KNN's samples there still the drone);
    ``walker_at(i)`` another dark mover, not the drone. ``prime``: the labeller is primed with
    that many first frames, as a run does."""
    frames = []
    for i in range(n):
        gray = np.full((240, 320), 180, np.uint8)
        mask = np.zeros((240, 320), np.uint8)
        truth = None
        for at in (walker_at, box_at):
            if at is not None and at(i) is not None:
                x, y, w, h = at(i)
                gray[y : y + h, x : x + w] = 40
                mask[y : y + h, x : x + w] = 255
        if box_at(i) is not None:
            x, y, w, h = box_at(i)
            truth = BoxXYXY(x, y, x + w, y + h)
        if ghost_at is not None and ghost_at(i) is not None:
            x, y, w, h = ghost_at(i)
            mask[y : y + h, x : x + w] = 255
        frames.append((gray, mask, truth))
    if prime:
        labeller.prime([gray for gray, _, _ in frames[:prime]])
    out = []
    for i, (gray, mask, truth) in enumerate(frames):
        out += [(j, d, t) for (j, t), d in labeller.push_mask(i, gray, mask, (i, truth))]
    return out + [(j, d, t) for (j, t), d in labeller.flush()]


def test_slow_drone_at_the_end_of_a_flight_is_not_clutter():
    """A 20 x 12 drone enters at frame 110 of 150 and flies 1 px a frame: a 16 px cell is
    under it for at most 16 + 20 = 36 frames. The clutter window is 91 frames (3 s at 30 fps);
    near the end it now stays 91 frames long, ending at the last frame: 36 / 91 = 0.40 of it,
    under clutter_share 0.5. Cut short (frames i - 45 .. 149, 46 frames at i = 149), it made
    those cells busy for up to 36 / 46 = 0.78 of it: clutter, and the drone was cleared. The
    boxes are exact: the slow background starts where KNN sees sky, not as the first frame with
    foreground (which held the drone and left it a 2 px trail)."""
    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)

    def box_at(i):
        return (100 + (i - 110), 100, 20, 12) if i >= 110 else None

    results = _crafted_flight(FrameLabeller(cfg, fps=30), 150, box_at)
    late = [(d, t) for i, d, t in results if 112 <= i <= 148]
    assert len(late) == 37
    assert all(d.labelled and d.box.iou(t) == 1.0 for d, t in late), {d.reason for d, _ in late}


def test_ghost_left_behind_a_drone_is_not_in_its_box():
    """KNN flags 10 px of sky behind the drone as foreground (its samples there are still the
    drone that hovered): the frame does not differ from the slow background there, so those
    pixels are dropped and the box is the drone's own 12 x 12. With them the box was 22 x 12,
    IoU 0.55."""
    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)

    def box_at(i):
        return (40 + 3 * i, 100, 12, 12) if i >= 5 else None

    def ghost_at(i):
        return (30 + 3 * i, 100, 10, 12) if i >= 5 else None

    results = _crafted_flight(FrameLabeller(cfg, fps=30), 60, box_at, ghost_at)
    labelled = [(d, t) for _, d, t in results if d.labelled]
    assert len(labelled) >= 40
    assert all(d.box.iou(t) == 1.0 for d, t in labelled)


def test_walker_that_comes_within_the_dilation_of_the_drone_stays_out_of_its_box():
    """A 3 x 12 walker (upright) starts 30 px below a 20 x 10 drone, apart from it at 4
    dilations (blobs join across 8 px), and closes in 1 px a frame until 5 px below it, where
    the two blobs join. Seen apart, it is followed as a walker and leaves the mask before the
    dilation: every box is the drone's own. Before, the joined blob's box took in the walker
    from frame 23 on (20 x 29, IoU 0.34)."""
    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)

    def box_at(i):
        return (40 + 2 * i, 100, 20, 10)

    def walker_at(i):
        return (48 + 2 * i, max(115, 140 - i), 3, 12)

    results = _crafted_flight(FrameLabeller(cfg, fps=30), 60, box_at, walker_at=walker_at)
    labelled = [(i, d, t) for i, d, t in results if d.labelled]
    assert len(labelled) >= 45
    assert max(i for i, _, _ in labelled) >= 55  # still labelled once the blobs are joined
    assert all(d.box.iou(t) == 1.0 for _, d, t in labelled), [
        (i, d.box) for i, d, t in labelled if d.box.iou(t) < 1.0
    ]


def test_ghost_where_the_drone_started_is_not_labelled():
    """The drone starts at (40, 100), 12 x 12, and flies 3 px a frame; KNN, started from frame
    0, calls its starting place foreground until frame 20. Primed with the first 30 frames
    (each pixel under the drone for at most 4 of them), the slow background there is the sky,
    so the ghost is dropped and every frame from the end of the warm-up (10) on is labelled
    with the drone's own box. Unprimed, the slow background there started as frame 0, drone
    included, so the ghost stayed: frames 10-11 were ambiguous (two blobs of one size) and
    frames 12-20 labelled the ghost (IoU 0), which stood still and so followed the track."""
    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0, prime_seconds=1.0)

    def box_at(i):
        return (40 + 3 * i, 100, 12, 12)

    def ghost_at(i):
        return (40, 100, 12, 12) if i <= 20 else None

    labeller = FrameLabeller(cfg, fps=30)
    assert labeller.prime_frames == 30
    results = _crafted_flight(labeller, 60, box_at, ghost_at, prime=labeller.prime_frames)
    labelled = [(i, d, t) for i, d, t in results if d.labelled]
    assert [i for i, _, _ in labelled] == list(range(10, 60))
    assert all(d.box.iou(t) == 1.0 for _, d, t in labelled)
    unprimed = _crafted_flight(FrameLabeller(cfg, fps=30), 60, box_at, ghost_at)
    assert [i for i, d, t in unprimed if d.labelled and d.box.iou(t) == 0.0] == list(range(12, 21))
    with pytest.raises(RuntimeError, match="before the first frame"):
        labeller.prime([np.zeros((240, 320), np.uint8)])


def test_last_frame_of_a_track_is_labelled_and_a_two_frame_glitch_is_not():
    """A drone flies from frame 0 to 30 and vanishes; a blob then shows for frames 40 and 41
    only. Frame 30 ends a track of 21 frames past the warm-up: labelled (before, it needed a
    next frame to continue it, and was skipped). The glitch is no three-frame track."""
    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)

    def box_at(i):
        if i <= 30:
            return (40 + 3 * i, 100, 12, 12)
        return (200, 50, 12, 12) if i in (40, 41) else None

    results = _crafted_flight(FrameLabeller(cfg, fps=30), 50, box_at)
    assert [i for i, d, _ in results if d.labelled] == list(range(10, 31))
    assert [d.reason for i, d, _ in results if i in (40, 41)] == [Skip.UNCONFIRMED] * 2


def test_speck_too_small_in_the_frames_around_it_is_not_labelled():
    """A speck flickers between 4 x 2 px (long side >= min_box_px 3) on even frames and 2 x 2
    (too small) on odd ones. A too-small blob neither continues a track nor confirms one, so no
    frame is labelled; before, every even frame after the warm-up was, confirmed by the too-small
    specks around it (as a speck in V_DRONE_051's tree line was, twice)."""
    cfg = LabelConfig(dilate_iterations=4, min_area=0.0, clutter_seconds=3.0)

    def box_at(i):
        return (100 + i, 100, 4 if i % 2 == 0 else 2, 2)

    results = _crafted_flight(FrameLabeller(cfg, fps=30), 40, box_at)
    assert not any(d.labelled for _, d, _ in results)
    assert {d.reason for i, d, _ in results if i >= 10 and i % 2} == {Skip.TOO_SMALL}
    assert {d.reason for i, d, _ in results if i >= 10 and not i % 2} == {Skip.UNCONFIRMED}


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


def test_label_settings_yaml_round_trip(tmp_path):
    """Every setting comes back; the size map applied is recorded beside them, readable by
    --size-map."""
    cfg = LabelConfig(history=25, shadow_threshold=0.5, history_seconds=1.5)
    cfg.save(tmp_path / "s.yaml", SizeMap(1.1, 18.0, 0.7, 20.0))
    assert LabelConfig.load(tmp_path / "s.yaml") == cfg
    assert SizeMap.load(tmp_path / "s.yaml") == SizeMap(1.1, 18.0, 0.7, 20.0)
    (tmp_path / "bad.yaml").write_text("label_settings: {every: 0}\n")
    with pytest.raises(FormatError, match=r"bad\.yaml: labeller settings: every must be at least"):
        LabelConfig.load(tmp_path / "bad.yaml")


def test_label_settings_yaml_records_the_frame_rate_labelled_at(tmp_path):
    """The labeller's windows are in seconds, so the frame rate a flight was labelled at is part
    of what labelled it: an image folder has none of its own (`--fps`)."""
    LabelConfig().save(tmp_path / "s.yaml", fps=10.0)
    assert labelled_fps(tmp_path / "s.yaml") == 10.0
    LabelConfig().save(tmp_path / "none.yaml")
    assert labelled_fps(tmp_path / "none.yaml") is None
    (tmp_path / "bad.yaml").write_text("label_settings: {}\nfps: fast\n")
    with pytest.raises(FormatError, match=r"bad\.yaml: fps must be a positive number"):
        labelled_fps(tmp_path / "bad.yaml")


def test_clutter_pixel_block_below_grow_limit_is_refused():
    """Growing over pixels busier than those that stop the box would let a box grow over the
    pixels it must stop at."""
    with pytest.raises(
        ValueError, match="clutter_pixel_block must be at least clutter_pixel_share"
    ):
        LabelConfig(clutter_pixel_share=0.3)
    assert LabelConfig(clutter_pixel_share=0.3, clutter_pixel_block=0.3).clutter_pixel_block == 0.3


def test_every_skip_reason_has_one_stage_in_the_table():
    """The report's stage column comes from STAGE_OF_SKIP; each stage it names is a row of the
    table in the labeller's docstring, and that row lists the reason."""
    from vswarm_train.label import labeller

    assert set(labeller.STAGE_OF_SKIP) == set(Skip)
    table = labeller.__doc__
    rows = {line.split("  ")[0].strip(): line for line in table.splitlines() if "  " in line}
    names = {"flood_test": "flood test", "warmup": "warm-up"}
    for reason, stage in labeller.STAGE_OF_SKIP.items():
        row = rows[names.get(stage, stage)]
        following = table[table.index(row) :].split("\n", 3)[:3]  # a row may wrap
        assert reason.value in " ".join(following), (reason, stage)
