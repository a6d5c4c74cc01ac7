"""NMS and AP on hand-made cases whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vswarm_train.evaluate import coco_ap, nms, postprocess, precision_recall
from vswarm_train.formats import BoxXYXY

TRUTH = [[BoxXYXY(10, 10, 50, 40)], [BoxXYXY(100, 100, 130, 120), BoxXYXY(5, 5, 25, 25)]]
SIZES = [(200, 300), (200, 300)]


def _dets(*per_image):
    return [np.array(d, np.float64).reshape(-1, 5) for d in per_image]


def test_nms_hand_worked():
    """Boxes A (0,0,10,10) 0.9, B (1,0,11,10) 0.8 (IoU with A 9/11 = 0.82), C (20,20,30,30)
    0.7: at IoU 0.6, B goes; at 0.9, all stay."""
    boxes = torch.tensor([[0.0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert nms(boxes, scores, 0.6).tolist() == [0, 2]
    assert nms(boxes, scores, 0.9).tolist() == [0, 1, 2]


def test_postprocess_scores_and_corners():
    """Row [cx 20, cy 30, w 10, h 20, obj 0.8, cls 1] -> [15, 20, 25, 40, 0.8]; obj 0.0005 goes."""
    rows = torch.tensor([[[20.0, 30, 10, 20, 0.8, 1.0], [50, 50, 10, 10, 0.0005, 1.0]]])
    (out,) = postprocess(rows, conf=0.001, iou=0.6)
    assert out.tolist() == [pytest.approx([15, 20, 25, 40, 0.8])]


def test_perfect_predictions_score_one():
    dets = _dets([10, 10, 50, 40, 0.9], [[100, 100, 130, 120, 0.8], [5, 5, 25, 25, 0.7]])
    ap50, ap = coco_ap(TRUTH, dets, SIZES)
    assert ap50 == pytest.approx(1.0) and ap == pytest.approx(1.0)
    assert precision_recall(TRUTH, dets) == (1.0, 1.0)


def test_empty_predictions_score_zero():
    assert coco_ap(TRUTH, _dets([], []), SIZES) == (0.0, 0.0)
    assert precision_recall(TRUTH, _dets([], [])) == (0.0, 0.0)


def test_half_missed_and_duplicates():
    """One of three boxes found, at the top score: recall 1/3 (AP@0.5 = 1/3 by COCO's
    101-point interpolation). A duplicate of it is a false positive: precision 1/2."""
    found = _dets([10, 10, 50, 40, 0.9], [])
    assert coco_ap(TRUTH, found, SIZES)[0] == pytest.approx(1 / 3, abs=0.01)
    duplicate = _dets([[10, 10, 50, 40, 0.9], [11, 10, 51, 40, 0.8]], [])
    assert precision_recall(TRUTH, duplicate) == (0.5, pytest.approx(1 / 3))
