"""The labeller on crafted frames: flying, flicker, flood and warm-up, clutter, ghosts, walkers,
the slow background, the three-frame track, and the stage table."""

from __future__ import annotations

import numpy as np
import pytest

from vswarm_train.boxes import BoxXYXY
from vswarm_train.label.config import LabelConfig, Skip
from vswarm_train.label.labeller import FrameLabeller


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
