"""Detections from decoded rows (NMS), AP@0.5 and AP@.5:.95 by pycocotools, P/R at deployment.

Decoded rows are the model's eval output [cx, cy, w, h in input px, obj, cls]; detections are
(k, 5) float arrays [x1, y1, x2, y2 in *original image* px, score], score = obj * cls.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from .data import to_input
from .formats import BoxXYXY, coco_document

EVAL_CONF = 0.001  # reference §6
EVAL_IOU = 0.6
DEPLOY_CONF = 0.5  # the paper's deployment thresholds
DEPLOY_IOU = 0.6


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou: float) -> torch.Tensor:
    """Greedy non-maximum suppression of pixel xyxy ``boxes``; indices kept, best first."""
    order = scores.argsort(descending=True)
    boxes = boxes[order]
    area = (boxes[:, 2] - boxes[:, 0]).clamp(0) * (boxes[:, 3] - boxes[:, 1]).clamp(0)
    lt = torch.max(boxes[:, None, :2], boxes[None, :, :2])
    rb = torch.min(boxes[:, None, 2:], boxes[None, :, 2:])
    inter = (rb - lt).clamp(0).prod(2)
    overlap = inter / (area[:, None] + area[None] - inter + 1e-9)
    suppressed = torch.zeros(len(boxes), dtype=torch.bool)
    keep = []
    overlap = overlap.cpu()
    for k in range(len(boxes)):
        if suppressed[k]:
            continue
        keep.append(k)
        suppressed |= overlap[k] > iou
    return order[torch.tensor(keep, dtype=torch.long, device=order.device)]


def postprocess(
    rows: torch.Tensor, conf: float, iou: float, max_det: int = 300
) -> list[torch.Tensor]:
    """Per image: (k, 5) [x1, y1, x2, y2 (input px), score] after thresholding and NMS."""
    out = []
    for r in rows:
        score = r[:, 4] * r[:, 5:].max(1).values
        r, score = r[score > conf], score[score > conf]
        xyxy = torch.cat((r[:, :2] - r[:, 2:4] / 2, r[:, :2] + r[:, 2:4] / 2), 1)
        if len(r) > 3000:  # bound the quadratic NMS on an untrained model
            top = score.topk(3000).indices
            xyxy, score = xyxy[top], score[top]
        keep = nms(xyxy, score, iou)[:max_det] if len(r) else torch.zeros(0, dtype=torch.long)
        out.append(torch.cat((xyxy[keep], score[keep, None]), 1))
    return out


@dataclass
class Metrics:
    ap50: float
    ap: float  # AP@.5:.95
    precision: float  # at the deployment thresholds
    recall: float
    images: int
    boxes: int

    def as_dict(self) -> dict:
        return {
            "AP50": self.ap50,
            "AP50-95": self.ap,
            "P": self.precision,
            "R": self.recall,
            "images": self.images,
            "boxes": self.boxes,
        }


def coco_ap(
    truth: Sequence[Sequence[BoxXYXY]],
    detections: Sequence[np.ndarray],
    sizes: Sequence[tuple[int, int]],
) -> tuple[float, float]:
    """(AP@0.5, AP@.5:.95) by pycocotools; 0 for no detections (pycocotools raises on them).

    ``truth`` per image: pixel boxes; ``detections`` per image: (k, 5) [x1, y1, x2, y2, score];
    ``sizes`` per image: (height, width).
    """
    gt = COCO()
    gt.dataset = coco_document(
        [(f"{i}", w, h, boxes) for i, (boxes, (h, w)) in enumerate(zip(truth, sizes, strict=True))]
    )
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
    results = [
        {
            "image_id": i + 1,
            "category_id": 0,
            "bbox": [float(d[0]), float(d[1]), float(d[2] - d[0]), float(d[3] - d[1])],
            "score": float(d[4]),
        }
        for i, dets in enumerate(detections)
        for d in dets
    ]
    if not results or not gt.getAnnIds():
        return 0.0, 0.0
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return float(ev.stats[1]), float(ev.stats[0])


def precision_recall(
    truth: Sequence[Sequence[BoxXYXY]], detections: Sequence[np.ndarray], iou: float = 0.5
) -> tuple[float, float]:
    """Greedy one-to-one matching at ``iou``; detections already thresholded."""
    tp = n_det = n_gt = 0
    for boxes, dets in zip(truth, detections, strict=True):
        n_gt += len(boxes)
        n_det += len(dets)
        used = set()
        for d in sorted(dets, key=lambda d: -d[4]):
            det = BoxXYXY(*d[:4])
            best = max(
                ((det.iou(b), j) for j, b in enumerate(boxes) if j not in used), default=(0, -1)
            )
            if best[0] >= iou:
                used.add(best[1])
                tp += 1
    return (tp / n_det if n_det else 0.0), (tp / n_gt if n_gt else 0.0)


@torch.no_grad()
def evaluate(
    model: torch.nn.Module, loader, device, conf: float = EVAL_CONF, iou: float = EVAL_IOU
) -> Metrics:
    """AP over a validation loader (letterboxed batches), boxes scored in original pixels."""
    was_training = model.training
    model.eval()
    truth, dets, deploy, sizes = [], [], [], []
    size = loader.dataset.size  # the long side every image was resized to
    for images, targets, _, shapes in loader:
        rows = model(to_input(images, device)).float().cpu()
        ih, iw = images.shape[-2:]
        for k, ((h, w), d) in enumerate(zip(shapes, postprocess(rows, conf, iou), strict=True)):
            s = size / max(h, w)  # original px -> input px
            lab = targets[targets[:, 0] == k, 2:].numpy() * [iw, ih, iw, ih] / s
            truth.append([BoxXYXY.from_center_size(*row) for row in lab.tolist()])
            sizes.append((h, w))
            d = d.numpy().copy()
            d[:, :4] /= s
            dets.append(d)
            deploy.append(d[d[:, 4] > DEPLOY_CONF])
    model.train(was_training)
    ap50, ap = coco_ap(truth, dets, sizes)
    p, r = precision_recall(truth, deploy)
    return Metrics(ap50, ap, p, r, len(truth), sum(len(t) for t in truth))
