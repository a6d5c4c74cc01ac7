"""Dataset loading and checks, mosaic geometry, pasted drones, multi-scale sizes, collate."""

from __future__ import annotations

import random
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import yolo_folder
from vswarm_train.augment import AugmentConfig, mosaic, paste_drones
from vswarm_train.data import (
    Split,
    YoloDataset,
    collate,
    label_path,
    load_split,
    to_input,
    with_background_share,
)
from vswarm_train.formats import FormatError, write_data_yaml
from vswarm_train.sizes import multiscale_sizes


def test_multiscale_sizes():
    """Multiples of 32 in [512 / 1.5, 512 * 1.5] = [341.3, 768]: 352 ... 768."""
    sizes = multiscale_sizes(512)
    assert sizes[0] == 352 and sizes[-1] == 768 and all(s % 32 == 0 for s in sizes)
    assert multiscale_sizes(320) == list(range(224, 481, 32))


@pytest.mark.parametrize("scale", [0.0, 0.5])
def test_mosaic_keeps_boxes_on_their_pixels(scale):
    """Four images each with one bright rectangle and its label; after the mosaic every bright
    pixel lies inside a kept box, and every kept box holds bright pixels, with each tile at the
    training size or (scale jitter) at up to 1.5 and down to 0.5 times it."""
    rng = random.Random(3)
    images, labels = [], []
    for k in range(4):
        img = np.full((120, 160), 30, np.uint8)
        x1, y1, x2, y2 = 20 + 10 * k, 30, 70 + 10 * k, 80
        img[y1:y2, x1:x2] = 250
        images.append(img)
        labels.append(
            np.array(
                [[0, (x1 + x2) / 2 / 160, (y1 + y2) / 2 / 120, (x2 - x1) / 160, (y2 - y1) / 120]],
                np.float32,
            )
        )
    for _ in range(5):
        out, lab = mosaic(images, labels, 128, rng, AugmentConfig(scale=scale))
        assert out.shape == (128, 128)
        bright = out > 200
        inside = np.zeros_like(bright)
        for _, cx, cy, w, h in lab:
            x1, y1 = round(float((cx - w / 2) * 128)), round(float((cy - h / 2) * 128))
            x2, y2 = round(float((cx + w / 2) * 128)), round(float((cy + h / 2) * 128))
            assert bright[y1:y2, x1:x2].mean() > 0.9  # the box sits on its rectangle
            inside[max(0, y1 - 1) : y2 + 1, max(0, x1 - 1) : x2 + 1] = True
        # bright pixels outside every box only where a box was dropped as too small
        assert (bright & ~inside).sum() <= 4 * 5 * 128


def test_pasted_drones_land_on_free_ground_at_the_tile_scale():
    """A donor frame of 200 x 160 px holds a 20 x 10 px bright drone (250) on dark ground (30),
    labelled with a 24 x 14 px box at (100, 80); the sample is a 128 x 128 grey (114) image with
    one box in its top-left quarter. Scaled as a mosaic tile (long side 200 -> 128: factor
    0.64) the box is 15.36 x 8.96 -> 15 x 9 px. Each paste lies off the existing box; inside it
    the drone's middle is bright, the box's corners (the donor's dark ground, 0 grey levels from
    its border's median) keep the sample's grey, and nothing outside the box changed. A donor
    without labels gives nothing, nor one whose drone is 15 grey levels off its ground (below
    PASTE_HIGH, 18: no pixel fully drone); the input image is left as it was."""
    donor = np.full((160, 200), 30, np.uint8)
    donor[75:85, 90:110] = 250
    donor_labels = np.array([[0, 100 / 200, 80 / 160, 24 / 200, 14 / 160]], np.float32)
    sample = np.full((128, 128), 114, np.uint8)
    own = np.array([[0, 0.25, 0.25, 0.5, 0.5]], np.float32)  # the top-left quarter
    rng, cfg = random.Random(0), AugmentConfig()
    for _ in range(20):
        before = sample.copy()
        donors = [(donor, donor_labels), (donor, np.zeros((0, 5), np.float32))]
        out, lab = paste_drones(sample, own, donors, 128, rng, cfg)
        assert np.array_equal(sample, before) and len(lab) == 2
        assert np.array_equal(lab[0], own[0])
        _, cx, cy, w, h = lab[1]
        assert (round(float(w * 128)), round(float(h * 128))) == (15, 9)
        x1, y1 = round(float((cx - w / 2) * 128)), round(float((cy - h / 2) * 128))
        assert x1 >= 64 or y1 >= 64  # not on the box already there
        box = out[y1 : y1 + 9, x1 : x1 + 15]
        assert (box[3:6, 3:12] > 200).all()
        assert box[0, 0] == box[0, -1] == box[-1, 0] == box[-1, -1] == 114
        outside = out.copy()
        outside[y1 : y1 + 9, x1 : x1 + 15] = 114
        assert (outside == 114).all()
    faint = donor.copy()
    faint[75:85, 90:110] = 30 + 15  # 15 grey levels off its ground: never fully drone
    out, lab = paste_drones(sample, own, [(faint, donor_labels)], 128, rng, cfg)
    assert len(lab) == 1 and np.array_equal(out, sample)


def test_mosaic_scale_jitter_changes_the_drone_sizes():
    """A 50 px wide rectangle in a 160 px wide frame is 50 * 128 / 160 = 40 px wide in a 128 px
    mosaic tile; with scale 0.5 its width is 40 * U(0.5, 1.5): at most 60 px, seldom 40."""
    img = np.full((120, 160), 30, np.uint8)
    img[40:80, 50:100] = 250
    label = np.array([[0, 75 / 160, 60 / 120, 50 / 160, 40 / 120]], np.float32)
    widths = {}
    for scale in (0.0, 0.5):
        rng, found = random.Random(0), []
        for _ in range(40):
            _, lab = mosaic([img] * 4, [label] * 4, 128, rng, AugmentConfig(scale=scale))
            whole = lab[np.abs(lab[:, 3] / lab[:, 4] - 1.25) < 0.05]  # uncut: still 5:4
            found += [float(w * 128) for w in whole[:, 3]]
        widths[scale] = np.array(found)
    at_40 = {scale: np.mean(np.abs(w - 40) <= 1) for scale, w in widths.items()}
    assert at_40[0.0] > 0.8 and at_40[0.5] < 0.3  # the rest: boxes cut at a tile's edge
    assert widths[0.5].max() <= 61 and widths[0.5].max() > 50


def test_bad_label_names_file_and_line(tmp_path):
    data = yolo_folder(
        tmp_path, {"a": "0 0.5 0.5 0.1 0.1\n", "b": "0 0.5 0.5 0.1 0.1\n0 1.2 0.5 0.1 0.1\n"}
    )
    with pytest.raises(FormatError, match=r"b\.txt:2: box outside"):
        load_split(data, "train")
    split = load_split(data, "train", skip_bad=True)
    assert [p.stem for p in split.images] == ["a"] and len(split.bad) == 1


def test_class_out_of_range_and_escape(tmp_path):
    data = yolo_folder(tmp_path, {"a": "3 0.5 0.5 0.1 0.1\n"})
    with pytest.raises(FormatError, match=r"a\.txt:1: class 3"):
        load_split(data, "train")
    write_data_yaml(tmp_path / "evil.yaml", tmp_path, ["../../etc"], [])
    with pytest.raises(FormatError, match="escapes"):
        load_split(tmp_path / "evil.yaml", "train")


def test_background_and_validation_letterbox(tmp_path):
    data = yolo_folder(tmp_path, {"a": "", "b": "0 0.5 0.5 0.25 0.5\n"})
    split = load_split(data, "val")
    ds = YoloDataset(split, 32, None)
    img, lab, _, shape = ds[1]
    # 64x48 -> long side 32: 32x24, padded to 32x32; the box's y and h shrink by 24 / 32
    assert img.shape == (32, 32) and shape == (48, 64)
    assert lab[0].tolist() == pytest.approx([0, 0.5, 0.375, 0.25, 0.375])
    images, targets, _, _ = collate([ds[0], ds[1]])
    assert images.shape == (2, 1, 32, 32) and targets.tolist() == [[1, 0, 0.5, 0.375, 0.25, 0.375]]
    x = to_input(images, "cpu")
    assert x.shape == (2, 3, 32, 32) and float(x.max()) <= 1.0
    assert label_path(split.images[0]).name == "a.txt"


def _drone_frames(root, names):
    """The train split of 64 x 48 frames ``names``, each a 10 x 6 px drone of 250 on black
    (rows 21-26, columns 27-36) in a 14 x 10 px box."""
    for name in names:
        (root / "images" / "f").mkdir(parents=True, exist_ok=True)
        (root / "labels" / "f").mkdir(parents=True, exist_ok=True)
        frame = np.zeros((48, 64), np.uint8)
        frame[21:27, 27:37] = 250
        cv2.imwrite(str(root / "images" / "f" / f"{name}.png"), frame)
        (root / "labels" / "f" / f"{name}.txt").write_text("0 0.5 0.5 0.21875 0.208333\n")
    write_data_yaml(root / "data.yaml", root, ["images/f"], ["images/f"])
    return load_split(root / "data.yaml", "train")


def test_training_samples_get_pasted_drones_the_same_each_time(tmp_path):
    """Three 64 x 48 frames, each a 10 x 6 px bright drone on black in a 14 x 10 px box; whole
    frames (no mosaic) at 64 px with copy_paste 2: a sample holds its own drone and up to two
    pasted ones, and the same (epoch, index) draws the same sample again."""
    split = _drone_frames(tmp_path, "abc")
    plain = YoloDataset(split, 64, AugmentConfig(mosaic=False, flip_lr=0, brightness=0))
    pasted = YoloDataset(
        split, 64, AugmentConfig(mosaic=False, flip_lr=0, brightness=0, copy_paste=2)
    )
    counts = [len(pasted[i][1]) for i in range(3) for _ in range(2)]
    assert [len(plain[i][1]) for i in range(3)] == [1, 1, 1]
    assert max(counts) == 3 and min(counts) >= 2
    for i in range(3):
        first, again = pasted[i], pasted[i]
        assert np.array_equal(first[0], again[0]) and np.array_equal(first[1], again[1])
        assert (first[0] > 200).sum() > (plain[i][0] > 200).sum()


def _with_decoy(root: Path, decoys: str = "0 0.15625 0.166667 0.21875 0.208333\n") -> Split:
    """``_drone_frames`` 'a' and 'b', and a black background image 'z' (an empty label file)
    holding a 10 x 6 px object of 120 at rows 5-10, columns 5-14, which its decoys file boxes
    14 x 10 px: centre (10, 8), so 0.15625, 0.166667, 0.21875, 0.208333 of 64 x 48."""
    _drone_frames(root, "ab")
    frame = np.zeros((48, 64), np.uint8)
    frame[5:11, 5:15] = 120
    cv2.imwrite(str(root / "images" / "f" / "z.png"), frame)
    (root / "labels" / "f" / "z.txt").write_text("")
    (root / "decoys" / "f").mkdir(parents=True)
    (root / "decoys" / "f" / "z.txt").write_text(decoys)
    return load_split(root / "data.yaml", "train")


def test_decoys_are_pasted_with_no_label_and_leave_the_rest_of_the_sample(tmp_path):
    """The split of ``_with_decoy`` lists 'z' and its box as decoys, its labels empty. Whole
    frames at 64 px with decoys 1: a drone frame's sample keeps its one label, and differs from
    the sample without decoys in exactly the object's 60 px, now 120 (its box's other pixels
    are black as its border, so drone_mask weighs them 0; it lands where no box lies, at its
    size: 64 / 64 x 1, no scale); the same (epoch, index) draws it again."""
    split = _with_decoy(tmp_path)
    assert [p.name for p, _ in split.decoys] == ["z.png"] and len(split.labels[2]) == 0
    assert split.decoys[0][1].tolist() == [pytest.approx([0, 0.15625, 0.166667, 0.21875, 0.208333])]
    whole = {"mosaic": False, "flip_lr": 0, "brightness": 0}
    plain = YoloDataset(split, 64, AugmentConfig(**whole))
    decoyed = YoloDataset(split, 64, AugmentConfig(**whole, decoys=1))
    for epoch in range(3):
        plain.set_epoch(epoch), decoyed.set_epoch(epoch)
        for i in (0, 1):
            (before, labels, *_), (after, same, *_) = plain[i], decoyed[i]
            changed = before != after
            assert changed.sum() == 60 and set(after[changed].tolist()) == {120}
            assert np.array_equal(labels, same) and len(same) == 1
            assert np.array_equal(decoyed[i][0], after)


def test_a_malformed_decoys_file_is_named_or_skipped(tmp_path):
    with pytest.raises(FormatError, match=r"decoys/f/z\.txt:1: expected the 5 columns"):
        _with_decoy(tmp_path, "0 0.5 0.5\n")
    split = load_split(tmp_path / "data.yaml", "train", skip_bad=True)
    assert [p.name for p in split.images] == ["a.png", "b.png"] and not split.decoys
    assert len(split.bad) == 1 and "decoys/f/z.txt:1" in split.bad[0]


def test_blur_softens_the_drone_and_keeps_its_light_and_box(tmp_path):
    """The drone of ``_drone_frames`` as a whole frame at 64 px (a training sample pads 16 rows
    below: the drone stays at rows 21-26, columns 27-36). Unblurred its pixels are 0 or 250; with
    blur 1 every sample is blurred, sigma >= 0.5 px, so its edges take values in between. A
    Gaussian kernel sums to 1: the drone's light, 60 px x 250 = 15,000, stays within the 4 px
    around it (the kernel's tail past 4 px at sigma 1.5, 2.7 sigma, is under 1 %; rounding
    moves each of the 18 x 14 pixels by at most 0.5). The box is the same."""
    split = _drone_frames(tmp_path, "a")
    plain = YoloDataset(split, 64, AugmentConfig(mosaic=False, flip_lr=0, brightness=0))
    blurred = YoloDataset(split, 64, AugmentConfig(mosaic=False, flip_lr=0, brightness=0, blur=1.0))
    sharp, soft = plain[0][0][17:31, 23:41], blurred[0][0][17:31, 23:41]
    assert sharp.sum() == 15_000 and set(np.unique(sharp).tolist()) == {0, 250}
    assert ((soft > 0) & (soft < 250)).sum() >= 20
    assert int(soft.sum(dtype=np.int64)) == pytest.approx(15_000, rel=0.02)
    assert np.array_equal(plain[0][1], blurred[0][1])


def _split(drones: int, backgrounds: int) -> Split:
    """``drones`` images with a box each, then ``backgrounds`` with none (paths only)."""
    box = np.array([[0, 0.5, 0.5, 0.1, 0.1]], np.float32)
    images = [Path(f"d{k}.png") for k in range(drones)] + [
        Path(f"b{k}.png") for k in range(backgrounds)
    ]
    labels = [box] * drones + [np.zeros((0, 5), np.float32)] * backgrounds
    return Split(images, labels, [])


@pytest.mark.parametrize(
    ("drones", "backgrounds", "share", "repeats"),
    [
        # fold 1 of the footage path: ceil(0.2 x 13,700 / (0.8 x 515)) = ceil(6.65) = 7
        (13_700, 515, 0.2, 7),
        # 0.2 x 12 / 0.8 = 3 exactly (3 of 15 images), though the float reads 3.0000000000000004
        (12, 1, 0.2, 3),
        # ceil(0.5 x 10 / (0.5 x 3)) = ceil(3.33) = 4: 12 of 22 images
        (10, 3, 0.5, 4),
    ],
)
def test_background_share_lists_each_background_the_least_times_that_reach_it(
    drones, backgrounds, share, repeats
):
    split = with_background_share(_split(drones, backgrounds), share)
    assert len(split.images) == drones + repeats * backgrounds
    pairs = zip(split.images, split.labels, strict=True)
    shown = Counter(str(p) for p, labels in pairs if len(labels) == 0)
    assert shown == dict.fromkeys((f"b{k}.png" for k in range(backgrounds)), repeats)
    assert shown.total() / len(split.images) >= share
    # one repeat fewer falls short of the share: the least that reaches it
    assert (repeats - 1) * backgrounds / (drones + (repeats - 1) * backgrounds) < share


@pytest.mark.parametrize(
    ("drones", "backgrounds", "share"),
    [(4, 1, 0.2), (4, 2, 0.2), (5, 0, 0.2), (5, 2, 0.0)],  # at the share, above, none, off
)
def test_background_share_leaves_a_split_that_needs_no_repeat(drones, backgrounds, share):
    split = _split(drones, backgrounds)
    assert with_background_share(split, share) is split


def test_a_repeated_background_is_read_and_cached_once(tmp_path, monkeypatch):
    """A background image listed twice (``with_background_share``) is read once with
    ``cache``: the cache is by path, not by index."""
    data = yolo_folder(tmp_path, {"a": "", "b": "0 0.5 0.5 0.25 0.5\n"})
    listed = load_split(data, "val")  # a background image, then a drone's
    split = Split(listed.images + listed.images[:1], listed.labels + listed.labels[:1], [])
    ds = YoloDataset(split, 32, None, cache=True)
    reads = []
    monkeypatch.setattr(
        "vswarm_train.data.read_gray", lambda p: reads.append(p) or np.zeros((48, 64), np.uint8)
    )
    ds.image(0), ds.image(2), ds.image(1)
    assert reads == [split.images[0], split.images[1]]
