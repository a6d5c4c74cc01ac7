"""Target assignment and the YOLOv3 loss of the paper (reference §3).

``build_targets`` decides which (image, anchor, cell) of each [yolo] layer answers for which
ground-truth box; ``compute_loss`` turns the head outputs at those places into the loss;
``YoloLoss`` is the two together for one model and one ``LossConfig``, what training calls.

Targets come as one (M, 6) tensor of rows [image index, class, cx, cy, w, h], box in normalised
cxcywh (the YOLO txt convention); head outputs as the training-mode list of the model, one
(N, A, H, W, 5 + C) tensor per [yolo] layer, with its anchors in input pixels and stride.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from .boxes import ciou, cxcywh_to_xyxy, giou, pairwise_iou, wh_iou
from .model import decode
from .settings import check_settings, setting

BOX_LOSSES = ("giou", "ciou")  # box loss: 1 - GIoU (the paper) or 1 - CIoU
OBJ_TARGETS = ("giou", "one")  # objectness target at positives: the box's GIoU (paper), or 1


@dataclass
class LossConfig:
    """What the loss weighs and which predictions answer for a drone; the defaults are the
    paper's (``configs/paper.yaml`` states them, a test holds the two equal)."""

    box: float = setting(3.54, "box loss gain (paper: 3.54 = 64.3 x k_bal, k_bal = 0.055)")
    obj: float = setting(64.3, "objectness loss gain (paper: 64.3)")
    anchor_iou: float = setting(
        0.2, "width-height IoU above which a target is positive on an anchor (paper: 0.2)"
    )
    near_cells: float = setting(
        0.0,
        "cells: a target is also positive in the neighbouring cell across an edge its centre "
        "lies within this of (paper: 0, its own cell only; at most 0.5)",
    )
    obj_target: str = setting(
        "giou", "objectness target at positives: giou (paper: the box's GIoU) or one"
    )
    obj_fine: float = setting(
        1.0, "objectness loss of the finest (stride 16) layer x this (paper: 1, equal)"
    )
    obj_ignore: float = setting(
        1.0,
        "IoU: a negative whose box overlaps a drone by more than this is left out of the "
        "objectness loss (Darknet's ignore_thresh 0.7; paper: 1, none)",
    )
    box_loss: str = setting(
        "giou", "box loss: giou (paper: 1 - GIoU) or ciou (1 - CIoU: also the centre distance)"
    )

    def rules(self) -> dict:
        """This concern's range checks, as ``check_settings`` takes them."""
        problems = [
            f"{name} must be one of {choices}"
            for name, choices in (("obj_target", OBJ_TARGETS), ("box_loss", BOX_LOSSES))
            if getattr(self, name) not in choices
        ]
        if not 0 <= self.near_cells <= 0.5:
            problems.append("near_cells must be in [0, 0.5]")
        return {
            "non_negative": ("box", "obj", "obj_fine"),
            "unit": ("anchor_iou", "obj_ignore"),
            "problems": problems,
        }

    def __post_init__(self) -> None:
        check_settings("loss settings", self, **self.rules())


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


def build_targets(
    targets: torch.Tensor,
    grids: Sequence[tuple[int, int]],
    anchors_px: Sequence[torch.Tensor],
    strides: Sequence[int],
    cfg: LossConfig | None = None,
) -> list[LayerTargets]:
    """Assign targets to anchors and cells, layer by layer.

    ``grids`` are the layers' (rows, columns), ``anchors_px`` their (A, 2) anchors in input
    pixels, ``strides`` their strides. A target is positive on every anchor whose width-height
    IoU with it exceeds ``cfg.anchor_iou``, on every layer, in the one cell holding its centre
    (clamped into the grid), and also in the neighbouring cell across each edge its centre lies
    within ``cfg.near_cells`` cells of (0: the centre cell only, the paper). Such a neighbour
    must predict a centre offset just outside (0, 1), which the sigmoid decode nears but cannot
    reach: ``near_cells`` is how far its box may stay off, in cells.
    """
    cfg = cfg or LossConfig()
    out = []
    for (ny, nx), anchors, stride in zip(grids, anchors_px, strides, strict=True):
        anchors = anchors.to(targets.device, torch.float32) / stride
        gain = torch.tensor([nx, ny, nx, ny], device=targets.device, dtype=torch.float32)
        truth = targets[:, 2:6] * gain  # cx cy w h in grid cells
        ious = wh_iou(anchors, truth[:, 2:4])  # (A, M)
        a, m = (ious > cfg.anchor_iou).nonzero(as_tuple=True)
        t, images = truth[m], targets[m, 0].long()
        gx = t[:, 0].long().clamp(0, nx - 1)
        gy = t[:, 1].long().clamp(0, ny - 1)
        if cfg.near_cells > 0:
            a, t, images, gx, gy = with_near_cells(a, t, images, gx, gy, cfg.near_cells, (ny, nx))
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
    edges = (
        (-1, 0, fx < reach),
        (1, 0, fx > 1 - reach),
        (0, -1, fy < reach),
        (0, 1, fy > 1 - reach),
    )
    for dx, dy, near in edges:
        ok = near & (gx + dx >= 0) & (gx + dx < nx) & (gy + dy >= 0) & (gy + dy < ny)
        picks.append(ok.nonzero(as_tuple=True)[0])
        cols.append(gx[ok] + dx)
        rows.append(gy[ok] + dy)
    k = torch.cat(picks)
    return a[k], t[k], images[k], torch.cat(cols), torch.cat(rows)


def ignored_negatives(p: torch.Tensor, t: LayerTargets, ignore_iou: float) -> torch.Tensor:
    """(N, A, H, W) bool: the cells whose predicted box overlaps some true box of their image by
    more than ``ignore_iou`` (Darknet's ``ignore_thresh``). Such a cell found the drone, only not
    as its assigned anchor; teaching it "background" would teach the features that see the
    drone to say "nothing here"."""
    ignored = torch.zeros(p.shape[:4], dtype=torch.bool, device=p.device)
    boxes = decode(p.detach(), t.layer_anchors, 1)[..., :4]  # stride 1: grid cells, as the truth
    for n in t.truth_image.unique().tolist():
        truth = t.truth_box[t.truth_image == n]
        ious = pairwise_iou(cxcywh_to_xyxy(boxes[n].reshape(-1, 4)), cxcywh_to_xyxy(truth))
        best = ious.max(1).values
        ignored[n] = best.reshape(ignored.shape[1:]) > ignore_iou
    return ignored


@dataclass
class LossParts:
    """The loss and its parts (detached), per image of a nominal-64 batch."""

    total: torch.Tensor  # what to back-propagate
    box: float  # sum over layers of mean (1 - GIoU), or (1 - CIoU), over positives
    obj: float  # sum over layers of mean objectness BCE over all cells, times its balance


def compute_loss(
    heads: Sequence[torch.Tensor],
    layer_targets: Sequence[LayerTargets],
    cfg: LossConfig | None = None,
    giou_ratio: float = 1.0,
    obj_balance: Sequence[float] | None = None,
) -> LossParts:
    """``cfg.box * L_box + cfg.obj * L_obj`` (no class term: one class).

    The objectness target is 0 everywhere and, at positives, ``(1 - giou_ratio) +
    giou_ratio * GIoU.detach().clamp(0)``: 1 early in warm-up, the box quality after it.
    ``obj_balance`` weighs each layer's objectness term (default: 1 each, the paper). A negative
    cell whose box overlaps a true box by more than ``cfg.obj_ignore`` is left out of the
    objectness term (weight 0, the mean still over all cells); 1 (the paper) leaves none out.
    ``cfg.box_loss`` "ciou" puts ``1 - CIoU`` in place of ``1 - GIoU`` (the objectness target's
    box quality stays the GIoU).
    """
    cfg = cfg or LossConfig()
    device = heads[0].device
    lbox = torch.zeros((), device=device)
    lobj = torch.zeros((), device=device)
    balance = obj_balance if obj_balance is not None else [1.0] * len(heads)
    for p, t, weight in zip(heads, layer_targets, balance, strict=True):
        tobj = torch.zeros_like(p[..., 4])
        # None: every cell weighs 1 (nothing can overlap by more than IoU 1)
        ignore = cfg.obj_ignore < 1
        keep = (~ignored_negatives(p, t, cfg.obj_ignore)).to(tobj.dtype) if ignore else None
        if len(t.image):
            ps = p[t.image, t.anchor, t.gy, t.gx]
            pbox = torch.cat(
                (torch.sigmoid(ps[:, :2]), torch.exp(ps[:, 2:4]).clamp(max=1e3) * t.anchors), 1
            )
            quality = giou(pbox, t.box)
            overlap = ciou(pbox, t.box) if cfg.box_loss == "ciou" else quality
            lbox = lbox + (1.0 - overlap).mean()
            quality = quality.detach().clamp(0).to(tobj.dtype)
            tobj[t.image, t.anchor, t.gy, t.gx] = (1.0 - giou_ratio) + giou_ratio * quality
            if keep is not None:
                keep[t.image, t.anchor, t.gy, t.gx] = 1.0  # a positive is never ignored
        lobj = lobj + weight * F.binary_cross_entropy_with_logits(p[..., 4], tobj, weight=keep)
    total = cfg.box * lbox + cfg.obj * lobj
    return LossParts(total, float(lbox.detach()), float(lobj.detach()))


class YoloLoss:
    """The training loss of one model under one ``LossConfig``: the model's [yolo] layers give
    the anchors and strides, and the finest layer (stride 16) has its objectness weighed by
    ``cfg.obj_fine``. Called per batch with the heads, the targets and how far the warm-up has
    gone (0 to 1), over which the GIoU objectness target ramps in (``obj_target`` "giou")."""

    def __init__(self, model: nn.Module, cfg: LossConfig):
        layers = model.yolo_layers
        self.cfg = cfg
        self.anchors = [y.anchors for y in layers]
        self.strides = [y.stride for y in layers]
        finest = min(self.strides)
        self.balance = [cfg.obj_fine if s == finest else 1.0 for s in self.strides]

    def __call__(
        self, heads: Sequence[torch.Tensor], targets: torch.Tensor, warmup_done: float = 1.0
    ) -> LossParts:
        grids = [h.shape[2:4] for h in heads]
        layer_targets = build_targets(targets, grids, self.anchors, self.strides, self.cfg)
        ratio = warmup_done if self.cfg.obj_target == "giou" else 0.0
        return compute_loss(heads, layer_targets, self.cfg, ratio, self.balance)
