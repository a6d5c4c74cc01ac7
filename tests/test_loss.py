"""GIoU, target assignment and the loss against hand-worked values."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from vswarm_train.boxes import ciou, cxcywh_to_xyxy, giou, pairwise_iou, wh_iou
from vswarm_train.errors import SettingsError
from vswarm_train.loss import LayerTargets, LossConfig, YoloLoss, build_targets, compute_loss

ANCHORS_32 = torch.tensor([[81.0, 82.0], [135.0, 169.0], [344.0, 319.0]])
ANCHORS_16 = torch.tensor([[10.0, 14.0], [23.0, 27.0], [37.0, 58.0]])
GRIDS = [(12, 16), (24, 32)]  # 384x512 input


def test_giou_hand_worked():
    """[0,2]x[0,2] vs [1,3]x[0,2]: I = 2, U = 6, C = 6: GIoU = 1/3.
    [0,2]x[0,2] vs [3,5]x[0,2]: I = 0, U = 8, C = 10: GIoU = 0 - 2/10 = -0.2.
    Identical boxes: 1."""
    a = torch.tensor([[1.0, 1, 2, 2], [1, 1, 2, 2], [1, 1, 2, 2]])
    b = torch.tensor([[2.0, 1, 2, 2], [4, 1, 2, 2], [1, 1, 2, 2]])
    assert giou(a, b).tolist() == pytest.approx([1 / 3, -0.2, 1.0])


def test_ciou_hand_worked():
    """[0,2]x[0,2] vs [1,3]x[0,2]: IoU 1/3, centres 1 apart, enclosure 3 x 2 (diagonal^2 13),
    same aspect (v = 0): CIoU = 1/3 - 1/13.
    2x2 vs 4x2 on one centre: IoU 4 / 8 = 0.5, d = 0, v = 4 / pi^2 (atan 2 - atan 1)^2 =
    0.0419560, alpha = v / (0.5 + v) = 0.0774159: CIoU = 0.5 - alpha v = 0.4967519.
    Identical boxes: 1."""
    a = torch.tensor([[1.0, 1, 2, 2], [1, 1, 2, 2], [1, 1, 2, 2]])
    b = torch.tensor([[2.0, 1, 2, 2], [1, 1, 4, 2], [1, 1, 2, 2]])
    assert ciou(a, b).tolist() == pytest.approx([1 / 3 - 1 / 13, 0.4967519, 1.0], abs=1e-6)


def test_wh_iou_hand_worked():
    """24x28 target vs anchor 10x14: 140 / (672 + 140 - 140) = 0.2083."""
    iou = wh_iou(ANCHORS_16, torch.tensor([[24.0, 28.0]]))
    assert iou[:, 0].tolist() == pytest.approx([140 / 672, 621 / 672, 672 / 2146])


def test_assignment_of_a_crafted_target():
    """A 24x28 px box centred at (0.51 * 512, 0.5 * 384) = (261.1, 192) px in image 1.

    Stride 32: width-height IoU with (81, 82) is 672 / 6642 = 0.10 and below with the larger
    anchors: no positive. Stride 16: IoU 0.21, 0.92, 0.31 with the three anchors: all three
    positive, in cell column 261.1 / 16 = 16 (offset 0.32), row 192 / 16 = 12 (offset 0)."""
    targets = torch.tensor([[1, 0, 0.51, 0.5, 24 / 512, 28 / 384]])
    coarse, fine = build_targets(targets, GRIDS, [ANCHORS_32, ANCHORS_16], [32, 16])
    assert len(coarse.image) == 0
    assert fine.anchor.tolist() == [0, 1, 2] and fine.image.tolist() == [1, 1, 1]
    assert fine.gx.tolist() == [16] * 3 and fine.gy.tolist() == [12] * 3
    assert fine.box[0].tolist() == pytest.approx([0.32, 0.0, 1.5, 1.75], abs=1e-5)
    assert torch.allclose(fine.anchors, ANCHORS_16 / 16)
    # every target of the batch, in the layer's grid cells, for the ignore rule
    assert fine.truth_image.tolist() == [1] and torch.allclose(fine.layer_anchors, ANCHORS_16 / 16)
    assert fine.truth_box[0].tolist() == pytest.approx([16.32, 12.0, 1.5, 1.75], abs=1e-5)
    assert coarse.truth_box[0].tolist() == pytest.approx([8.16, 6.0, 0.75, 0.875], abs=1e-5)


def test_cells_are_clamped_and_large_boxes_go_coarse():
    """A 300x300 px box at the right edge (cx = 1.0): stride 32 only, anchor (344, 319) with
    IoU 90000 / (90000 + 109736 - 90000) > 0.2 and (135, 169); column clamped to 15."""
    targets = torch.tensor([[0, 0, 1.0, 0.5, 300 / 512, 300 / 384]])
    coarse, fine = build_targets(targets, GRIDS, [ANCHORS_32, ANCHORS_16], [32, 16])
    assert coarse.gx.tolist() == [15, 15] and coarse.anchor.tolist() == [1, 2]
    assert len(fine.image) == 0


def one_positive() -> LayerTargets:
    """Image 0, anchor 0 (1 x 1.5 cells), cell row 1 column 2; target (0.5, 0.5, 2, 3) cells
    from that cell, the drone (2.5, 1.5, 2, 3) in the layer's cells."""
    index = [torch.tensor([k]) for k in (0, 0, 1, 2)]
    anchors = torch.tensor([[1.0, 1.5]])
    box = torch.tensor([[0.5, 0.5, 2.0, 3.0]])
    return LayerTargets(
        *index, box, anchors, torch.tensor([0]), torch.tensor([[2.5, 1.5, 2.0, 3.0]]), anchors
    )


def test_loss_of_a_perfect_prediction():
    """Logits that decode exactly to the target box (GIoU 1) and obj logits saturating toward
    the target: box loss 0, and with giou_ratio 1 the objectness target at the positive is 1."""
    t = one_positive()
    p = torch.zeros(1, 1, 3, 4, 6)
    p[..., 4] = -30.0  # confident background everywhere
    p[0, 0, 1, 2, :4] = torch.tensor(
        [0.0, 0.0, torch.log(torch.tensor(2.0)), torch.log(torch.tensor(2.0))]
    )
    p[0, 0, 1, 2, 4] = 30.0
    parts = compute_loss([p], [t])
    assert parts.box == pytest.approx(0.0, abs=1e-6)
    assert parts.obj == pytest.approx(0.0, abs=1e-6)


def test_loss_gains_and_objectness_target():
    """All logits zero, one positive whose predicted box (0.5, 0.5, 1, 1.5) against the target
    (0.5, 0.5, 2, 3) has IoU = GIoU = 1.5 / 6 = 0.25. BCE(0, 0) = ln 2 on 11 cells and
    BCE(0, 0.25) = ln 2 on the positive too (logit 0): L_obj = ln 2. Total = 3.54 * 0.75 +
    64.3 * ln 2."""
    t = one_positive()
    p = torch.zeros(1, 1, 3, 4, 6, requires_grad=True)
    parts = compute_loss([p], [t])
    assert parts.box == pytest.approx(0.75)
    assert parts.obj == pytest.approx(0.6931, abs=1e-4)
    assert float(parts.total.detach()) == pytest.approx(3.54 * 0.75 + 64.3 * 0.693147, rel=1e-5)
    parts.total.backward()
    assert p.grad[0, 0, 1, 2, 4] == pytest.approx(64.3 * (0.5 - 0.25) / 12, rel=1e-4)


def test_ciou_box_loss_pulls_a_held_box_to_the_centre():
    """The x logit ln 3 puts the predicted box's centre at sigmoid(ln 3) = 0.75 in its cell:
    (0.75, 0.5, 1, 1.5), inside the target (0.5, 0.5, 2, 3). IoU = GIoU = 1.5 / 6 = 0.25
    wherever the box sits inside, so the GIoU loss has no gradient on x. CIoU subtracts
    d^2 / c^2 = 0.25^2 / (2^2 + 3^2) = 0.0625 / 13 (same aspect, v = 0): box loss 0.754808,
    and d(loss)/d(x logit) = 3.54 * 2 * 0.25 / 13 * sigmoid'(ln 3) = 3.54 * 0.0384615 *
    0.1875 = 0.0255288 (positive: a smaller x brings the centre onto the truth's)."""
    grads = {}
    for box_loss in ("giou", "ciou"):
        p = torch.zeros(1, 1, 3, 4, 6)
        p[0, 0, 1, 2, 0] = torch.log(torch.tensor(3.0))
        p.requires_grad_(True)
        parts = compute_loss([p], [one_positive()], LossConfig(box_loss=box_loss))
        parts.total.backward()
        grads[box_loss] = (parts.box, float(p.grad[0, 0, 1, 2, 0]))
    assert grads["giou"] == pytest.approx((0.75, 0.0), abs=1e-6)
    assert grads["ciou"] == pytest.approx((0.754808, 0.0255288), abs=1e-6)
    with pytest.raises(SettingsError, match="box_loss must be one of"):
        LossConfig(box_loss="diou")


def test_objectness_balance_between_layers():
    """Two layers, no positives, all logits zero: each layer's objectness BCE is ln 2. Equal
    balance (the paper) gives L_obj = 2 ln 2; balance (1, 4), the fine layer weighed four
    times, gives 5 ln 2; the box term is 0 without positives."""
    none = torch.zeros(0, dtype=torch.long)
    empty = LayerTargets(
        none,
        none,
        none,
        none,
        torch.zeros(0, 4),
        torch.zeros(0, 2),
        none,
        torch.zeros(0, 4),
        torch.ones(3, 2),
    )
    heads = [torch.zeros(1, 3, 2, 2, 6), torch.zeros(1, 3, 4, 4, 6)]
    ln2 = 0.693147
    assert compute_loss(heads, [empty, empty]).obj == pytest.approx(2 * ln2, rel=1e-5)
    weighed = compute_loss(heads, [empty, empty], obj_balance=[1.0, 4.0])
    assert weighed.obj == pytest.approx(5 * ln2, rel=1e-5) and weighed.box == 0.0
    assert float(weighed.total) == pytest.approx(64.3 * 5 * ln2, rel=1e-5)


def test_box_iou_hand_worked():
    """(1, 1, 2, 2) against (2, 1, 2, 2): I = 2, U = 6, IoU 1/3; against itself 1; against
    (5, 1, 2, 2): 0."""
    a = torch.tensor([[1.0, 1, 2, 2]])
    b = torch.tensor([[2.0, 1, 2, 2], [1, 1, 2, 2], [5, 1, 2, 2]])
    assert pairwise_iou(cxcywh_to_xyxy(a), cxcywh_to_xyxy(b))[0].tolist() == pytest.approx(
        [1 / 3, 1.0, 0.0]
    )


def test_ignored_negative_leaves_the_objectness_loss():
    """One layer of 3 x 4 cells, anchor (1, 1.5) cells; the drone (2.5, 1.5, 2, 3) in cells,
    its positive at row 1, column 2 (``one_positive``). The cell at row 1, column 1 predicts
    (1.5, 1.5, 2, 3) (xy logits 0, wh logits ln 2): against the drone I = 1 * 3, U = 9, IoU
    1/3. Every other negative keeps its zero logits, box (column + 0.5, row + 0.5, 1, 1.5):
    IoU at most 0.2 (rows 0 and 2 of column 2: I = 1.25, U = 6.25).

    All obj logits 0: BCE is ln 2 at every cell whatever its target, so L_obj = ln 2 over 12
    cells. With ``obj_ignore`` 0.3 the cell at (1, 1) leaves the sum, not the count: L_obj =
    11 / 12 ln 2, and its obj logit gets no gradient; 0.5, or 1 (the paper), ignores none."""
    t = one_positive()
    p = torch.zeros(1, 1, 3, 4, 6)
    p[0, 0, 1, 1, 2:4] = torch.log(torch.tensor(2.0))
    p.requires_grad_(True)
    ln2 = 0.693147
    ignored = compute_loss([p], [t], LossConfig(obj_ignore=0.3))
    assert ignored.obj == pytest.approx(11 / 12 * ln2, rel=1e-5)
    ignored.total.backward()
    assert p.grad[0, 0, 1, 1, 4] == 0.0
    assert p.grad[0, 0, 0, 0, 4] == pytest.approx(64.3 * 0.5 / 12, rel=1e-4)  # a negative: sigma(0)
    assert compute_loss([p], [t], LossConfig(obj_ignore=0.5)).obj == pytest.approx(ln2, rel=1e-5)
    assert compute_loss([p], [t], LossConfig(obj_ignore=1.0)).obj == pytest.approx(ln2, rel=1e-5)


def test_a_positive_is_never_ignored():
    """The positive's own prediction overlaps its drone most of all; with ``obj_ignore`` 1e-6
    every cell overlapping the drone is left out, but the positive stays: its obj logit 0 against
    target 1 (giou_ratio 0) has gradient 64.3 * (0.5 - 1) / 12."""
    t = one_positive()
    p = torch.zeros(1, 1, 3, 4, 6, requires_grad=True)
    compute_loss([p], [t], LossConfig(obj_ignore=1e-6), giou_ratio=0.0).total.backward()
    assert p.grad[0, 0, 1, 2, 4] == pytest.approx(64.3 * -0.5 / 12, rel=1e-4)


def test_near_cells_add_the_neighbours_across_close_edges():
    """The 24x28 px target of test_assignment_of_a_crafted_target, at stride 16 in column 16
    (offset 0.32) and row 12 (offset 0.0), all three anchors positive. With near_cells 0.25:
    0.32 is not within 0.25 of either side edge (0.32 > 0.25, 1 - 0.32 = 0.68), 0.0 is within
    0.25 of the top edge: each anchor also in row 11, offset 1.0 from it. With 0.4 the left
    neighbour, column 15 at offset 1.32, joins."""
    targets = torch.tensor([[1, 0, 0.51, 0.5, 24 / 512, 28 / 384]])
    _, fine = build_targets(
        targets, GRIDS, [ANCHORS_32, ANCHORS_16], [32, 16], LossConfig(near_cells=0.25)
    )
    cells = sorted(zip(fine.anchor.tolist(), fine.gy.tolist(), fine.gx.tolist(), strict=True))
    assert cells == [(k, row, 16) for k in range(3) for row in (11, 12)]
    above = fine.box[fine.gy == 11]
    assert above[:, :2].flatten().tolist() == pytest.approx([0.32, 1.0] * 3, abs=1e-5)
    assert fine.image.tolist() == [1] * 6 and torch.allclose(fine.anchors[3:], ANCHORS_16 / 16)
    _, wider = build_targets(
        targets, GRIDS, [ANCHORS_32, ANCHORS_16], [32, 16], LossConfig(near_cells=0.4)
    )
    assert sorted(set(zip(wider.gy.tolist(), wider.gx.tolist(), strict=True))) == [
        (11, 16),
        (12, 15),
        (12, 16),
    ]
    assert wider.box[wider.gx == 15][0, 0].item() == pytest.approx(1.32, abs=1e-5)


def test_near_cells_stay_inside_the_grid():
    """A target at the top-left corner (offset 0.1, 0.1 in cell 0, 0) has no cell above or to
    its left: near_cells 0.25 adds none."""
    targets = torch.tensor([[0, 0, 1.6 / 512, 1.6 / 384, 24 / 512, 28 / 384]])  # (1.6, 1.6) px
    _, fine = build_targets(
        targets, GRIDS, [ANCHORS_32, ANCHORS_16], [32, 16], LossConfig(near_cells=0.25)
    )
    assert fine.gx.tolist() == [0] * 3 and fine.gy.tolist() == [0] * 3


def test_yolo_loss_is_assignment_then_loss_for_its_model():
    """``YoloLoss`` takes the anchors and strides from the model's [yolo] layers (stride 32
    with (81, 82), (135, 169), (344, 319); stride 16 with (10, 14), (23, 27), (37, 58) px),
    weighs the stride-16 objectness by ``obj_fine`` and ramps the GIoU objectness target in by
    the warm-up's share done: the same parts as ``build_targets`` then ``compute_loss`` with
    balance (1, 4) and ratio 0.5; with obj_target "one" the ratio is 0 whatever the share."""
    from vswarm_train.darknet import build_model

    model = build_model(Path(__file__).resolve().parents[1] / "configs" / "yolov3-tiny.cfg")
    strides = [y.stride for y in model.yolo_layers]
    assert strides == [32, 16]
    torch.manual_seed(0)
    heads = [torch.randn(2, 3, 12, 16, 6), torch.randn(2, 3, 24, 32, 6)]
    targets = torch.tensor([[1, 0, 0.51, 0.5, 24 / 512, 28 / 384], [0, 0, 0.3, 0.4, 0.3, 0.4]])
    for target, ratio in (("giou", 0.5), ("one", 0.0)):
        cfg = LossConfig(obj_fine=4.0, obj_target=target)
        got = YoloLoss(model, cfg)(heads, targets, warmup_done=0.5)
        lt = build_targets(targets, GRIDS, [ANCHORS_32, ANCHORS_16], strides, cfg)
        want = compute_loss(heads, lt, cfg, giou_ratio=ratio, obj_balance=[1.0, 4.0])
        assert (got.box, got.obj) == pytest.approx((want.box, want.obj), rel=1e-6)
        assert float(got.total) == pytest.approx(float(want.total), rel=1e-6)
