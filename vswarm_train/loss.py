"""Target assignment and the YOLOv3 loss of the paper (reference §3), as pure functions.

``build_targets`` decides which (image, anchor, cell) of each [yolo] layer answers for which
ground-truth box; ``compute_loss`` turns the head outputs at those places into the loss.

Targets come as one (M, 6) tensor of rows [image index, class, cx, cy, w, h], box in normalised
cxcywh (the YOLO txt convention); head outputs as the training-mode list of the model, one
(N, A, H, W, 5 + C) tensor per [yolo] layer, with its anchors in input pixels and stride.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch.nn import functional as F

from .model import decode

BOX_LOSSES = ("giou", "ciou")  # box loss: 1 - GIoU (the paper) or 1 - CIoU

ANCHOR_IOU = 0.20  # a (target, anchor) pair is positive above this width-height IoU
GIOU_GAIN = 3.54  # = 64.3 * k_bal, k_bal = 0.055 (paper)
OBJ_GAIN = 64.3


@dataclass
class LayerTargets:
    """Positives of one [yolo] layer: where they are, and the box each must predict.

    ``box`` is (cx - cell x, cy - cell y, w, h) in grid cells; ``anchors`` in grid cells.
    ``truth_image``, ``truth_box`` (every target of the batch, cxcywh in grid cells) and
    ``layer_anchors`` (the layer's (A, 2) anchors in grid cells) let ``compute_loss`` leave out
    of the objectness loss the negatives whose box already covers a drone (``ignore_iou``).
    """

    image: torch.Tensor  # (P,) long
    anchor: torch.Tensor  # (P,) long
    gy: torch.Tensor  # (P,) long, row
    gx: torch.Tensor  # (P,) long, column
    box: torch.Tensor  # (P, 4)
    anchors: torch.Tensor  # (P, 2)
    truth_image: torch.Tensor  # (M,) long
    truth_box: torch.Tensor  # (M, 4) cx cy w h, grid cells
    layer_anchors: torch.Tensor  # (A, 2), grid cells


def wh_iou(wh1: torch.Tensor, wh2: torch.Tensor) -> torch.Tensor:
    """IoU of boxes aligned at a common centre: (A, 2) x (M, 2) -> (A, M)."""
    inter = torch.min(wh1[:, None], wh2[None]).prod(2)
    return inter / (wh1.prod(1)[:, None] + wh2.prod(1)[None] - inter)


def build_targets(
    targets: torch.Tensor,
    grids: Sequence[tuple[int, int]],
    anchors_px: Sequence[torch.Tensor],
    strides: Sequence[int],
    anchor_iou: float = ANCHOR_IOU,
    near_cells: float = 0.0,
) -> list[LayerTargets]:
    """Assign targets to anchors and cells, layer by layer.

    ``grids`` are the layers' (rows, columns), ``anchors_px`` their (A, 2) anchors in input
    pixels, ``strides`` their strides. A target is positive on every anchor whose width-height
    IoU with it exceeds ``anchor_iou``, on every layer, in the one cell holding its centre
    (clamped into the grid), and also in the neighbouring cell across each edge its centre lies
    within ``near_cells`` cells of (0: the centre cell only, the paper). Such a neighbour must
    predict a centre offset just outside (0, 1), which the sigmoid decode nears but cannot reach:
    ``near_cells`` is how far its box may stay off, in cells.
    """
    out = []
    for (ny, nx), anchors, stride in zip(grids, anchors_px, strides, strict=True):
        anchors = anchors.to(targets.device, torch.float32) / stride
        gain = torch.tensor([nx, ny, nx, ny], device=targets.device, dtype=torch.float32)
        truth = targets[:, 2:6] * gain  # cx cy w h in grid cells
        ious = wh_iou(anchors, truth[:, 2:4])  # (A, M)
        a, m = (ious > anchor_iou).nonzero(as_tuple=True)
        t, images = truth[m], targets[m, 0].long()
        gx = t[:, 0].long().clamp(0, nx - 1)
        gy = t[:, 1].long().clamp(0, ny - 1)
        if near_cells > 0:
            a, t, images, gx, gy = with_near_cells(a, t, images, gx, gy, near_cells, (ny, nx))
        box = torch.cat((t[:, 0:1] - gx[:, None], t[:, 1:2] - gy[:, None], t[:, 2:4]), 1)
        out.append(
            LayerTargets(images, a, gy, gx, box, anchors[a], targets[:, 0].long(), truth, anchors)
        )
    return out


def with_near_cells(
    a: torch.Tensor,
    t: torch.Tensor,
    images: torch.Tensor,
    gx: torch.Tensor,
    gy: torch.Tensor,
    reach: float,
    grid: tuple[int, int],
) -> tuple[torch.Tensor, ...]:
    """The positives (anchor, box in cells, image, column, row) and, after them, a copy of each
    in the cell left / right / above / below it wherever its centre lies within ``reach`` cells
    of that edge and the cell is inside the ``grid`` (rows, columns)."""
    ny, nx = grid
    fx, fy = t[:, 0] - gx, t[:, 1] - gy  # the centre within its cell
    picks, cols, rows = [torch.arange(len(a), device=a.device)], [gx], [gy]
    for dx, dy, near in ((-1, 0, fx < reach), (1, 0, fx > 1 - reach),
                         (0, -1, fy < reach), (0, 1, fy > 1 - reach)):  # fmt: skip
        ok = near & (gx + dx >= 0) & (gx + dx < nx) & (gy + dy >= 0) & (gy + dy < ny)
        picks.append(ok.nonzero(as_tuple=True)[0])
        cols.append(gx[ok] + dx)
        rows.append(gy[ok] + dy)
    k = torch.cat(picks)
    return a[k], t[k], images[k], torch.cat(cols), torch.cat(rows)


def _iou_and_enclosure(
    box1: torch.Tensor, box2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """IoU, union, and the width and height of the smallest box enclosing both, of paired
    cxcywh boxes (P, 4) x (P, 4), each (P,)."""
    b1x1, b1x2 = box1[:, 0] - box1[:, 2] / 2, box1[:, 0] + box1[:, 2] / 2
    b1y1, b1y2 = box1[:, 1] - box1[:, 3] / 2, box1[:, 1] + box1[:, 3] / 2
    b2x1, b2x2 = box2[:, 0] - box2[:, 2] / 2, box2[:, 0] + box2[:, 2] / 2
    b2y1, b2y2 = box2[:, 1] - box2[:, 3] / 2, box2[:, 1] + box2[:, 3] / 2
    inter = (torch.min(b1x2, b2x2) - torch.max(b1x1, b2x1)).clamp(0) * (
        torch.min(b1y2, b2y2) - torch.max(b1y1, b2y1)
    ).clamp(0)
    union = box1[:, 2] * box1[:, 3] + box2[:, 2] * box2[:, 3] - inter + 1e-16
    cw = torch.max(b1x2, b2x2) - torch.min(b1x1, b2x1)
    ch = torch.max(b1y2, b2y2) - torch.min(b1y1, b2y1)
    return inter / union, union, cw, ch


def bbox_giou(box1: torch.Tensor, box2: torch.Tensor) -> torch.Tensor:
    """Generalised IoU of paired cxcywh boxes (P, 4) x (P, 4) -> (P,).

    GIoU = IoU - (C - U) / C, with C the area of the smallest box enclosing both.
    """
    iou, union, cw, ch = _iou_and_enclosure(box1, box2)
    c_area = cw * ch + 1e-16
    return iou - (c_area - union) / c_area


def bbox_ciou(box1: torch.Tensor, box2: torch.Tensor) -> torch.Tensor:
    """Complete IoU (Zheng et al., AAAI 2020) of paired cxcywh boxes (P, 4) x (P, 4) -> (P,).

    CIoU = IoU - d^2 / c^2 - alpha v: d the distance between the centres, c the diagonal of the
    smallest box enclosing both, v = 4 / pi^2 (atan(w2 / h2) - atan(w1 / h1))^2 the aspect
    mismatch, alpha = v / (1 - IoU + v) held constant in the gradient (as the paper). Unlike
    GIoU, whose penalty vanishes once one box holds the other, the centre term keeps pulling
    an overlapping box's centre onto the truth's.
    """
    iou, _, cw, ch = _iou_and_enclosure(box1, box2)
    d2 = ((box1[:, :2] - box2[:, :2]) ** 2).sum(1)
    c2 = cw**2 + ch**2 + 1e-16
    aspect1 = torch.atan(box1[:, 2] / (box1[:, 3] + 1e-16))
    aspect2 = torch.atan(box2[:, 2] / (box2[:, 3] + 1e-16))
    v = (4 / math.pi**2) * (aspect2 - aspect1) ** 2
    with torch.no_grad():
        alpha = v / (1 - iou + v + 1e-16)
    return iou - d2 / c2 - alpha * v


def box_iou_cxcywh(box1: torch.Tensor, box2: torch.Tensor) -> torch.Tensor:
    """IoU of every cxcywh box of (K, 4) with every one of (M, 4) -> (K, M)."""
    lo1, hi1 = box1[:, None, :2] - box1[:, None, 2:] / 2, box1[:, None, :2] + box1[:, None, 2:] / 2
    lo2, hi2 = box2[None, :, :2] - box2[None, :, 2:] / 2, box2[None, :, :2] + box2[None, :, 2:] / 2
    inter = (torch.min(hi1, hi2) - torch.max(lo1, lo2)).clamp(0).prod(2)
    return inter / (box1[:, None, 2:].prod(2) + box2[None, :, 2:].prod(2) - inter + 1e-16)


def ignored_negatives(p: torch.Tensor, t: LayerTargets, ignore_iou: float) -> torch.Tensor:
    """(N, A, H, W) bool: the cells whose predicted box overlaps some true box of their image by
    more than ``ignore_iou`` (Darknet's ``ignore_thresh``). Such a cell found the drone, only not
    as its assigned anchor; teaching it "background" would teach the features that see the
    drone to say "nothing here"."""
    ignored = torch.zeros(p.shape[:4], dtype=torch.bool, device=p.device)
    boxes = decode(p.detach(), t.layer_anchors, 1)[..., :4]  # stride 1: grid cells, as the truth
    for n in t.truth_image.unique().tolist():
        truth = t.truth_box[t.truth_image == n]
        best = box_iou_cxcywh(boxes[n].reshape(-1, 4), truth).max(1).values
        ignored[n] = best.reshape(ignored.shape[1:]) > ignore_iou
    return ignored


@dataclass
class LossParts:
    """The loss and its parts (detached), per image of a nominal-64 batch."""

    total: torch.Tensor  # what to back-propagate
    giou: float  # sum over layers of mean (1 - GIoU) over positives
    obj: float  # sum over layers of mean objectness BCE over all cells, times its balance


def compute_loss(
    heads: Sequence[torch.Tensor],
    layer_targets: Sequence[LayerTargets],
    giou_gain: float = GIOU_GAIN,
    obj_gain: float = OBJ_GAIN,
    giou_ratio: float = 1.0,
    obj_balance: Sequence[float] | None = None,
    ignore_iou: float = 1.0,
    box_loss: str = "giou",
) -> LossParts:
    """``giou_gain * L_giou + obj_gain * L_obj`` (no class term: one class).

    The objectness target is 0 everywhere and, at positives, ``(1 - giou_ratio) +
    giou_ratio * GIoU.detach().clamp(0)``: 1 early in warm-up, the box quality after it.
    ``obj_balance`` weighs each layer's objectness term (default: 1 each, the paper). A negative
    cell whose box overlaps a true box by more than ``ignore_iou`` is left out of the objectness
    term (weight 0, the mean still over all cells); 1 (the paper) leaves none out.
    ``box_loss`` "ciou" puts ``1 - CIoU`` in place of ``1 - GIoU`` (the objectness target's box
    quality stays the GIoU).
    """
    if box_loss not in BOX_LOSSES:
        raise ValueError(f"box_loss must be one of {BOX_LOSSES}, got {box_loss!r}")
    device = heads[0].device
    lbox = torch.zeros((), device=device)
    lobj = torch.zeros((), device=device)
    balance = obj_balance if obj_balance is not None else [1.0] * len(heads)
    for p, t, weight in zip(heads, layer_targets, balance, strict=True):
        tobj = torch.zeros_like(p[..., 4])
        # None: every cell weighs 1 (nothing can overlap by more than IoU 1)
        keep = (~ignored_negatives(p, t, ignore_iou)).to(tobj.dtype) if ignore_iou < 1 else None
        if len(t.image):
            ps = p[t.image, t.anchor, t.gy, t.gx]
            pbox = torch.cat(
                (torch.sigmoid(ps[:, :2]), torch.exp(ps[:, 2:4]).clamp(max=1e3) * t.anchors), 1
            )
            giou = bbox_giou(pbox, t.box)
            overlap = bbox_ciou(pbox, t.box) if box_loss == "ciou" else giou
            lbox = lbox + (1.0 - overlap).mean()
            quality = giou.detach().clamp(0).to(tobj.dtype)
            tobj[t.image, t.anchor, t.gy, t.gx] = (1.0 - giou_ratio) + giou_ratio * quality
            if keep is not None:
                keep[t.image, t.anchor, t.gy, t.gx] = 1.0  # a positive is never ignored
        lobj = lobj + weight * F.binary_cross_entropy_with_logits(p[..., 4], tobj, weight=keep)
    total = giou_gain * lbox + obj_gain * lobj
    return LossParts(total, float(lbox.detach()), float(lobj.detach()))
