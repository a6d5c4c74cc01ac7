"""AP, P/R/F1 and the F1-best point on hand-made cases whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from vswarm_train.boxes import BoxXYXY
from vswarm_train.metrics import (
    F1_GRID,
    best_f1_point,
    coco_ap,
    coco_evaluation,
    match_detections,
    miss_kinds,
    operating_point,
    pr_curve,
    precision_recall,
)

TRUTH = [[BoxXYXY(10, 10, 50, 40)], [BoxXYXY(100, 100, 130, 120), BoxXYXY(5, 5, 25, 25)]]


SIZES = [(200, 300), (200, 300)]


def _dets(*per_image):
    return [np.array(d, np.float64).reshape(-1, 5) for d in per_image]


def test_perfect_predictions_score_one():
    dets = _dets([10, 10, 50, 40, 0.9], [[100, 100, 130, 120, 0.8], [5, 5, 25, 25, 0.7]])
    ap50, ap = coco_ap(TRUTH, dets, SIZES)
    assert ap50 == pytest.approx(1.0) and ap == pytest.approx(1.0)
    assert precision_recall(TRUTH, dets) == (1.0, 1.0)


def test_empty_predictions_score_zero():
    assert coco_ap(TRUTH, _dets([], []), SIZES) == (0.0, 0.0)
    assert precision_recall(TRUTH, _dets([], [])) == (0.0, 0.0)


def test_best_f1_threshold_hand_worked():
    """Three true boxes. Detections: image 0's box at 0.9, a false alarm in image 0 at 0.6,
    image 1's two boxes at 0.4 and 0.3, another false alarm at 0.2.

    Thresholds 0.60-0.89 keep 1 detection, a hit: P 1, R 1/3, F1 0.5. 0.40-0.59 keep 2, 1
    hit: P 0.5, R 1/3, F1 0.4. 0.30-0.39: 2 hits of 3, P 2/3, R 2/3, F1 2/3. 0.20-0.29: 3 of
    4, P 3/4, R 1, F1 6/7 = 0.857, the best. 0.01-0.19: 3 of 5, P 0.6, R 1, F1 0.75. Of the
    tied thresholds 0.20-0.29 the highest wins: 0.29.
    """
    dets = _dets(
        [[10, 10, 50, 40, 0.9], [200, 150, 220, 170, 0.6]],
        [[100, 100, 130, 120, 0.4], [5, 5, 25, 25, 0.3], [250, 10, 270, 30, 0.2]],
    )
    scores, hits, n_true = match_detections(TRUTH, dets)
    assert n_true == 3 and hits.tolist() == [True, False, True, True, False]
    at_half = operating_point(scores, hits, n_true, 0.5)
    best = best_f1_point([operating_point(scores, hits, n_true, c) for c in F1_GRID], at_half)
    assert best.confidence == 0.29
    assert (best.precision, best.recall, best.f1) == pytest.approx((0.75, 1.0, 6 / 7))
    assert (at_half.precision, at_half.recall, at_half.f1) == pytest.approx((0.5, 1 / 3, 0.4))
    assert precision_recall(TRUTH, [d[d[:, 4] > 0.35] for d in dets]) == pytest.approx(
        (2 / 3, 2 / 3)
    )
    # a detector that finds no drone at any confidence is given the paper's 0.5, not 0.99
    missed = match_detections(TRUTH, _dets([[200, 150, 220, 170, 0.6]], []))
    points = [operating_point(*missed, c) for c in F1_GRID]
    assert best_f1_point(points, operating_point(*missed, 0.5)).confidence == 0.5


def test_half_missed_and_duplicates():
    """One of three boxes found, at the top score: recall 1/3 (AP@0.5 = 1/3 by COCO's
    101-point interpolation). A duplicate of it is a false positive: precision 1/2."""
    found = _dets([10, 10, 50, 40, 0.9], [])
    assert coco_ap(TRUTH, found, SIZES)[0] == pytest.approx(1 / 3, abs=0.01)
    duplicate = _dets([[10, 10, 50, 40, 0.9], [11, 10, 51, 40, 0.8]], [])
    assert precision_recall(TRUTH, duplicate) == (0.5, pytest.approx(1 / 3))


def test_pr_curve_hand_worked():
    """One of three boxes found, at the top score: precision 1 up to recall 1/3 (COCO's 101
    recall levels 0, 0.01, ..., 0.33: 34 levels), 0 beyond; the curve's mean is AP@0.5 =
    34 / 101."""
    curve = pr_curve(coco_evaluation(TRUTH, _dets([10, 10, 50, 40, 0.9], []), SIZES))
    assert curve.shape == (101, 2)
    assert curve[:34, 1] == pytest.approx(np.ones(34)) and (curve[34:, 1] == 0).all()
    assert curve[:, 1].mean() == pytest.approx(34 / 101)
    assert coco_ap(TRUTH, _dets([10, 10, 50, 40, 0.9], []), SIZES)[0] == pytest.approx(34 / 101)
    assert pr_curve(None).shape == (0, 2)


def test_coco_ap_equals_pycocotools_run_on_files(tmp_path):
    """Our in-memory evaluation against pycocotools reading a ground-truth file and a results
    file from disk, the way its own examples run it, on a mixed case: a hit, a loose box, a
    duplicate and a miss."""
    import contextlib
    import io
    import json

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    from vswarm_train.formats import coco_document

    dets = _dets(
        [[11, 10, 50, 41, 0.9], [12, 12, 52, 42, 0.3]],
        [[100, 104, 128, 124, 0.6], [200, 0, 220, 20, 0.5]],
    )
    doc = coco_document([(f"{i}", 300, 200, b) for i, b in enumerate(TRUTH)])
    (tmp_path / "gt.json").write_text(json.dumps(doc))
    results = [
        {
            "image_id": i + 1,
            "category_id": 0,
            "bbox": [d[0], d[1], d[2] - d[0], d[3] - d[1]],
            "score": d[4],
        }
        for i, image in enumerate(dets)
        for d in image.tolist()
    ]
    (tmp_path / "dt.json").write_text(json.dumps(results))
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(tmp_path / "gt.json"))
        ev = COCOeval(gt, gt.loadRes(str(tmp_path / "dt.json")), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    ap50, ap = coco_ap(TRUTH, dets, SIZES)
    assert 0 < ap50 < 1
    assert (ap50, ap) == (pytest.approx(ev.stats[1]), pytest.approx(ev.stats[0]))


def test_miss_kinds_hand_worked():
    """Four 10 px drones in one image, confidence 0.5.

    A [0, 0, 10, 10]: a detection on it at 0.9, IoU 1: found (side ratio 1).
    B [100, 100, 110, 110]: one at 0.8 drawn [100, 100, 120, 120], IoU 100 / 400 = 0.25, in
    [0.1, 0.5): off, side ratio sqrt(100 / 400) = 0.5.
    C [200, 200, 210, 210]: one on it exactly, but at 0.3: found only below the confidence.
    D [300, 300, 310, 310]: one at 0.9 at [308, 308, 318, 318], IoU 4 / 196 = 0.02 < 0.1, and
    one at 0.2 at [300, 300, 325, 310], IoU 100 / 250 = 0.4 < 0.5: missed.
    A second image has no drone and a false alarm, which no kind counts. Found / boxes is the
    recall at 0.5 (1 / 4), and the median side ratio over A and B is 0.75.
    """
    truth = [[BoxXYXY(x, x, x + 10, x + 10) for x in (0, 100, 200, 300)], []]
    dets = _dets(
        [
            [0, 0, 10, 10, 0.9],
            [100, 100, 120, 120, 0.8],
            [200, 200, 210, 210, 0.3],
            [308, 308, 318, 318, 0.9],
            [300, 300, 325, 310, 0.2],
        ],
        [50, 50, 60, 60, 0.95],
    )
    kinds = miss_kinds(truth, dets, 0.5)
    assert (kinds.boxes, kinds.found, kinds.off, kinds.below, kinds.missed) == (4, 1, 1, 1, 1)
    assert kinds.side_ratio == pytest.approx(0.75)
    assert kinds.found / kinds.boxes == operating_point(*match_detections(truth, dets), 0.5).recall
    # at 0.25 the detection on C counts: found; at 0.95 only the false alarm is above, so A and
    # C are found below it, and B (its one box off by IoU 0.25) and D are missed
    assert miss_kinds(truth, dets, 0.25).found == 2
    none = miss_kinds(truth, dets, 0.95)
    assert (none.found, none.off, none.below, none.missed, none.side_ratio) == (0, 0, 2, 2, None)
