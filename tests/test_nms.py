"""NMS and the decoded rows to detections, on hand-made cases whose answer is known."""

from __future__ import annotations

import pytest
import torch

from vswarm_train.nms import nms, postprocess


def test_nms_hand_worked():
    """Boxes A (0,0,10,10) 0.9, B (1,0,11,10) 0.8 (IoU with A 9/11 = 0.82), C (20,20,30,30)
    0.7: at IoU 0.6, B goes; at 0.9, all stay."""
    boxes = torch.tensor([[0.0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30]])
    scores = torch.tensor([0.9, 0.8, 0.7])
    assert nms(boxes, scores, 0.6).tolist() == [0, 2]
    assert nms(boxes, scores, 0.9).tolist() == [0, 1, 2]


def test_nms_with_a_cap_equals_the_full_greedy_pass():
    """Capped NMS tries only a prefix of the best boxes first; on 2,000 random boxes, crowded
    so that most suppress others, its answer is the first ``max_keep`` of the uncapped pass,
    for caps met by the first prefix, by a grown one, and never met."""
    gen = torch.Generator().manual_seed(0)
    xy = torch.rand(2000, 2, generator=gen) * 200
    boxes = torch.cat((xy, xy + 10 + torch.rand(2000, 2, generator=gen) * 30), 1)
    scores = torch.rand(2000, generator=gen)
    full = nms(boxes, scores, 0.5)
    assert 100 < len(full) < 2000
    for cap in (5, 60, len(full), len(full) + 50):
        assert nms(boxes, scores, 0.5, cap).tolist() == full[:cap].tolist()


def test_postprocess_scores_and_corners():
    """Row [cx 20, cy 30, w 10, h 20, obj 0.8, cls 1] -> [15, 20, 25, 40, 0.8]; obj 0.0005 goes."""
    rows = torch.tensor([[[20.0, 30, 10, 20, 0.8, 1.0], [50, 50, 10, 10, 0.0005, 1.0]]])
    (out,) = postprocess(rows, conf=0.001, iou=0.6)
    assert out.tolist() == [pytest.approx([15, 20, 25, 40, 0.8])]
