"""From the model's decoded rows to detections: confidence filter, greedy NMS, original pixels.

Decoded rows are the model's eval output [cx, cy, w, h in input px, obj, cls]; detections are
(k, 5) float arrays [x1, y1, x2, y2 in *original image* px, score], score = obj * cls.
"""

from __future__ import annotations

import numpy as np
import torch

COCO_MAX_DETS = 100  # pycocotools scores AP on the 100 best detections per image: keep no more


def nms(
    boxes: torch.Tensor, scores: torch.Tensor, iou: float, max_keep: int | None = None
) -> torch.Tensor:
    """Greedy non-maximum suppression of pixel xyxy ``boxes``: indices kept, best first, at
    most ``max_keep``."""
    keep = _nms(boxes.detach().cpu().numpy(), scores.detach().cpu().numpy(), iou, max_keep)
    return torch.as_tensor(keep, device=boxes.device)


def _nms(boxes: np.ndarray, scores: np.ndarray, iou: float, max_keep: int | None) -> np.ndarray:
    """Greedy NMS, exact, with two economies.

    Whether a box survives depends only on the boxes scored above it, so with ``max_keep`` the
    best ``4 * max_keep`` boxes are tried first: if they yield ``max_keep`` survivors, those are
    the answer; else the prefix grows fourfold. And each step compares the best remaining box
    with views of one (6, n) table [x1, y1, x2, y2, area, index] and compresses it once.
    """
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = boxes[order].astype(np.float64).T
    area = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)
    table = np.stack((x1, y1, x2, y2, area, order.astype(np.float64)))
    n = table.shape[1]
    prefix = n if max_keep is None else min(n, 4 * max_keep)
    while True:
        keep = _greedy(table[:, :prefix], iou, max_keep)
        if prefix == n or len(keep) == max_keep:
            return keep
        prefix = min(n, 4 * prefix)


def _greedy(table: np.ndarray, iou: float, max_keep: int | None) -> np.ndarray:
    keep = []
    while table.shape[1] and (max_keep is None or len(keep) < max_keep):
        best, rest = table[:, 0], table[:, 1:]
        keep.append(int(best[5]))
        w = np.minimum(best[2], rest[2]) - np.maximum(best[0], rest[0])
        h = np.minimum(best[3], rest[3]) - np.maximum(best[1], rest[1])
        inter = np.maximum(w, 0) * np.maximum(h, 0)
        table = rest[:, inter <= iou * (best[4] + rest[4] - inter + 1e-9)]  # IoU <= iou
    return np.array(keep, np.int64)


PRE_NMS_LIMIT = 3000  # an untrained model passes most rows at 0.001: bound the NMS work


def postprocess(
    rows: torch.Tensor, conf: float, iou: float, max_det: int = 300
) -> list[torch.Tensor]:
    """Per image: (k, 5) [x1, y1, x2, y2 (input px), score] after thresholding and NMS, best
    first. (Numpy inside: on a few thousand rows its per-call cost is far below torch's.)"""
    rows = rows.detach().cpu().float().numpy()
    scores = rows[..., 4] * rows[..., 5:].max(-1)
    centre, size = rows[..., :2], rows[..., 2:4]
    xyxy = np.concatenate((centre - size / 2, centre + size / 2), -1)
    out = []
    for boxes, score in zip(xyxy, scores, strict=True):
        passing = np.flatnonzero(score > conf)
        if len(passing) > PRE_NMS_LIMIT:
            passing = passing[np.argpartition(-score[passing], PRE_NMS_LIMIT)[:PRE_NMS_LIMIT]]
        boxes, score = boxes[passing], score[passing]
        keep = _nms(boxes, score, iou, max_det)
        out.append(torch.from_numpy(np.concatenate((boxes[keep], score[keep, None]), 1)))
    return out
