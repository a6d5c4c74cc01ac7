"""Properties that must hold for every input, checked on many drawn by hypothesis: box formats
round trip, augmentation keeps boxes inside the image, NMS keeps what it should, and the eval
resize maps boxes back onto the original pixels."""

from __future__ import annotations

import json
import random
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vswarm_train.augment import AugmentConfig, mosaic, photometric
from vswarm_train.boxes import BoxXYXY
from vswarm_train.data import PlainResize
from vswarm_train.formats import (
    coco_document,
    labelme_document,
    read_labelme,
    read_yolo,
    write_yolo,
)
from vswarm_train.nms import _nms
from vswarm_train.sizes import into_padded, stride_multiple

pytestmark = pytest.mark.faults
EXAMPLES = settings(max_examples=60, deadline=None)


@st.composite
def image_and_box(draw) -> tuple[int, int, BoxXYXY]:
    """An image size (px) and a box of positive size inside it, pixel xyxy."""
    w, h = draw(st.integers(8, 4000)), draw(st.integers(8, 4000))
    x1 = draw(st.floats(0, w - 1, allow_nan=False))
    y1 = draw(st.floats(0, h - 1, allow_nan=False))
    x2 = draw(st.floats(x1 + 0.5, w, allow_nan=False))
    y2 = draw(st.floats(y1 + 0.5, h, allow_nan=False))
    return w, h, BoxXYXY(x1, y1, x2, y2)


@EXAMPLES
@given(image_and_box())
def test_yolo_coco_labelme_round_trips_keep_the_box(case):
    """YOLO txt (6 decimals: within 1e-6 of the image side), COCO [x, y, w, h] and LabelMe
    points (floats in JSON: within 1e-6 px) all give back the box."""
    w, h, box = case
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.txt"
        write_yolo(path, [box], w, h)
        (label,) = read_yolo(path)
        back = label.to_box(w, h)
        assert abs(back.x1 - box.x1) / w <= 1e-6 and abs(back.x2 - box.x2) / w <= 1e-6
        assert abs(back.y1 - box.y1) / h <= 1e-6 and abs(back.y2 - box.y2) / h <= 1e-6
        coco = json.loads(json.dumps(coco_document([("x.png", w, h, [box])])))
        x, y, bw, bh = coco["annotations"][0]["bbox"]
        assert np.allclose([x, y, x + bw, y + bh], box.as_list(), atol=1e-6, rtol=0)
        doc = labelme_document("x.png", w, h, [box])
        (Path(tmp) / "x.json").write_text(json.dumps(doc))
        (lm,), lw, lh = read_labelme(Path(tmp) / "x.json")
        assert (lw, lh) == (w, h)
        assert np.allclose(lm.as_list(), box.as_list(), atol=1e-6, rtol=0)


@st.composite
def labelled_images(draw) -> tuple[list[np.ndarray], list[np.ndarray], int, int]:
    """Four gray images of any size with 0-4 boxes each (normalised cxcywh inside them), a
    mosaic size and a seed."""
    images, labels = [], []
    for _ in range(4):
        w, h = draw(st.integers(16, 300)), draw(st.integers(16, 300))
        images.append(np.full((h, w), 100, np.uint8))
        rows = []
        for _ in range(draw(st.integers(0, 4))):
            bw, bh = draw(st.floats(0.01, 1.0)), draw(st.floats(0.01, 1.0))
            cx = draw(st.floats(bw / 2, 1 - bw / 2))
            cy = draw(st.floats(bh / 2, 1 - bh / 2))
            rows.append([0, cx, cy, bw, bh])
        labels.append(np.array(rows, np.float32).reshape(-1, 5))
    return images, labels, draw(st.sampled_from([64, 128, 320])), draw(st.integers(0, 10**6))


@EXAMPLES
@given(labelled_images())
def test_mosaic_and_flips_never_emit_a_box_outside_the_image_or_without_area(case):
    images, labels, size, seed = case
    rng = random.Random(seed)
    cfg = AugmentConfig(flip_lr=1.0 if seed % 2 else 0.0)
    img, lab = mosaic(images, labels, size, rng, cfg)
    transform = photometric(cfg)
    transform.set_random_seed(seed)
    out = transform(image=img, bboxes=lab[:, 1:], classes=lab[:, 0])
    for boxes in (lab[:, 1:], np.asarray(out["bboxes"], np.float64).reshape(-1, 4)):
        cx, cy, w, h = boxes.T
        assert np.all(w > 0) and np.all(h > 0)
        assert np.all(cx - w / 2 >= -1e-6) and np.all(cx + w / 2 <= 1 + 1e-6)
        assert np.all(cy - h / 2 >= -1e-6) and np.all(cy + h / 2 <= 1 + 1e-6)
    assert img.shape == out["image"].shape == (size, size)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    inter = max(w, 0) * max(h, 0)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


@EXAMPLES
@given(
    st.lists(
        st.tuples(
            st.floats(0, 100),
            st.floats(0, 100),
            st.floats(1, 40),
            st.floats(1, 40),
            st.floats(0, 1),
        ),
        min_size=0,
        max_size=40,
    ),
    st.floats(0.1, 0.9),
    st.one_of(st.none(), st.integers(1, 10)),
)
def test_nms_keeps_a_sorted_subset_with_no_pair_above_the_threshold(rows, iou, max_keep):
    """Kept indices are distinct input indices, best score first, at most max_keep; no two
    kept boxes overlap above the IoU threshold; and every dropped box overlaps a kept one
    scored at least as high above it (greedy NMS drops nothing else) unless max_keep ran out."""
    boxes = np.array([[x, y, x + w, y + h] for x, y, w, h, _ in rows]).reshape(-1, 4)
    scores = np.array([s for *_, s in rows])
    keep = _nms(boxes, scores, iou, max_keep)
    assert len(set(keep.tolist())) == len(keep) and all(0 <= k < len(rows) for k in keep)
    assert np.all(np.diff(scores[keep]) <= 0)
    assert max_keep is None or len(keep) <= max_keep
    for i, a in enumerate(keep):
        for b in keep[i + 1 :]:
            assert _iou(boxes[a], boxes[b]) <= iou + 1e-9
    if max_keep is None or len(keep) < max_keep:
        for d in set(range(len(rows))) - set(keep.tolist()):
            assert any(
                scores[k] >= scores[d] and _iou(boxes[k], boxes[d]) > iou - 1e-9 for k in keep
            )


@EXAMPLES
@given(image_and_box(), st.integers(2, 40), st.integers(2, 40))
def test_eval_resize_maps_boxes_back_onto_the_original_pixels(case, w32, h32):
    """A true box of an original (h, w) image, as `vswarm eval` feeds it: stretched to the input
    (W, H), padded to multiples of 32 and normalised there (PlainResize's labels); in input
    pixels and mapped back by the dataset's factors it lands within half a pixel of itself."""
    w, h, box = case
    width, height = 8 * w32, 8 * h32  # any input size; padding to 32 is the code's
    label = np.array([[0, *box.to_yolo(w, h)]], np.float32)
    padded = (stride_multiple(height), stride_multiple(width))
    lab = into_padded(label, (height, width), padded)[0]
    cx, cy, bw, bh = lab[1] * padded[1], lab[2] * padded[0], lab[3] * padded[1], lab[4] * padded[0]
    sx, sy = PlainResize(None, width, height).input_to_original(h, w)
    back = [(cx - bw / 2) * sx, (cy - bh / 2) * sy, (cx + bw / 2) * sx, (cy + bh / 2) * sy]
    assert np.allclose(back, box.as_list(), atol=0.5, rtol=0)
