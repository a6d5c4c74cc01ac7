"""From the model's decoded rows to detections: confidence filter and greedy NMS.

Decoded rows are the model's eval output [cx, cy, w, h in input px, obj, cls]; detections are
(k, 5) float arrays [x1, y1, x2, y2 in input px, score], score = obj * cls (the caller maps
them to the original image's pixels).
"""

from __future__ import annotations

import numpy as np
import torch

from .boxes import cxcywh_to_xyxy, pairwise_iou

COCO_MAX_DETS = 100  # pycocotools scores AP on the 100 best detections per image: keep no more


def nms(
    boxes: torch.Tensor, scores: torch.Tensor, iou: float, max_keep: int | None = None
) -> torch.Tensor:
    """Greedy non-maximum suppression of pixel xyxy ``boxes``: indices kept, best first, at
    most ``max_keep``."""
    keep = _nms(boxes.detach().cpu().numpy(), scores.detach().cpu().numpy(), iou, max_keep)
    return torch.as_tensor(keep, device=boxes.device)


def _nms(boxes: np.ndarray, scores: np.ndarray, iou: float, max_keep: int | None) -> np.ndarray:
    """Greedy NMS, exact, with one economy: whether a box survives depends only on the boxes
    scored above it, so with ``max_keep`` the best ``4 * max_keep`` boxes are tried first; if
    they yield ``max_keep`` survivors, those are the answer, else the prefix grows fourfold."""
    order = np.argsort(-scores, kind="stable")
    ranked = boxes[order].astype(np.float64)
    n = len(order)
    prefix = n if max_keep is None else min(n, 4 * max_keep)
    while True:
        keep = _greedy(ranked[:prefix], order[:prefix], iou, max_keep)
        if prefix == n or len(keep) == max_keep:
            return keep
        prefix = min(n, 4 * prefix)


def _greedy(ranked: np.ndarray, order: np.ndarray, iou: float, max_keep: int | None) -> np.ndarray:
    """Indices (``order``'s) of the boxes kept from ``ranked`` (best first): each kept box
    removes every box after it that overlaps it by more than ``iou``."""
    keep = []
    while len(order) and (max_keep is None or len(keep) < max_keep):
        keep.append(int(order[0]))
        apart = pairwise_iou(ranked[:1], ranked[1:])[0] <= iou
        ranked, order = ranked[1:][apart], order[1:][apart]
    return np.array(keep, np.int64)


PRE_NMS_LIMIT = 3000  # an untrained model passes most rows at 0.001: bound the NMS work


def postprocess(
    rows: torch.Tensor, conf: float, iou: float, max_det: int = 300
) -> list[torch.Tensor]:
    """Per image: (k, 5) [x1, y1, x2, y2 (input px), score] after thresholding and NMS, best
    first. (Numpy inside: on a few thousand rows its per-call cost is far below torch's.)"""
    rows = rows.detach().cpu().float().numpy()
    scores = rows[..., 4] * rows[..., 5:].max(-1)
    xyxy = cxcywh_to_xyxy(rows[..., :4])
    out = []
    for boxes, score in zip(xyxy, scores, strict=True):
        passing = np.flatnonzero(score > conf)
        if len(passing) > PRE_NMS_LIMIT:
            passing = passing[np.argpartition(-score[passing], PRE_NMS_LIMIT)[:PRE_NMS_LIMIT]]
        boxes, score = boxes[passing], score[passing]
        keep = _nms(boxes, score, iou, max_det)
        out.append(torch.from_numpy(np.concatenate((boxes[keep], score[keep, None]), 1)))
    return out
