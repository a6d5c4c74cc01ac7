"""The one box module: conversions, pairwise IoU, centre-in-box and greedy matching against
hand-worked values, on numpy arrays and torch tensors alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vswarm_train.boxes import (
    BoxXYXY,
    as_array,
    centre_inside,
    cxcywh_to_xyxy,
    greedy_match,
    pairwise_iou,
    xyxy_to_cxcywh,
)


def test_conversions_round_trip_on_numpy_and_torch():
    """(cx, cy, w, h) = (5, 4, 4, 2) has corners (3, 3, 7, 5); back again gives the same."""
    for make in (np.array, torch.tensor):
        centre_size = make([[5.0, 4.0, 4.0, 2.0]])
        corners = cxcywh_to_xyxy(centre_size)
        assert type(corners) is type(centre_size)
        assert corners.tolist() == [[3.0, 3.0, 7.0, 5.0]]
        assert xyxy_to_cxcywh(corners).tolist() == [[5.0, 4.0, 4.0, 2.0]]


def test_pairwise_iou_hand_worked():
    """[0,2]x[0,2] against [1,3]x[0,2]: I = 2, U = 6, IoU 1/3; against itself 1; against the
    disjoint [5,7]x[0,2] 0; against the empty [1,1]x[1,1] 0 (no division by zero)."""
    a = np.array([[0.0, 0, 2, 2]])
    b = np.array([[1.0, 0, 3, 2], [0, 0, 2, 2], [5, 0, 7, 2], [1, 1, 1, 1]])
    assert pairwise_iou(a, b)[0].tolist() == pytest.approx([1 / 3, 1.0, 0.0, 0.0])
    assert pairwise_iou(torch.tensor(b), torch.tensor(a))[:, 0].tolist() == pytest.approx(
        [1 / 3, 1.0, 0.0, 0.0]
    )
    assert pairwise_iou(a, np.zeros((0, 4))).shape == (1, 0)
    assert BoxXYXY(0, 0, 2, 2).iou(BoxXYXY(1, 0, 3, 2)) == pytest.approx(1 / 3)


def test_centre_inside_counts_the_edges():
    """Centres (1, 1), (2, 1) (on the right edge) and (3, 1) against the box [0,2]x[0,2]."""
    inner = as_array([BoxXYXY(0, 0, 2, 2), BoxXYXY(1, 0, 3, 2), BoxXYXY(2, 0, 4, 2)])
    assert centre_inside(inner, np.array([[0.0, 0, 2, 2]]))[:, 0].tolist() == [True, True, False]
    assert BoxXYXY(0, 0, 2, 2).contains_center_of(BoxXYXY(1, 0, 3, 2))


def test_greedy_match_takes_each_column_once_best_row_first():
    """Row 0 (the best score) takes column 1 (IoU 0.9); row 1 would take column 1 too (0.8)
    but it is taken, so it takes column 0 (0.6); row 2's only overlap (0.4) is under 0.5."""
    ious = np.array([[0.2, 0.9], [0.6, 0.8], [0.4, 0.0]])
    assert greedy_match(ious, 0.5).tolist() == [1, 0, -1]
    assert greedy_match(np.zeros((2, 0)), 0.5).tolist() == [-1, -1]
