"""Detection metrics: AP@0.5 and AP@.5:.95 by pycocotools, P/R/F1 at a confidence, the F1-best
operating point, and what became of the drones a confidence misses (``miss_kinds``).
Detections are (k, 5) arrays [x1, y1, x2, y2 in image px, score]; true boxes (m, 4) pixel
xyxy."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from .boxes import BoxXYXY, as_array, greedy_match, pairwise_iou
from .formats import coco_document
from .thresholds import DEPLOY_CONF

F1_GRID = tuple(round(0.01 * k, 2) for k in range(1, 100))  # confidences the best F1 is sought at


@dataclass(frozen=True)
class OperatingPoint:
    """Precision, recall and F1 of the detections scoring above ``confidence``."""

    confidence: float
    precision: float
    recall: float
    f1: float

    def as_dict(self) -> dict:
        return {"confidence": self.confidence, "P": self.precision, "R": self.recall, "F1": self.f1}


@dataclass
class Metrics:
    ap50: float
    ap: float  # AP@.5:.95
    precision: float  # at the deployment thresholds
    recall: float
    images: int
    boxes: int
    best_f1: OperatingPoint = OperatingPoint(DEPLOY_CONF, 0.0, 0.0, 0.0)  # the F1-best confidence

    def as_dict(self) -> dict:
        return {
            "AP50": self.ap50,
            "AP50-95": self.ap,
            "P": self.precision,
            "R": self.recall,
            "images": self.images,
            "boxes": self.boxes,
            "best_f1": self.best_f1.as_dict(),
        }


def coco_evaluation(
    truth: Sequence[Sequence[BoxXYXY]],
    detections: Sequence[np.ndarray],
    sizes: Sequence[tuple[int, int]],
) -> COCOeval | None:
    """pycocotools' accumulated evaluation, or None where it cannot run (no detections or no
    true boxes: pycocotools raises on an empty result list).

    ``truth`` per image: pixel xyxy boxes; ``detections`` per image: (k, 5) [x1, y1, x2, y2 in
    pixels, score]; ``sizes`` per image: (height, width).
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
        return None
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "bbox")
        # Only the "all" area range: stats[0] and stats[1] use nothing else, and the small /
        # medium / large ranges would triple pycocotools' per-image matching (they read -1).
        ev.params.areaRng, ev.params.areaRngLbl = [[0, 1e10]], ["all"]
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev


def coco_ap(
    truth: Sequence[Sequence[BoxXYXY]],
    detections: Sequence[np.ndarray],
    sizes: Sequence[tuple[int, int]],
) -> tuple[float, float]:
    """(AP@0.5, AP@.5:.95) of the detections; 0 for none."""
    return ap_of(coco_evaluation(truth, detections, sizes))


def ap_of(ev: COCOeval | None) -> tuple[float, float]:
    """(AP@0.5 = ``stats[1]``, AP@.5:.95 = ``stats[0]``) of an evaluation; 0 without one."""
    return (0.0, 0.0) if ev is None else (float(ev.stats[1]), float(ev.stats[0]))


def pr_curve(ev: COCOeval | None) -> np.ndarray:
    """(101, 2) [recall, precision] at IoU 0.5, all areas, 100 detections per image: the curve
    whose mean is AP@0.5. Recall levels never reached have precision 0 (COCO stores -1)."""
    if ev is None:
        return np.zeros((0, 2))
    precision = ev.eval["precision"][0, :, 0, 0, -1]  # [IoU, recall, class, area, max dets]
    return np.stack([ev.params.recThrs, np.clip(precision, 0, None)], 1)


def match_detections(
    truth: Sequence[Sequence[BoxXYXY]], detections: Sequence[np.ndarray], iou: float = 0.5
) -> tuple[np.ndarray, np.ndarray, int]:
    """(scores, hits, true boxes): every detection's score and whether it matches a true box.

    Greedy one-to-one matching at ``iou``, best score first within each image
    (``boxes.greedy_match``). The detections above any confidence then match exactly as they
    would on their own, so one matching gives precision and recall at every threshold.
    """
    scores, hits, n_true = [], [], 0
    for boxes, dets in zip(truth, detections, strict=True):
        n_true += len(boxes)
        dets = np.asarray(dets, np.float64).reshape(-1, 5)
        dets = dets[np.argsort(-dets[:, 4], kind="stable")]
        taken = greedy_match(pairwise_iou(dets[:, :4], as_array(boxes)), iou)
        scores.extend(dets[:, 4].tolist())
        hits.extend((taken >= 0).tolist())
    return np.array(scores, np.float64), np.array(hits, bool), n_true


OFF_IOU = 0.1  # a detection overlapping a true box by at least this, yet under 0.5, is on it


@dataclass(frozen=True)
class MissKinds:
    """What became of each true box at one confidence (``miss_kinds``): AP@0.5 and recall count
    only ``found``, yet the other kinds call for different remedies."""

    confidence: float
    boxes: int
    found: int  # a detection above the confidence matches it (IoU >= 0.5, one to one)
    off: int  # none matches; one above overlaps it by IoU in [OFF_IOU, 0.5)
    below: int  # none above overlaps it so; one at or below the confidence matches it
    missed: int  # neither
    side_ratio: float | None  # median over found and off: true side / detected side

    def as_dict(self) -> dict:
        return asdict(self)  # metrics.json's keys are the field names


def miss_kinds(
    truth: Sequence[Sequence[BoxXYXY]], detections: Sequence[np.ndarray], confidence: float
) -> MissKinds:
    """Sort every true box into ``MissKinds``' kinds at ``confidence``.

    ``found`` is the one-to-one matching of ``match_detections`` (so found / boxes is the recall
    there); a box left over is ``off`` where a detection above the confidence overlaps it by at
    least ``OFF_IOU`` (the detector saw the drone; its box and the label's disagree, e.g. in
    margin), else ``below`` where any detection matches it by IoU 0.5, else ``missed``.
    ``side_ratio`` > 1: the labels are drawn looser than the detector's boxes.
    """
    counts = {"found": 0, "off": 0, "below": 0, "missed": 0}
    ratios: list[float] = []
    for boxes, dets in zip(truth, detections, strict=True):
        t = as_array(boxes)
        dets = np.asarray(dets, np.float64).reshape(-1, 5)
        dets = dets[np.argsort(-dets[:, 4], kind="stable")]
        above = dets[dets[:, 4] > confidence]
        iou_above = pairwise_iou(above[:, :4], t)  # (k, m)
        iou_all = pairwise_iou(dets[:, :4], t)
        taken = greedy_match(iou_above, 0.5)
        for j in range(len(t)):
            if (taken == j).any():
                kind, k = "found", int(np.flatnonzero(taken == j)[0])
            elif len(above) and iou_above[:, j].max() >= OFF_IOU:
                kind, k = "off", int(iou_above[:, j].argmax())
            else:
                below = len(dets) > 0 and iou_all[:, j].max() >= 0.5
                kind, k = ("below" if below else "missed"), -1
            counts[kind] += 1
            if k >= 0:  # sides as sqrt of areas: one figure for width and height alike
                detected = BoxXYXY(*above[k, :4].tolist()).area
                ratios.append(float(np.sqrt(boxes[j].area / max(detected, 1e-9))))
    return MissKinds(
        confidence,
        sum(counts.values()),
        **counts,
        side_ratio=float(np.median(ratios)) if ratios else None,
    )


def operating_point(
    scores: np.ndarray, hits: np.ndarray, n_true: int, confidence: float
) -> OperatingPoint:
    """P, R and F1 of the matched detections (``match_detections``) above ``confidence``."""
    above = scores > confidence
    tp, kept = int(hits[above].sum()), int(above.sum())
    p = tp / kept if kept else 0.0
    r = tp / n_true if n_true else 0.0
    return OperatingPoint(confidence, p, r, 2 * p * r / (p + r) if p + r else 0.0)


def best_f1_point(points: Sequence[OperatingPoint], default: OperatingPoint) -> OperatingPoint:
    """The point of highest F1 (e.g. over ``F1_GRID``); a tie goes to the higher confidence
    (as many drones found, fewer false alarms). Where no confidence finds a drone (F1 0
    everywhere) there is nothing to choose by: ``default`` (the paper's ``DEPLOY_CONF``)."""
    best = max(points, key=lambda q: (round(q.f1, 9), q.confidence))
    return best if best.f1 > 0 else default


def precision_recall(
    truth: Sequence[Sequence[BoxXYXY]], detections: Sequence[np.ndarray], iou: float = 0.5
) -> tuple[float, float]:
    """Greedy one-to-one matching at ``iou``; detections already thresholded."""
    q = operating_point(*match_detections(truth, detections, iou), confidence=-np.inf)
    return q.precision, q.recall
